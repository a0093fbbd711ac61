//! Landmark recovery (SPEC §1.2): where does an input landmark end up in the warped image?
//!
//! The output point `p` of landmark `L` satisfies `p + d(p) = L`. Visibility is a property of
//! the field and is decided by the exact solver for both methods.

pub mod exact;
pub mod paper;

use crate::error::{try_collect, Error, Result};
use crate::field::DisplacementField;
use crate::parallel::Executor;

/// Largest accepted candidate count of the paper's method.
pub const MAX_CANDIDATES: usize = 1 << 24;
/// Estimated single-thread time (ns) of one landmark's recovery (for [`Executor::map`]'s
/// choice of serial or parallel).
const NS_PER_LANDMARK: f64 = 10_000.0;
/// Extra search reach (pixels) beyond `bound + max_residual` for the exact solver.
const SEARCH_MARGIN: f64 = 1.0;

/// Recovery method.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Method {
    /// The paper's integer search with `n_candidates` per axis.
    Paper {
        /// Candidates per axis (1..=2^24; clipped to the pixel count).
        n_candidates: usize,
    },
    /// Sub-pixel preimage of the bilinear map.
    Exact,
}

impl Method {
    /// Parses "paper" or "exact".
    pub fn parse(name: &str, n_candidates: usize) -> Result<Self> {
        if !(1..=MAX_CANDIDATES).contains(&n_candidates) {
            return Err(Error::invalid(
                "n_candidates",
                format!("must be in [1, {MAX_CANDIDATES}], got {n_candidates}"),
            ));
        }
        match name {
            "paper" => Ok(Method::Paper { n_candidates }),
            "exact" => Ok(Method::Exact),
            other => Err(Error::invalid(
                "method",
                format!("must be one of 'exact', 'paper', got {other:?}"),
            )),
        }
    }
}

/// One recovered landmark.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Recovered {
    /// Output (x, y); NaN for a non-finite input.
    pub point: [f64; 2],
    /// Visible in the output.
    pub visible: bool,
    /// Smallest residual |p + d(p) - L| found by the exact solver (NaN for non-finite input).
    pub residual: f64,
}

/// Recovers every landmark. `visible[k] == false` keeps landmark k invisible; a landmark is
/// also invisible when no domain point has residual <= `max_residual` or the recovered point
/// lies outside [0, W-1] x [0, H-1].
pub fn recover_landmarks(
    field: &DisplacementField,
    landmarks: &[[f64; 2]],
    visible: &[bool],
    method: Method,
    max_residual: f64,
    executor: &Executor,
) -> Result<Vec<Recovered>> {
    if visible.len() != landmarks.len() {
        return Err(Error::invalid(
            "visible",
            format!(
                "has {} entries but landmarks has {}",
                visible.len(),
                landmarks.len()
            ),
        ));
    }
    if !max_residual.is_finite() || max_residual <= 0.0 {
        return Err(Error::invalid(
            "max_residual",
            format!("must be finite and > 0, got {max_residual}"),
        ));
    }
    if let Method::Paper { n_candidates } = method {
        Method::parse("paper", n_candidates)?;
    }
    let items = try_collect(
        landmarks.iter().copied().zip(visible.iter().copied()),
        "landmarks",
    )?;
    let (w, h) = ((field.width() - 1) as f64, (field.height() - 1) as f64);
    let margin = max_residual + SEARCH_MARGIN;
    let tiles = exact::TileBounds::around(field, landmarks, margin)?;
    let work_ns = items.len() as f64 * NS_PER_LANDMARK;
    let recovered = executor.map(&items, work_ns, |&(target, was_visible)| {
        if !(target[0].is_finite() && target[1].is_finite()) {
            return Ok(Recovered {
                point: [f64::NAN, f64::NAN],
                visible: false,
                residual: f64::NAN,
            });
        }
        let solution = exact::solve(field, &tiles, target, margin);
        let point = match method {
            Method::Exact => solution.point,
            Method::Paper { n_candidates } => paper::recover(field, target, n_candidates)?,
        };
        let inside = (0.0..=w).contains(&point[0]) && (0.0..=h).contains(&point[1]);
        Ok(Recovered {
            point,
            visible: was_visible && inside && solution.residual <= max_residual,
            residual: solution.residual,
        })
    });
    recovered.into_iter().collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn visibility_rules() {
        let field = DisplacementField::uniform(20, 20, 3.0, 0.0);
        let marks = [
            [10.0, 10.0],
            [1.0, 5.0],
            [f64::NAN, 2.0],
            [10.0, 10.0],
            [30.0, 5.0],
        ];
        let vis = [true, true, true, false, true];
        let out =
            recover_landmarks(&field, &marks, &vis, Method::Exact, 1.0, &Executor::Serial).unwrap();
        assert!(out[0].visible && (out[0].point[0] - 7.0).abs() < 1e-9);
        // x = 1 comes from x = -2: content that left the frame.
        assert!(!out[1].visible && out[1].point[0] == 0.0);
        assert!(!out[2].visible && out[2].point[0].is_nan() && out[2].point[1].is_nan());
        assert!(!out[3].visible && (out[3].point[0] - 7.0).abs() < 1e-9);
        assert!(!out[4].visible);
        let paper = Method::parse("paper", 200).unwrap();
        let out = recover_landmarks(&field, &marks, &vis, paper, 1.0, &Executor::Serial).unwrap();
        assert_eq!(out[0].point, [7.0, 10.0]);
        assert!(out[0].visible && !out[1].visible && !out[2].visible);
    }

    #[test]
    fn parallel_equals_serial() {
        let imp = crate::rng::sample_impulses(80, 70, 3, 120.0, 1).unwrap();
        let field =
            DisplacementField::from_impulses(80, 70, &imp, 120.0, 15.0, &Executor::Serial).unwrap();
        let marks: Vec<[f64; 2]> = (0..16)
            .map(|k| [k as f64 * 4.1, 79.0 - k as f64 * 3.3])
            .collect();
        let vis = vec![true; marks.len()];
        let pool = Executor::with_threads(3).unwrap().with_min_work(0.0);
        for method in [Method::Exact, Method::parse("paper", 50).unwrap()] {
            let a = recover_landmarks(&field, &marks, &vis, method, 1.0, &Executor::Serial);
            let b = recover_landmarks(&field, &marks, &vis, method, 1.0, &pool);
            assert_eq!(a, b);
        }
    }

    #[test]
    fn rejects_bad_arguments() {
        let field = DisplacementField::uniform(5, 5, 0.0, 0.0);
        let e = &Executor::Serial;
        assert!(recover_landmarks(&field, &[[1.0, 1.0]], &[], Method::Exact, 1.0, e).is_err());
        assert!(recover_landmarks(&field, &[], &[], Method::Exact, 0.0, e).is_err());
        assert!(Method::parse("paper", 0).is_err());
        assert!(Method::parse("nearest", 10).is_err());
    }
}
