//! The composed backward map `S` of a chain, evaluated per output pixel.
//!
//! `S = B_1 o B_2 o ... o B_n` for stages `1..n` with backward maps `B_i`: an output pixel goes
//! through the last stage's backward map first. Neighbouring affine stages are folded into one
//! matrix. The first step (the last stage) sees integer pixels: an elastic one reads its field
//! directly there; later elastic steps interpolate their field bilinearly at the (non-integer)
//! point, clamped to the grid (the field replicated beyond its edge). A run of output pixels is
//! evaluated step by step into a buffer and handed to the remap kernels as explicit sources
//! (the uint8 AVX2 kernel included); a chain of a single elastic stage takes the kernel's
//! direct displacement reads instead, exactly as `warp_image`.

use crate::error::Result;
use crate::field::DisplacementField;
use crate::parallel::Executor;
use crate::remap::{with_run_buffer, Coordinates, ElasticMap, SourceMap};

use super::{apply_affine, compose, Chain, Stage};

/// Estimated single-thread time (ns) of one step at one pixel (for the choice of serial or
/// parallel evaluation of [`ComposedMap::sources`]).
const NS_PER_STEP: f64 = 3.0;

/// One backward step of a [`ComposedMap`].
#[derive(Debug, Clone, Copy)]
enum Step<'a> {
    /// `m (x, y, 1)`.
    Affine([f64; 6]),
    /// `q + d(q)`.
    Elastic(&'a DisplacementField),
}

/// The composed backward map of a [`Chain`] (see the module documentation).
#[derive(Debug, Clone)]
pub struct ComposedMap<'a> {
    /// In evaluation order: the last stage's step first.
    steps: Vec<Step<'a>>,
}

/// `q + d(q)` with `d` the bilinear interpolation of the field's grid at `q` clamped to the
/// grid; a non-finite `q` is returned as it is.
#[inline]
fn displace(field: &DisplacementField, q: [f64; 2]) -> [f64; 2] {
    let (w, h) = (field.width(), field.height());
    let x = q[0].clamp(0.0, (w - 1) as f64);
    let y = q[1].clamp(0.0, (h - 1) as f64);
    if !(x.is_finite() && y.is_finite()) {
        return q;
    }
    // x, y >= 0: truncation is the floor.
    let x0 = (x as usize).min(w.saturating_sub(2));
    let y0 = (y as usize).min(h.saturating_sub(2));
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (s, t) = (x - x0 as f64, y - y0 as f64);
    let d = field.displacements();
    let (d00, d10) = (d[y0 * w + x0], d[y0 * w + x1]);
    let (d01, d11) = (d[y1 * w + x0], d[y1 * w + x1]);
    let lerp = |k: usize| {
        let top = (1.0 - s) * d00[k] as f64 + s * d10[k] as f64;
        let bottom = (1.0 - s) * d01[k] as f64 + s * d11[k] as f64;
        (1.0 - t) * top + t * bottom
    };
    [q[0] + lerp(0), q[1] + lerp(1)]
}

/// `p = m (p, 1)` over a run, with the AVX2 build of the same arithmetic where the CPU has it
/// (no fused operations, so the same bits in every version).
fn affine_run(m: &[f64; 6], points: &mut [[f64; 2]]) {
    #[cfg(target_arch = "x86_64")]
    if is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2.
        return unsafe { avx2::affine_run(m, points) };
    }
    affine_points(m, points);
}

/// [`affine_run`] one point at a time ([`apply_affine`]).
fn affine_points(m: &[f64; 6], points: &mut [[f64; 2]]) {
    for p in points {
        *p = apply_affine(m, *p);
    }
}

/// `out[i] = (x_start + i, y) + row[i]` in f64 (as [`DisplacementField::source`]), with the
/// AVX2 build of the same sums where the CPU has it.
fn displaced_run(row: &[[f32; 2]], x_start: usize, y: usize, out: &mut [[f64; 2]]) {
    #[cfg(target_arch = "x86_64")]
    if is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2.
        return unsafe { avx2::displaced_run(row, x_start, y, out) };
    }
    displaced_points(row, x_start, y, out);
}

