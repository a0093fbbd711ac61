//! Error type of the kernels: every invalid argument is reported, nothing panics.

/// Result alias of the crate.
pub type Result<T> = std::result::Result<T, Error>;

/// Why a kernel refused its input.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Error {
    /// An argument has an unusable value; `argument` names it, `reason` says why.
    #[error("{argument}: {reason}")]
    InvalidArgument {
        /// Name of the offending argument.
        argument: &'static str,
        /// What was expected and what was seen.
        reason: String,
    },
    /// A buffer of the requested size could not be allocated.
    #[error("cannot allocate {bytes} bytes for {what}")]
    Allocation {
        /// What the buffer was for.
        what: &'static str,
        /// Requested size.
        bytes: usize,
    },
    /// The worker thread pool could not be created.
    #[error("cannot start the thread pool: {0}")]
    ThreadPool(String),
}

impl Error {
    /// Shorthand for [`Error::InvalidArgument`].
    pub fn invalid(argument: &'static str, reason: impl Into<String>) -> Self {
        Error::InvalidArgument {
            argument,
            reason: reason.into(),
        }
    }
}

/// An empty vector with room for `len` items, reporting failure instead of aborting.
pub fn try_with_capacity<T>(len: usize, what: &'static str) -> Result<Vec<T>> {
    let mut buffer = Vec::new();
    buffer
        .try_reserve_exact(len)
        .map_err(|_| Error::Allocation {
            what,
            bytes: len.saturating_mul(std::mem::size_of::<T>()),
        })?;
    Ok(buffer)
}

/// Allocates a vector of `len` copies of `value`, reporting failure instead of aborting.
pub fn try_filled<T: Clone>(len: usize, value: T, what: &'static str) -> Result<Vec<T>> {
    let mut buffer = try_with_capacity(len, what)?;
    buffer.resize(len, value);
    Ok(buffer)
}

/// Collects `items` into a new vector, reporting failure instead of aborting.
pub fn try_collect<T>(
    items: impl ExactSizeIterator<Item = T>,
    what: &'static str,
) -> Result<Vec<T>> {
    let mut buffer = try_with_capacity(items.len(), what)?;
    buffer.extend(items);
    Ok(buffer)
}

/// `value` for a message: shortest round-trip digits, in exponent form when large or small
/// (`1e300`, not 301 digits).
pub fn compact(value: f64) -> String {
    let magnitude = value.abs();
    if value == 0.0 || !value.is_finite() || (1e-4..1e16).contains(&magnitude) {
        format!("{value}")
    } else {
        format!("{value:e}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn compact_numbers() {
        assert_eq!(compact(1e300), "1e300");
        assert_eq!(compact(-2.5e-300), "-2.5e-300");
        assert_eq!(compact(40.0), "40");
        assert_eq!(compact(0.5), "0.5");
        assert_eq!(compact(f64::INFINITY), "inf");
        // Zero is written plainly, not as 0e0 (it is outside the plain range by magnitude).
        assert_eq!(compact(0.0), "0");
        assert_eq!(compact(-0.0), "-0");
        assert_eq!(compact(1e-5), "1e-5");
    }

    #[test]
    fn impossible_sizes_are_errors() {
        assert!(matches!(
            try_filled(usize::MAX / 2, 0u64, "test"),
            Err(Error::Allocation { what: "test", .. })
        ));
        assert_eq!(
            try_collect([1, 2, 3].into_iter(), "test").unwrap(),
            vec![1, 2, 3]
        );
    }
}
