//! Rotation of an image with its landmarks and bounding box (SPEC §1.4).
//!
//! Counter-clockwise on screen by `angle_deg` (the sign of cv2.getRotationMatrix2D) about
//! `center`; with `expand` the canvas grows to hold the whole rotated image (pixel centres),
//! the content centred in it. The forward matrix maps input (x, y, 1) to output (x, y).

use crate::error::{compact, Error, Result};
use crate::parallel::Executor;
use crate::remap::{remap, AffineMap, Border, Image, Sample};

/// Tolerance for a rotated extent that is an integer up to rounding.
const EXTENT_TOLERANCE: f64 = 1e-6;
/// Largest accepted output side, in pixels.
const MAX_SIDE: f64 = (1u64 << 20) as f64;
/// Largest accepted distance (pixels, per axis) of the centre from the image: farther centres
/// only move the content off the canvas, and their translations lose the pixel positions to
/// rounding (a 1e16 px translation has no sub-pixel digits left in float64).
pub const MAX_CENTER_DISTANCE: f64 = (1u64 << 20) as f64;

/// The geometry of one rotation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rotation {
    /// Forward 2 x 3 affine map, row-major.
    pub matrix: [f64; 6],
    /// Output rows.
    pub height: usize,
    /// Output columns.
    pub width: usize,
}

/// cos and sin of `angle_deg`, exact at multiples of 90 degrees.
fn cos_sin(angle_deg: f64) -> (f64, f64) {
    // In [0, 360]: rem_euclid can round up to exactly 360 for tiny negative angles.
    let reduced = angle_deg.rem_euclid(360.0);
    let quarter = reduced / 90.0;
    if quarter.fract() == 0.0 {
        return match (quarter as u32) % 4 {
            0 => (1.0, 0.0),
            1 => (0.0, 1.0),
            2 => (-1.0, 0.0),
            _ => (0.0, -1.0),
        };
    }
    let r = reduced.to_radians();
    (r.cos(), r.sin())
}

impl Rotation {
    /// The rotation of an `height x width` image by `angle_deg` about `center` (x, y).
    pub fn new(
        height: usize,
        width: usize,
        angle_deg: f64,
        center: [f64; 2],
        expand: bool,
    ) -> Result<Self> {
        crate::field::check_size(height, width)?;
        if !angle_deg.is_finite() {
            return Err(Error::invalid(
                "angle_deg",
                format!("must be finite, got {}", compact(angle_deg)),
            ));
        }
        if !(center[0].is_finite() && center[1].is_finite()) {
            return Err(Error::invalid(
                "center",
                format!("must be finite, got {center:?}"),
            ));
        }
        let extents = [(width - 1) as f64, (height - 1) as f64];
        if (0..2).any(|k| {
            !(-MAX_CENTER_DISTANCE..=extents[k] + MAX_CENTER_DISTANCE).contains(&center[k])
        }) {
            return Err(Error::invalid(
                "center",
                format!(
                    "({}, {}) lies more than {MAX_CENTER_DISTANCE} px outside the {height} x \
                     {width} (height x width) image",
                    compact(center[0]),
                    compact(center[1])
                ),
            ));
        }
        let (c, s) = cos_sin(angle_deg);
        let [cx, cy] = center;
        let mut m = [
            c,
            s,
            (1.0 - c) * cx - s * cy,
            -s,
            c,
            s * cx + (1.0 - c) * cy,
        ];
        if !expand {
            return Ok(Rotation {
                matrix: m,
                height,
                width,
            });
        }
        let (w1, h1) = ((width - 1) as f64, (height - 1) as f64);
        let corners = [[0.0, 0.0], [w1, 0.0], [0.0, h1], [w1, h1]];
        let mut lo = [f64::INFINITY; 2];
        let mut hi = [f64::NEG_INFINITY; 2];
        for p in corners {
            let q = apply(&m, p);
            for k in 0..2 {
                lo[k] = lo[k].min(q[k]);
                hi[k] = hi[k].max(q[k]);
            }
        }
        let mut sides = [0usize; 2];
        for k in 0..2 {
            let span = hi[k] - lo[k];
            let side = (span + 1.0 - EXTENT_TOLERANCE).ceil().max(1.0);
            if side > MAX_SIDE {
                return Err(Error::invalid("image", "rotated canvas too large"));
            }
            sides[k] = side as usize;
            // Centre the content: its span sits in the middle of the (side - 1) range.
            m[2 + 3 * k] += (side - 1.0 - span) / 2.0 - lo[k];
        }
        Ok(Rotation {
            matrix: m,
            width: sides[0],
            height: sides[1],
        })
    }