/// [`displaced_run`] one pixel at a time.
fn displaced_points(row: &[[f32; 2]], x_start: usize, y: usize, out: &mut [[f64; 2]]) {
    let yf = y as f64;
    for (i, (p, d)) in out.iter_mut().zip(row).enumerate() {
        *p = [(x_start + i) as f64 + d[0] as f64, yf + d[1] as f64];
    }
}

/// The runs of points in the lanes of their interleaved coordinates `(x0, y0, x1, y1)`: two
/// points per vector, each lane the same IEEE operations in the same order as the portable
/// versions (so the same bits), without de-interleaving the run.
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::*;

    /// [`super::affine_run`]: `(a x + b y) + c` per lane, x and y broadcast within each point.
    ///
    /// # Safety
    /// The CPU must support AVX2.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn affine_run(m: &[f64; 6], points: &mut [[f64; 2]]) {
        let a = _mm256_setr_pd(m[0], m[3], m[0], m[3]);
        let b = _mm256_setr_pd(m[1], m[4], m[1], m[4]);
        let c = _mm256_setr_pd(m[2], m[5], m[2], m[5]);
        let pairs = points.len() / 2;
        let flat = points.as_mut_ptr().cast::<f64>();
        for k in 0..pairs {
            // SAFETY: points 2k and 2k + 1 lie inside `points`.
            let at = flat.add(4 * k);
            let p = _mm256_loadu_pd(at);
            let (x, y) = (_mm256_movedup_pd(p), _mm256_permute_pd::<0b1111>(p));
            let q = _mm256_add_pd(_mm256_add_pd(_mm256_mul_pd(a, x), _mm256_mul_pd(b, y)), c);
            _mm256_storeu_pd(at, q);
        }
        super::affine_points(m, &mut points[2 * pairs..]);
    }

    /// [`super::displaced_run`]: the f32 shifts of four pixels widened in place and added to
    /// their (exact) integer coordinates.
    ///
    /// # Safety
    /// The CPU must support AVX2.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn displaced_run(
        row: &[[f32; 2]],
        x_start: usize,
        y: usize,
        out: &mut [[f64; 2]],
    ) {
        let n = out.len().min(row.len());
        let quads = n / 4;
        let yf = y as f64;
        // Two coordinate vectors (pixels 4k, 4k + 1 and 4k + 2, 4k + 3), so that their
        // increments do not chain every store behind one addition.
        let x = x_start as f64;
        let mut low = _mm256_setr_pd(x, yf, x + 1.0, yf);
        let mut high = _mm256_setr_pd(x + 2.0, yf, x + 3.0, yf);
        let step = _mm256_setr_pd(4.0, 0.0, 4.0, 0.0);
        let (src, dst) = (row.as_ptr().cast::<f32>(), out.as_mut_ptr().cast::<f64>());
        for k in 0..quads {
            // SAFETY: pixels 4k..4k + 4 lie inside `row` and `out`.
            let (s, d) = (src.add(8 * k), dst.add(8 * k));
            let near = _mm256_cvtps_pd(_mm_loadu_ps(s));
            let far = _mm256_cvtps_pd(_mm_loadu_ps(s.add(4)));
            _mm256_storeu_pd(d, _mm256_add_pd(low, near));
            _mm256_storeu_pd(d.add(4), _mm256_add_pd(high, far));
            low = _mm256_add_pd(low, step);
            high = _mm256_add_pd(high, step);
        }
        let rest = 4 * quads;
        super::displaced_points(&row[rest..n], x_start + rest, y, &mut out[rest..n]);
    }
}

impl Step<'_> {
    #[inline]
    fn apply(&self, p: [f64; 2]) -> [f64; 2] {
        match self {
            Step::Affine(m) => apply_affine(m, p),
            Step::Elastic(field) => displace(field, p),
        }
    }
}

