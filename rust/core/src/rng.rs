//! Portable seeded random numbers and the impulse sampling of SPEC §1.1.
//!
//! Pcg64 (XSL-RR 128/64) seeded from a `u64`; the conversions to `f64` and to bounded
//! integers are written here, so one seed gives the same draws on every platform.

use rand_core::{Rng, SeedableRng};
use rand_pcg::Pcg64;

use crate::error::{Error, Result};
use crate::field::{Impulses, MAX_IMPULSES};

/// Bits of a uniform `f64` in [0, 1).
const MANTISSA_BITS: u32 = 53;

/// Seeded generator with portable conversions.
pub struct PortableRng(Pcg64);

impl PortableRng {
    /// A generator for `seed`.
    pub fn new(seed: u64) -> Self {
        PortableRng(Pcg64::seed_from_u64(seed))
    }

    /// Next raw 64-bit draw.
    pub fn next_u64(&mut self) -> u64 {
        self.0.next_u64()
    }

    /// Uniform in [0, 1) with 53 random bits.
    pub fn next_f64(&mut self) -> f64 {
        let scale = 1.0 / (1u64 << MANTISSA_BITS) as f64;
        (self.next_u64() >> (64 - MANTISSA_BITS)) as f64 * scale
    }

    /// Uniform integer in [0, n), unbiased (Lemire's widening multiply with rejection).
    /// `n` must be positive.
    pub fn below(&mut self, n: u64) -> u64 {
        debug_assert!(n > 0);
        let threshold = n.wrapping_neg() % n;
        loop {
            let product = u128::from(self.next_u64()) * u128::from(n);
            if (product as u64) >= threshold {
                return (product >> 64) as u64;
            }
        }
    }

    /// Uniform in [-half_width, half_width).
    pub fn symmetric(&mut self, half_width: f64) -> f64 {
        half_width * (2.0 * self.next_f64() - 1.0)
    }
}

/// Draws `n_points` impulses for an `height x width` image: for each impulse in turn
/// x in [0, width), y in [0, height) (integers), u, v in [-alpha, alpha).
pub fn sample_impulses(
    height: usize,
    width: usize,
    n_points: usize,
    alpha: f64,
    seed: u64,
) -> Result<Impulses> {
    if height == 0 || width == 0 {
        return Err(Error::invalid(
            "height/width",
            format!("must be >= 1, got {height} x {width}"),
        ));
    }
    if n_points > MAX_IMPULSES {
        return Err(Error::invalid(
            "n_points",
            format!("must be <= {MAX_IMPULSES}, got {n_points}"),
        ));
    }
    if !alpha.is_finite() || alpha < 0.0 {
        return Err(Error::invalid(
            "alpha",
            format!(
                "must be finite and >= 0, got {}",
                crate::error::compact(alpha)
            ),
        ));
    }
    let mut rng = PortableRng::new(seed);
    let mut points = Vec::with_capacity(n_points);
    let mut values = Vec::with_capacity(n_points);
    for _ in 0..n_points {
        let x = rng.below(width as u64) as f64;
        let y = rng.below(height as u64) as f64;
        let u = rng.symmetric(alpha);
        let v = rng.symmetric(alpha);
        points.push([x, y]);
        values.push([u, v]);
    }
    Ok(Impulses { points, values })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn golden_first_draws_of_seed_zero() {
        let mut rng = PortableRng::new(0);
        let raw: Vec<u64> = (0..3).map(|_| rng.next_u64()).collect();
        assert_eq!(raw, GOLDEN_RAW_SEED0);
        let mut rng = PortableRng::new(0);
        assert_eq!(
            rng.next_f64(),
            (GOLDEN_RAW_SEED0[0] >> 11) as f64 / 9007199254740992.0
        );
        let imp = sample_impulses(100, 200, 2, 500.0, 0).unwrap();
        assert_eq!(imp.points, GOLDEN_POINTS_SEED0);
        assert_eq!(imp.values, GOLDEN_VALUES_SEED0);
    }

    const GOLDEN_RAW_SEED0: [u64; 3] = [
        2354861276966075475,
        6411218084291373563,
        13092586260176364081,
    ];
    const GOLDEN_POINTS_SEED0: [[f64; 2]; 2] = [[25.0, 34.0], [171.0, 16.0]];
    const GOLDEN_VALUES_SEED0: [[f64; 2]; 2] = [
        [209.75052333685395, -461.07298818233164],
        [-300.88412707283874, 6.039764665974223],
    ];

    #[test]
    fn below_is_in_range_and_covers_it() {
        let mut rng = PortableRng::new(7);
        let mut seen = [false; 5];
        for _ in 0..1000 {
            let k = rng.below(5) as usize;
            seen[k] = true;
        }
        assert!(seen.iter().all(|&s| s));
        assert_eq!(rng.below(1), 0);
    }

    #[test]
    fn f64_draws_are_in_unit_interval() {
        let mut rng = PortableRng::new(3);
        for _ in 0..10_000 {
            let u = rng.next_f64();
            assert!((0.0..1.0).contains(&u));
        }
    }

    #[test]
    fn same_seed_same_impulses() {
        let a = sample_impulses(50, 60, 5, 10.0, 42).unwrap();
        let b = sample_impulses(50, 60, 5, 10.0, 42).unwrap();
        let c = sample_impulses(50, 60, 5, 10.0, 43).unwrap();
        assert_eq!(a, b);
        assert_ne!(a, c);
        for (p, v) in a.points.iter().zip(&a.values) {
            assert!(p[0] >= 0.0 && p[0] < 60.0 && p[0].fract() == 0.0);
            assert!(p[1] >= 0.0 && p[1] < 50.0 && p[1].fract() == 0.0);
            assert!(v[0].abs() <= 10.0 && v[1].abs() <= 10.0);
        }
    }

    fn refused(result: Result<Impulses>) -> &'static str {
        match result {
            Err(Error::InvalidArgument { argument, .. }) => argument,
            other => panic!("expected an invalid argument, got {other:?}"),
        }
    }

    #[test]
    fn impulse_arguments_are_checked_at_their_limits() {
        // An empty image on either axis, and more than MAX_IMPULSES impulses, are refused.
        assert_eq!(refused(sample_impulses(0, 7, 1, 1.0, 0)), "height/width");
        assert_eq!(refused(sample_impulses(7, 0, 1, 1.0, 0)), "height/width");
        let most = sample_impulses(1, 1, MAX_IMPULSES, 1.0, 0).unwrap();
        assert_eq!(most.points.len(), MAX_IMPULSES);
        assert_eq!(
            refused(sample_impulses(1, 1, MAX_IMPULSES + 1, 1.0, 0)),
            "n_points"
        );
        // alpha = 0 (and -0) is a valid, flat field; negative or non-finite alpha is not.
        for zero in [0.0, -0.0] {
            let flat = sample_impulses(4, 5, 3, zero, 9).unwrap();
            assert!(flat.values.iter().flatten().all(|&v| v == 0.0));
        }
        for alpha in [-1e-300, -2.0, f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            assert_eq!(
                refused(sample_impulses(4, 5, 3, alpha, 9)),
                "alpha",
                "{alpha}"
            );
        }
    }
}
