//! Composable geometry (SPEC §3.1): a chain of affine and elastic stages applied to images,
//! points and boxes with ONE resampling of the image.
//!
//! Stages act on content in the order they were added. Each stage has a forward map (its input
//! coordinates -> its output coordinates) and a backward map (output -> input): an affine
//! stage's is the inverse matrix; an elastic stage's is `q -> q + d(q)`, with `d` the bilinear
//! interpolation of its field's (dx, dy) grid, replicated beyond the grid's edge. An image is
//! resampled once from the original input, `out(p) = in(S(p))`, where `S` composes every
//! stage's backward map (the last stage's first; see [`map`]). Points go forward through every
//! stage ([`points`]); when the chain shrinks the image by more than
//! [`antialias::ANTIALIAS_SHRINK`], the input region the chain reads is box-reduced first
//! ([`antialias`]).
//!
//! Coordinates are `(x, y) = (column, row)` in pixels, pixel centres at integers, origin
//! top-left; shapes are `(height, width)`.

pub mod antialias;
pub mod map;
pub mod points;

use std::sync::Arc;

use crate::error::{compact, Error, Result};
use crate::field::{check_size, DisplacementField};
use crate::parallel::Executor;
use crate::remap::{remap, remap_nearest, Border, Image, Interpolation, Sample};
use crate::rotate::Rotation;

pub use map::ComposedMap;

/// Largest accepted |determinant| ratio below which an affine matrix counts as singular:
/// `|det| <= SINGULAR_DETERMINANT * max|coefficient|^2`.
const SINGULAR_DETERMINANT: f64 = 1e-12;

/// An affine stage: `forward` maps its input `(x, y, 1)` to its output, `backward` the other
/// way (row-major 2 x 3); its output is `height x width`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Affine {
    /// Input -> output.
    pub forward: [f64; 6],
    /// Output -> input (the inverse of `forward`).
    pub backward: [f64; 6],
    /// Output rows.
    pub height: usize,
    /// Output columns.
    pub width: usize,
}

/// One stage of a [`Chain`].
#[derive(Debug, Clone)]
pub enum Stage {
    /// An affine map onto a new canvas.
    Affine(Affine),
    /// An elastic warp on the current grid (the field's shape is the current shape).
    Elastic(Arc<DisplacementField>),
}

impl Stage {
    /// Output `(height, width)` of the stage.
    pub fn shape(&self) -> (usize, usize) {
        match self {
            Stage::Affine(a) => (a.height, a.width),
            Stage::Elastic(f) => (f.height(), f.width()),
        }
    }
}

/// An immutable chain of stages on a `height x width` input; each builder returns a new chain.
#[derive(Debug, Clone)]
pub struct Chain {
    height: usize,
    width: usize,
    stages: Vec<Stage>,
}

/// `outer(inner(p))` for row-major 2 x 3 affine matrices.
pub fn compose(outer: &[f64; 6], inner: &[f64; 6]) -> [f64; 6] {
    let (o, i) = (outer, inner);
    [
        o[0] * i[0] + o[1] * i[3],
        o[0] * i[1] + o[1] * i[4],
        o[0] * i[2] + o[1] * i[5] + o[2],
        o[3] * i[0] + o[4] * i[3],
        o[3] * i[1] + o[4] * i[4],
        o[3] * i[2] + o[4] * i[5] + o[5],
    ]
}

/// `m (x, y, 1)`.
#[inline]
pub fn apply_affine(m: &[f64; 6], p: [f64; 2]) -> [f64; 2] {
    [
        m[0] * p[0] + m[1] * p[1] + m[2],
        m[3] * p[0] + m[4] * p[1] + m[5],
    ]
}

/// The inverse of an affine matrix, or an error naming `matrix` when it is singular or not
/// finite.
pub fn invert_affine(m: &[f64; 6]) -> Result<[f64; 6]> {
    if m.iter().any(|v| !v.is_finite()) {
        return Err(Error::invalid(
            "matrix",
            format!("must be finite, got {m:?}"),
        ));
    }
    let det = m[0] * m[4] - m[1] * m[3];
    let scale = m[0].abs().max(m[1].abs()).max(m[3].abs()).max(m[4].abs());
    if det == 0.0 || det.abs() <= SINGULAR_DETERMINANT * scale * scale {
        return Err(Error::invalid(
            "matrix",
            format!("is not invertible (determinant {} of {m:?})", compact(det)),
        ));
    }
    let (a, b, d, e) = (m[0] / det, m[1] / det, m[3] / det, m[4] / det);
    let inverse = [e, -b, b * m[5] - e * m[2], -d, a, d * m[2] - a * m[5]];
    if inverse.iter().any(|v| !v.is_finite()) {
        return Err(Error::invalid(
            "matrix",
            format!("has no finite inverse: {m:?}"),
        ));
    }
    Ok(inverse)
}