    /// The inverse map (output -> input).
    pub fn inverse(&self) -> [f64; 6] {
        let m = &self.matrix;
        // Rotation block is orthonormal: inverse = transpose.
        let (a, b, d, e) = (m[0], m[1], m[3], m[4]);
        let (tx, ty) = (m[2], m[5]);
        [a, d, -(a * tx + d * ty), b, e, -(b * tx + e * ty)]
    }

    /// Forward map of a point (NaN stays NaN).
    pub fn apply(&self, p: [f64; 2]) -> [f64; 2] {
        apply(&self.matrix, p)
    }

    /// Axis-aligned hull of the rotated box (x1, y1, x2, y2), clipped to the canvas
    /// [0, W-1] x [0, H-1].
    pub fn bbox(&self, bbox: [f64; 4]) -> [f64; 4] {
        let [x1, y1, x2, y2] = bbox;
        let mut lo = [f64::INFINITY; 2];
        let mut hi = [f64::NEG_INFINITY; 2];
        for p in [[x1, y1], [x2, y1], [x1, y2], [x2, y2]] {
            let q = self.apply(p);
            for k in 0..2 {
                lo[k] = lo[k].min(q[k]);
                hi[k] = hi[k].max(q[k]);
            }
        }
        let (wx, hy) = ((self.width - 1) as f64, (self.height - 1) as f64);
        [
            lo[0].clamp(0.0, wx),
            lo[1].clamp(0.0, hy),
            hi[0].clamp(0.0, wx),
            hi[1].clamp(0.0, hy),
        ]
    }
}

fn apply(m: &[f64; 6], p: [f64; 2]) -> [f64; 2] {
    [
        m[0] * p[0] + m[1] * p[1] + m[2],
        m[3] * p[0] + m[4] * p[1] + m[5],
    ]
}