impl<'a> ComposedMap<'a> {
    /// The map of `chain`.
    pub fn new(chain: &'a Chain) -> Self {
        let mut map = ComposedMap { steps: Vec::new() };
        for stage in chain.stages().iter().rev() {
            match stage {
                Stage::Affine(a) => map.push_affine(&a.backward),
                Stage::Elastic(field) => map.steps.push(Step::Elastic(field)),
            }
        }
        map
    }

    fn push_affine(&mut self, m: &[f64; 6]) {
        match self.steps.last_mut() {
            Some(Step::Affine(previous)) => *previous = compose(m, previous),
            _ => self.steps.push(Step::Affine(*m)),
        }
    }

    /// `m o S`: this map followed by the affine `m` on the input side.
    pub fn then_affine(&self, m: &[f64; 6]) -> Self {
        let mut map = self.clone();
        map.push_affine(m);
        map
    }

    /// `S(p)` at any point `p` of the output plane.
    pub fn at(&self, p: [f64; 2]) -> [f64; 2] {
        self.steps.iter().fold(p, |q, step| step.apply(q))
    }

    /// Writes `S(x_start + i, y)` into `out[i]` for every `i`, step by step over the run.
    pub(crate) fn evaluate_run(&self, x_start: usize, y: usize, out: &mut [[f64; 2]]) {
        let yf = y as f64;
        match self.steps.first() {
            None => {
                for (i, p) in out.iter_mut().enumerate() {
                    *p = [(x_start + i) as f64, yf];
                }
            }
            Some(Step::Affine(m)) => {
                for (i, p) in out.iter_mut().enumerate() {
                    *p = [(x_start + i) as f64, yf];
                }
                affine_run(m, out);
            }
            Some(Step::Elastic(field)) => {
                // field.source(x, y) of the run's pixels, from the row's displacements.
                let start = y * field.width() + x_start;
                displaced_run(
                    &field.displacements()[start..start + out.len()],
                    x_start,
                    y,
                    out,
                );
            }
        }
        for step in self.steps.iter().skip(1) {
            match step {
                Step::Affine(m) => affine_run(m, out),
                Step::Elastic(field) => out.iter_mut().for_each(|p| *p = displace(field, *p)),
            }
        }
    }

    /// `S(p)` for every pixel of a `(height, width)` output, row-major.
    pub fn sources(&self, shape: (usize, usize), executor: &Executor) -> Result<Vec<[f64; 2]>> {
        let (height, width) = shape;
        let pixels = crate::field::check_size(height, width)?;
        let mut out = crate::error::try_filled(pixels, [0.0f64; 2], "source map")?;
        executor.for_each_row(&mut out, width, self.work_ns(pixels), |y, row| {
            self.evaluate_run(0, y, row)
        });
        Ok(out)
    }

    /// Estimated single-thread time (ns) of evaluating the map at `pixels` pixels.
    pub(crate) fn work_ns(&self, pixels: usize) -> f64 {
        pixels as f64 * self.steps.len().max(1) as f64 * NS_PER_STEP
    }

    /// Input pixels per output pixel along the input's x and y axes: the norms of the rows of
    /// the Jacobian of `S`'s affine steps (elastic steps count as the identity there).
    pub fn scale(&self) -> [f64; 2] {
        let mut j = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0];
        for step in &self.steps {
            if let Step::Affine(m) = step {
                j = compose(m, &j);
            }
        }
        [j[0].hypot(j[1]), j[3].hypot(j[4])]
    }
}

impl SourceMap for ComposedMap<'_> {
    #[inline]
    fn source(&self, x: usize, y: usize) -> [f64; 2] {
        let mut p = [[0.0f64; 2]; 1];
        self.evaluate_run(x, y, &mut p);
        p[0]
    }

    #[inline]
    fn with_coordinates<R>(
        &self,
        x_start: usize,
        y: usize,
        n: usize,
        kernel: impl FnOnce(Coordinates<'_>) -> R,
    ) -> R {
        if let [Step::Elastic(field)] = self.steps[..] {
            return ElasticMap(field).with_coordinates(x_start, y, n, kernel);
        }
        with_run_buffer(n, |sources: &mut [[f64; 2]]| {
            self.evaluate_run(x_start, y, sources);
            kernel(Coordinates::Sources(sources))
        })
    }
}