impl Chain {
    /// The identity on a `height x width` input.
    pub fn new(height: usize, width: usize) -> Result<Self> {
        check_size(height, width)?;
        Ok(Chain {
            height,
            width,
            stages: Vec::new(),
        })
    }

    /// Input `(height, width)`.
    pub fn input_shape(&self) -> (usize, usize) {
        (self.height, self.width)
    }

    /// Output `(height, width)`: the last stage's.
    pub fn shape(&self) -> (usize, usize) {
        self.stages
            .last()
            .map_or((self.height, self.width), Stage::shape)
    }

    /// The stages in the order they act on content.
    pub fn stages(&self) -> &[Stage] {
        &self.stages
    }

    fn with(&self, stage: Stage) -> Self {
        let mut stages = self.stages.clone();
        stages.push(stage);
        Chain {
            height: self.height,
            width: self.width,
            stages,
        }
    }

    fn push_affine(&self, forward: [f64; 6], backward: [f64; 6], shape: (usize, usize)) -> Self {
        self.with(Stage::Affine(Affine {
            forward,
            backward,
            height: shape.0,
            width: shape.1,
        }))
    }

    /// Appends a forward affine map (input `(x, y, 1)` -> output) onto an `out_shape` canvas
    /// (default: the current shape). The matrix must be finite and invertible.
    pub fn affine(&self, forward: [f64; 6], out_shape: Option<(usize, usize)>) -> Result<Self> {
        let backward = invert_affine(&forward)?;
        let shape = out_shape.unwrap_or_else(|| self.shape());
        check_size(shape.0, shape.1).map_err(|e| rename(e, "out_shape"))?;
        Ok(self.push_affine(forward, backward, shape))
    }

    /// Appends the rotation of [`Rotation::new`] of the current canvas by `angle_deg`
    /// (counter-clockwise on screen) about `center` (default: the canvas centre
    /// ((W-1)/2, (H-1)/2)); `expand` enlarges the canvas to hold the whole rotated one.
    pub fn rotate(&self, angle_deg: f64, center: Option<[f64; 2]>, expand: bool) -> Result<Self> {
        let (h, w) = self.shape();
        let center = center.unwrap_or([(w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0]);
        let rotation = Rotation::new(h, w, angle_deg, center, expand)?;
        Ok(self.push_affine(
            rotation.matrix,
            rotation.inverse(),
            (rotation.height, rotation.width),
        ))
    }

    /// Appends a crop: output pixel (0, 0) is the current point (x, y) (sub-pixel allowed);
    /// the output is `height x width`. The window must overlap the current canvas.
    pub fn crop(&self, x: f64, y: f64, width: usize, height: usize) -> Result<Self> {
        if !(x.is_finite() && y.is_finite()) {
            return Err(Error::invalid(
                "x/y",
                format!("must be finite, got ({}, {})", compact(x), compact(y)),
            ));
        }
        check_size(height, width).map_err(|e| rename(e, "width/height"))?;
        let (h, w) = self.shape();
        let overlaps = x <= (w - 1) as f64
            && x + (width - 1) as f64 >= 0.0
            && y <= (h - 1) as f64
            && y + (height - 1) as f64 >= 0.0;
        if !overlaps {
            return Err(Error::invalid(
                "crop",
                format!(
                    "window x={}, y={}, width={width}, height={height} lies outside the \
                     current {h} x {w} (height x width) canvas",
                    compact(x),
                    compact(y)
                ),
            ));
        }
        Ok(self.push_affine(
            [1.0, 0.0, -x, 0.0, 1.0, -y],
            [1.0, 0.0, x, 0.0, 1.0, y],
            (height, width),
        ))
    }

    /// Appends a resize to `height x width` with the pixel-centre convention of cv2.resize:
    /// `x_out = (x_in + 0.5) * W_out / W_in - 0.5` (same in y).
    pub fn resize(&self, height: usize, width: usize) -> Result<Self> {
        check_size(height, width)?;
        let (h, w) = self.shape();
        let (sx, sy) = (width as f64 / w as f64, height as f64 / h as f64);
        let (rx, ry) = (w as f64 / width as f64, h as f64 / height as f64);
        Ok(self.push_affine(
            [sx, 0.0, 0.5 * sx - 0.5, 0.0, sy, 0.5 * sy - 0.5],
            [rx, 0.0, 0.5 * rx - 0.5, 0.0, ry, 0.5 * ry - 0.5],
            (height, width),
        ))
    }

    /// Appends an elastic warp by `field`, which must have the current shape.
    pub fn elastic(&self, field: Arc<DisplacementField>) -> Result<Self> {
        let (h, w) = self.shape();
        if (field.height(), field.width()) != (h, w) {
            return Err(Error::invalid(
                "field",
                format!(
                    "shape {} x {} does not match the current {h} x {w}",
                    field.height(),
                    field.width()
                ),
            ));
        }
        Ok(self.with(Stage::Elastic(field)))
    }

    /// The composed backward map `S` (output pixel -> input point).
    pub fn composed(&self) -> ComposedMap<'_> {
        ComposedMap::new(self)
    }