/// Rotates `image` with bilinear sampling; returns the output buffer (row-major,
/// `rotation.height x rotation.width x channels`).
pub fn rotate<T: Sample>(
    image: Image<'_, T>,
    rotation: &Rotation,
    border: Border,
    fill: &[f64],
    executor: &Executor,
) -> Result<Vec<T>> {
    remap(
        image,
        rotation.height,
        rotation.width,
        &AffineMap(rotation.inverse()),
        border,
        fill,
        executor,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn image(h: usize, w: usize) -> Vec<u8> {
        (0..h * w).map(|i| (i * 13 % 251) as u8).collect()
    }

    #[test]
    fn quarter_turn_is_transpose_and_flip() {
        let (h, w) = (5, 8);
        let data = image(h, w);
        let img = Image::new(&data, h, w, 1).unwrap();
        let centre = [(w - 1) as f64 / 2.0, (h - 1) as f64 / 2.0];
        let rot = Rotation::new(h, w, 90.0, centre, true).unwrap();
        assert_eq!((rot.height, rot.width), (w, h));
        let out = rotate(img, &rot, Border::Constant, &[0.0], &Executor::Serial).unwrap();
        // Counter-clockwise on screen: out[r][c] = in[c][w - 1 - r] (numpy rot90).
        for r in 0..w {
            for c in 0..h {
                assert_eq!(out[r * h + c], data[c * w + (w - 1 - r)]);
            }
        }
        let back = Rotation::new(w, h, -90.0, [0.0, 0.0], true).unwrap();
        let img2 = Image::new(&out, w, h, 1).unwrap();
        let again = rotate(img2, &back, Border::Constant, &[0.0], &Executor::Serial).unwrap();
        assert_eq!(again, data);
    }

    #[test]
    fn landmarks_follow_the_matrix() {
        let (h, w) = (40, 60);
        let rot = Rotation::new(h, w, 30.0, [20.0, 10.0], true).unwrap();
        // A single bright pixel lands where the matrix sends it.
        let mut data = vec![0.0f32; h * w];
        data[25 * w + 17] = 1.0;
        let img = Image::new(&data, h, w, 1).unwrap();
        let out = rotate(img, &rot, Border::Constant, &[0.0], &Executor::Serial).unwrap();
        let q = rot.apply([17.0, 25.0]);
        let (mut cx, mut cy, mut mass) = (0.0, 0.0, 0.0);
        for (i, v) in out.iter().enumerate() {
            let v = *v as f64;
            cx += v * (i % rot.width) as f64;
            cy += v * (i / rot.width) as f64;
            mass += v;
        }
        assert!((cx / mass - q[0]).abs() < 0.05 && (cy / mass - q[1]).abs() < 0.05);
        // Inverse really inverts; corners stay on the canvas.
        let inv = rot.inverse();
        let back = apply(&inv, q);
        assert!((back[0] - 17.0).abs() < 1e-9 && (back[1] - 25.0).abs() < 1e-9);
        for p in [[0.0, 0.0], [59.0, 0.0], [0.0, 39.0], [59.0, 39.0]] {
            let q = rot.apply(p);
            assert!(q[0] > -1e-9 && q[0] < rot.width as f64 - 1.0 + 1e-9);
            assert!(q[1] > -1e-9 && q[1] < rot.height as f64 - 1.0 + 1e-9);
        }
        assert!(rot.apply([f64::NAN, 1.0])[0].is_nan());
    }

    #[test]
    fn bbox_is_the_clipped_hull() {
        let rot = Rotation::new(10, 10, 90.0, [4.5, 4.5], false).unwrap();
        assert_eq!(rot.bbox([1.0, 2.0, 3.0, 6.0]), [2.0, 6.0, 6.0, 8.0]);
        assert_eq!(rot.bbox([-5.0, -5.0, 20.0, 20.0]), [0.0, 0.0, 9.0, 9.0]);
    }

    #[test]
    fn exact_quarter_turns_and_tiny_angles() {
        assert_eq!(cos_sin(-1e-300), (1.0, 0.0));
        assert_eq!(cos_sin(360.0), (1.0, 0.0));
        assert_eq!(cos_sin(-90.0), (0.0, -1.0));
        assert_eq!(cos_sin(180.0), (-1.0, 0.0));
        let (c, s) = cos_sin(30.0);
        assert!((c - 3f64.sqrt() / 2.0).abs() < 1e-15 && (s - 0.5).abs() < 1e-15);
    }

    #[test]
    fn rejects_bad_arguments() {
        assert!(Rotation::new(3, 3, f64::NAN, [0.0, 0.0], true).is_err());
        assert!(Rotation::new(3, 3, 10.0, [f64::INFINITY, 0.0], true).is_err());
        assert!(Rotation::new(0, 3, 10.0, [0.0, 0.0], true).is_err());
        // At most MAX_CENTER_DISTANCE outside [0, 2] x [0, 2].
        let edge = MAX_CENTER_DISTANCE;
        assert!(Rotation::new(3, 3, 10.0, [edge + 2.0, -edge], true).is_ok());
        assert!(Rotation::new(3, 3, 10.0, [edge + 3.0, 0.0], true).is_err());
        assert!(Rotation::new(3, 3, 10.0, [0.0, -edge - 1.0], false).is_err());
        assert!(Rotation::new(3, 3, 10.0, [1e308, 1e308], true).is_err());
    }

    #[test]
    fn centres_outside_the_image_are_accepted_up_to_two_to_the_twenty_px() {
        // Kills MAX_CENTER_DISTANCE = 1 << 20 -> 1 >> 20 (0: every centre off the image
        // refused), which rejects_bad_arguments cannot see (it reads the constant).
        assert!(Rotation::new(3, 3, 10.0, [-1000.0, 1002.0], true).is_ok());
        assert!(Rotation::new(3, 3, 10.0, [-1048576.0, 1048578.0], false).is_ok());
        assert!(Rotation::new(3, 3, 10.0, [-1048577.0, 0.0], false).is_err());
        assert!(Rotation::new(3, 3, 10.0, [0.0, 1048579.0], false).is_err());
    }
}