/// `then o S`, with `then` applied to `S`'s evaluated sources (never folded into its affine
/// steps, which would round differently): the chain's map into the prefilter's reduced image,
/// evaluated per run of the resample instead of through a table of every output pixel.
pub struct Followed<'a> {
    /// `S`.
    pub map: &'a ComposedMap<'a>,
    /// The affine map after it.
    pub then: [f64; 6],
}

impl SourceMap for Followed<'_> {
    #[inline]
    fn source(&self, x: usize, y: usize) -> [f64; 2] {
        let mut p = [self.map.source(x, y)];
        affine_run(&self.then, &mut p);
        p[0]
    }

    #[inline]
    fn with_coordinates<R>(
        &self,
        x_start: usize,
        y: usize,
        n: usize,
        kernel: impl FnOnce(Coordinates<'_>) -> R,
    ) -> R {
        with_run_buffer(n, |sources: &mut [[f64; 2]]| {
            self.map.evaluate_run(x_start, y, sources);
            affine_run(&self.then, sources);
            kernel(Coordinates::Sources(sources))
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interpolated_displacement_replicates_beyond_the_edge() {
        let dx: Vec<f32> = (0..12).map(|i| i as f32).collect();
        let dy = vec![0.5f32; 12];
        let field = DisplacementField::from_arrays(3, 4, &dx, &dy).unwrap();
        // Grid values dx = 4 y + x.
        let at = |x: f64, y: f64| displace(&field, [x, y]);
        assert_eq!(at(1.0, 2.0), [1.0 + 9.0, 2.5]);
        let mid = at(1.5, 0.25);
        assert!((mid[0] - (1.5 + 2.5)).abs() < 1e-12 && (mid[1] - 0.75).abs() < 1e-12);
        // Beyond the edge: the edge values.
        assert_eq!(at(-5.0, 0.0), [-5.0, 0.5]);
        assert_eq!(at(10.0, 7.0), [10.0 + 11.0, 7.5]);
        let nan = at(f64::NAN, 1.0);
        assert!(nan[0].is_nan() && nan[1] == 1.0);
        let line = DisplacementField::from_arrays(1, 1, &[2.0], &[-1.0]).unwrap();
        assert_eq!(displace(&line, [0.3, -4.0]), [2.3, -5.0]);
    }

    #[test]
    fn runs_equal_single_pixels() {
        let e = &Executor::Serial;
        let imp = crate::rng::sample_impulses(60, 50, 3, 200.0, 8).unwrap();
        let field = DisplacementField::from_impulses(60, 50, &imp, 200.0, 9.0, e).unwrap();
        let chain = Chain::new(80, 90)
            .unwrap()
            .rotate(20.0, None, false)
            .unwrap()
            .resize(60, 50)
            .unwrap()
            .elastic(std::sync::Arc::new(field.clone()))
            .unwrap()
            .affine([0.9, 0.1, 3.0, -0.2, 1.1, -2.0], Some((70, 40)))
            .unwrap()
            .elastic(std::sync::Arc::new(
                DisplacementField::from_impulses(70, 40, &imp, 200.0, 9.0, e).unwrap(),
            ))
            .unwrap();
        let map = chain.composed();
        let all = map.sources((70, 40), e).unwrap();
        for (i, s) in all.iter().enumerate() {
            let (x, y) = (i % 40, i / 40);
            assert_eq!(*s, map.source(x, y));
            assert_eq!(*s, map.at([x as f64, y as f64]));
        }
        let pool = Executor::with_threads(3).unwrap().with_min_work(0.0);
        assert_eq!(all, map.sources((70, 40), &pool).unwrap());
    }

    #[test]
    fn a_chain_without_stages_maps_every_pixel_to_itself() {
        use crate::remap::{Border, Image, Interpolation};
        let e = &Executor::Serial;
        let (h, w) = (9, 37);
        let chain = Chain::new(h, w).unwrap();
        let map = chain.composed();
        let grid: Vec<[f64; 2]> = (0..h * w)
            .map(|i| [(i % w) as f64, (i / w) as f64])
            .collect();
        assert_eq!(chain.source_map(e).unwrap(), grid);
        for (i, g) in grid.iter().enumerate() {
            assert_eq!(map.source(i % w, i / w), *g);
        }
        let data: Vec<u16> = (0..h * w * 2).map(|i| (i * 7919 % 65536) as u16).collect();
        let img = Image::new(&data, h, w, 2).unwrap();
        for interpolation in [Interpolation::Nearest, Interpolation::Bilinear] {
            let out = chain
                .apply_image(img, Border::Constant, &[0.0], interpolation, true, e)
                .unwrap();
            assert_eq!(out, data, "{interpolation:?}");
        }
    }

    #[test]
    fn vector_runs_are_bit_identical_to_the_portable_ones() {
        let mut rng = crate::rng::PortableRng::new(11);
        let mut draw = || (rng.next_f64() - 0.5) * 1e4;
        let m = [
            draw() / 1e3,
            draw() / 1e3,
            draw(),
            draw() / 1e3,
            draw() / 1e3,
            draw(),
        ];
        for n in [0, 1, 2, 7, 64, 255] {
            let mut points: Vec<[f64; 2]> = (0..n).map(|_| [draw(), draw()]).collect();
            points.extend(
                [[f64::NAN, 1.0], [f64::INFINITY, -0.0]]
                    .iter()
                    .take(n.min(2)),
            );
            let mut portable = points.clone();
            affine_points(&m, &mut portable);
            affine_run(&m, &mut points);
            assert_eq!(
                format!("{points:?}"),
                format!("{portable:?}"),
                "affine, {n} points"
            );
            let row: Vec<[f32; 2]> = (0..n).map(|_| [draw() as f32, draw() as f32]).collect();
            let (mut fast, mut plain) = (vec![[0.0; 2]; n], vec![[0.0; 2]; n]);
            displaced_run(&row, 37, 5, &mut fast);
            displaced_points(&row, 37, 5, &mut plain);
            assert_eq!(fast, plain, "displaced, {n} pixels");
        }
    }

    #[test]
    fn followed_applies_its_affine_after_the_map_as_a_table_would() {
        // Not folded into the last affine step: the bits of mapping the sources afterwards.
        let e = &Executor::Serial;
        let chain = Chain::new(90, 120)
            .unwrap()
            .rotate(31.0, None, false)
            .unwrap()
            .resize(23, 37)
            .unwrap();
        let map = chain.composed();
        let then = [1.0 / 3.0, 0.0, -0.7, 0.0, 1.0 / 3.0, 0.2];
        let mut table = map.sources((23, 37), e).unwrap();
        affine_run(&then, &mut table);
        let followed = Followed { map: &map, then };
        let folded = map.then_affine(&then);
        let mut differs = false;
        for (i, t) in table.iter().enumerate() {
            let (x, y) = (i % 37, i / 37);
            assert_eq!(followed.source(x, y), *t);
            followed.with_coordinates(x, y, 1, |c| assert_eq!(c.at(0), *t));
            differs |= folded.source(x, y) != *t;
        }
        assert!(
            differs,
            "folding rounds the same here: the test tells nothing"
        );
    }

    #[test]
    fn scale_is_the_shrink_per_input_axis() {
        let chain = Chain::new(720, 960).unwrap().resize(224, 224).unwrap();
        let [sx, sy] = chain.composed().scale();
        assert!((sx - 960.0 / 224.0).abs() < 1e-12 && (sy - 720.0 / 224.0).abs() < 1e-12);
        let turned = Chain::new(100, 100)
            .unwrap()
            .rotate(30.0, None, true)
            .unwrap();
        let [sx, sy] = turned.composed().scale();
        assert!((sx - 1.0).abs() < 1e-12 && (sy - 1.0).abs() < 1e-12);
    }
}