    /// `S(p)` for every output pixel, row-major (`height * width` points of the output).
    pub fn source_map(&self, executor: &Executor) -> Result<Vec<[f64; 2]>> {
        self.composed().sources(self.shape(), executor)
    }

    /// Resamples `image` (the input shape) once through the chain: `out(p) = image(S(p))`.
    /// With `antialias` and bilinear interpolation, a chain that shrinks by more than
    /// [`antialias::ANTIALIAS_SHRINK`] first box-reduces the region it reads (nearest
    /// interpolation never prefilters: its output holds only input values).
    #[allow(clippy::too_many_arguments)]
    pub fn apply_image<T: Sample>(
        &self,
        image: Image<'_, T>,
        border: Border,
        fill: &[f64],
        interpolation: Interpolation,
        antialias: bool,
        executor: &Executor,
    ) -> Result<Vec<T>> {
        if (image.height(), image.width()) != (self.height, self.width) {
            return Err(Error::invalid(
                "image",
                format!(
                    "shape {} x {} does not match the chain's input {} x {}",
                    image.height(),
                    image.width(),
                    self.height,
                    self.width
                ),
            ));
        }
        let (out_h, out_w) = self.shape();
        let map = self.composed();
        match interpolation {
            Interpolation::Nearest => {
                remap_nearest(image, out_h, out_w, &map, border, fill, executor)
            }
            Interpolation::Bilinear => {
                let scale = map.scale();
                if !(antialias && antialias::needs_prefilter(scale)) {
                    return remap(image, out_h, out_w, &map, border, fill, executor);
                }
                let boxes = antialias::source_boxes(&map, (out_h, out_w), executor)?;
                let in_shape = (self.height, self.width);
                let Some(plan) = antialias::Plan::new(scale, &boxes, in_shape, border) else {
                    return remap(image, out_h, out_w, &map, border, fill, executor);
                };
                let reduced = plan.reduce(image, border, fill, executor)?;
                let (rh, rw) = plan.shape();
                let small = Image::new(&reduced, rh, rw, image.channels())?;
                let into_reduced = map::Followed {
                    map: &map,
                    then: plan.to_reduced(),
                };
                remap(small, out_h, out_w, &into_reduced, border, fill, executor)
            }
        }
    }
}

/// The same error naming another argument.
fn rename(error: Error, argument: &'static str) -> Error {
    match error {
        Error::InvalidArgument { reason, .. } => Error::InvalidArgument { argument, reason },
        other => other,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::remap::ElasticMap;

    fn image(h: usize, w: usize, c: usize) -> Vec<u8> {
        let mut rng = crate::rng::PortableRng::new(3);
        (0..h * w * c)
            .map(|_| (rng.next_f64() * 256.0) as u8)
            .collect()
    }

    #[test]
    fn input_shape_stays_the_constructed_one_through_every_stage() {
        let chain = Chain::new(37, 51).unwrap();
        assert_eq!((chain.input_shape(), chain.shape()), ((37, 51), (37, 51)));
        let chain = chain.resize(20, 30).unwrap().crop(2.0, 3.0, 11, 7).unwrap();
        assert_eq!(chain.input_shape(), (37, 51));
        assert_eq!(chain.shape(), (7, 11));
    }

    #[test]
    fn inverse_inverts_and_singular_matrices_are_refused() {
        let m = [1.5, 0.3, -4.0, -0.2, 0.8, 7.0];
        let inv = invert_affine(&m).unwrap();
        let id = compose(&inv, &m);
        for (v, e) in id.iter().zip([1.0, 0.0, 0.0, 0.0, 1.0, 0.0]) {
            assert!((v - e).abs() < 1e-12);
        }
        assert!(invert_affine(&[1.0, 2.0, 0.0, 2.0, 4.0, 0.0]).is_err());
        assert!(invert_affine(&[0.0; 6]).is_err());
        assert!(invert_affine(&[f64::NAN, 0.0, 0.0, 0.0, 1.0, 0.0]).is_err());
    }

    /// The argument an error names.
    fn blamed<T: std::fmt::Debug>(result: Result<T>) -> &'static str {
        match result {
            Err(Error::InvalidArgument { argument, .. }) => argument,
            other => panic!("expected an argument error, got {other:?}"),
        }
    }

    #[test]
    fn crop_windows_may_touch_the_canvas_by_one_pixel_centre_on_every_side() {
        // A 10 x 20 (height x width) canvas: pixel centres x in [0, 19], y in [0, 9]; a
        // 5 x 5 window reaches 4 px right of and below its origin.
        let chain = Chain::new(10, 20).unwrap();
        for (x, y) in [
            (19.0, 0.0),
            (-4.0, 0.0),
            (0.0, 9.0),
            (0.0, -4.0),
            (19.0, 9.0),
        ] {
            assert!(chain.crop(x, y, 5, 5).is_ok(), "({x}, {y})");
        }
        for (x, y) in [
            (19.5, 0.0),
            (-4.5, 0.0),
            (0.0, 9.5),
            (0.0, -4.5),
            (20.0, 10.0),
        ] {
            assert_eq!(blamed(chain.crop(x, y, 5, 5)), "crop", "({x}, {y})");
        }
        for (x, y) in [
            (f64::NAN, 0.0),
            (0.0, f64::NAN),
            (0.0, f64::INFINITY),
            (f64::NEG_INFINITY, 0.0),
        ] {
            assert_eq!(blamed(chain.crop(x, y, 5, 5)), "x/y", "({x}, {y})");
        }
        assert_eq!(blamed(chain.crop(0.0, 0.0, 0, 5)), "width/height");
    }

    #[test]
    fn singularity_is_judged_relative_to_the_matrix_scale() {
        // det = s^2 for the scaled identity and ~1e-14 s^2 for the nearly singular one: the
        // test |det| <= 1e-12 max|coefficient|^2 must give the same answer at every scale.
        for s in [1e-9, 1e-3, 1.0, 1e3, 1e9] {
            let inv = invert_affine(&[s, 0.0, 2.0, 0.0, s, -3.0]).unwrap();
            let expected = [1.0 / s, 0.0, -2.0 / s, 0.0, 1.0 / s, 3.0 / s];
            for (v, e) in inv.iter().zip(expected) {
                assert!((v - e).abs() <= 1e-15 * e.abs(), "scale {s}: {inv:?}");
            }
            let nearly = [s, s, 0.0, s, s * (1.0 + 1e-14), 0.0];
            let det = nearly[0] * nearly[4] - nearly[1] * nearly[3];
            assert!(
                det != 0.0 && det.abs() < 2e-14 * s * s,
                "scale {s}: det {det}"
            );
            let error = invert_affine(&nearly).unwrap_err().to_string();
            assert!(
                error.contains("matrix") && error.contains("not invertible"),
                "{error}"
            );
        }
        // Finite and well-conditioned, but the inverse's offset overflows.
        let error = invert_affine(&[1e-150, 0.0, 1e300, 0.0, 1e-150, 0.0])
            .unwrap_err()
            .to_string();
        assert!(
            error.contains("matrix") && error.contains("no finite inverse"),
            "{error}"
        );
    }

    #[test]
    fn single_stages_give_the_bits_of_warp_and_rotate() {
        let (h, w, c) = (37, 51, 3);
        let data = image(h, w, c);
        let img = Image::new(&data, h, w, c).unwrap();
        let e = &Executor::Serial;
        let imp = crate::rng::sample_impulses(h, w, 3, 60.0, 4).unwrap();
        let field = DisplacementField::from_impulses(h, w, &imp, 60.0, 8.0, e).unwrap();
        let chain = Chain::new(h, w).unwrap();
        for border in [Border::Constant, Border::Replicate, Border::Reflect] {
            let elastic = chain.elastic(Arc::new(field.clone())).unwrap();
            let bilinear = Interpolation::Bilinear;
            let a = elastic
                .apply_image(img, border, &[9.0], bilinear, true, e)
                .unwrap();
            let b = remap(img, h, w, &ElasticMap(&field), border, &[9.0], e).unwrap();
            assert_eq!(a, b);
            let rot = Rotation::new(h, w, 33.0, [20.0, 10.0], true).unwrap();
            let rotated = chain.rotate(33.0, Some([20.0, 10.0]), true).unwrap();
            assert_eq!(rotated.shape(), (rot.height, rot.width));
            let a = rotated
                .apply_image(img, border, &[9.0], bilinear, true, e)
                .unwrap();
            let b = crate::rotate::rotate(img, &rot, border, &[9.0], e).unwrap();
            assert_eq!(a, b);
        }
    }

    #[test]
    fn composed_map_is_the_stagewise_composition() {
        let e = &Executor::Serial;
        let field = Arc::new(DisplacementField::uniform(40, 30, 1.25, -0.5));
        let chain = Chain::new(50, 60)
            .unwrap()
            .crop(5.5, 3.0, 30, 40)
            .unwrap()
            .elastic(field)
            .unwrap()
            .resize(20, 15)
            .unwrap()
            .rotate(90.0, None, true)
            .unwrap();
        assert_eq!(chain.shape(), (15, 20));
        let sources = chain.source_map(e).unwrap();
        assert_eq!(sources.len(), 15 * 20);
        // By hand: rotation back, resize back (x2), uniform shift, crop offset.
        for (i, s) in sources.iter().enumerate() {
            let (x, y) = ((i % 20) as f64, (i / 20) as f64);
            // Quarter turn CCW of a 15 x 20 canvas: output (x, y) <- input (14 - y, x).
            let (rx, ry) = (14.0 - y, x);
            let (qx, qy) = ((rx + 0.5) * 2.0 - 0.5, (ry + 0.5) * 2.0 - 0.5);
            let expected = [qx + 1.25 + 5.5, qy - 0.5 + 3.0];
            assert!((s[0] - expected[0]).abs() < 1e-9 && (s[1] - expected[1]).abs() < 1e-9);
        }
    }

    #[test]
    fn rejects_bad_stages() {
        let chain = Chain::new(10, 20).unwrap();
        assert!(Chain::new(0, 3).is_err());
        assert!(chain.crop(25.0, 0.0, 5, 5).is_err());
        assert!(chain.crop(-5.0, 0.0, 5, 5).is_err());
        assert!(chain.crop(-4.0, 0.0, 5, 5).is_ok());
        assert!(chain.crop(0.0, 0.0, 0, 5).is_err());
        assert!(chain.crop(f64::NAN, 0.0, 5, 5).is_err());
        assert!(chain.resize(0, 5).is_err());
        assert!(chain.affine([1.0, 0.0, 0.0, 2.0, 0.0, 0.0], None).is_err());
        assert!(chain
            .affine([1.0, 0.0, 0.0, 0.0, 1.0, 0.0], Some((0, 3)))
            .is_err());
        let wrong = Arc::new(DisplacementField::uniform(10, 21, 0.0, 0.0));
        assert!(chain.elastic(wrong).is_err());
        assert!(chain.rotate(f64::INFINITY, None, true).is_err());
        let data = vec![0u8; 10 * 21];
        let img = Image::new(&data, 10, 21, 1).unwrap();
        let e = &Executor::Serial;
        let bilinear = Interpolation::Bilinear;
        assert!(chain
            .apply_image(img, Border::Constant, &[0.0], bilinear, false, e)
            .is_err());
    }
}
