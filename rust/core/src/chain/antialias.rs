//! The antialiasing prefilter of a shrinking chain (SPEC §3.1): box (area) reduction of the
//! input region the chain reads, to within 2x of the output scale, then the single resample.
//!
//! The chain's shrink per input axis is `s` input pixels per output pixel
//! ([`ComposedMap::scale`], the affine stages' Jacobian). Above [`ANTIALIAS_SHRINK`] the input
//! is reduced by the integer factor `k = ceil(s / 2)` per axis ([`factor`]; the remaining
//! shrink `s / k` lies in (1, 2]): reduced pixel `j` is the mean of input pixels
//! `origin + j k .. origin + j k + k - 1`, its centre at `origin + j k + (k - 1) / 2`, and the
//! chain's sources are mapped to reduced coordinates accordingly. Only the reduced pixels the
//! resample's taps read are computed: the sources' bounding box per run of [`BOX_RUN`] output
//! pixels marks them, row by row. The region is clipped to the image plus two blocks; pixels of
//! a block outside the image are read through the border mode, so the reduced image is the
//! prefiltered bordered image and is sampled with the same border and fill. Blocks are aligned
//! to multiples of `k` in input coordinates, whatever the region.

use multiversion::multiversion;

use crate::error::{try_filled, Result};
use crate::parallel::Executor;
use crate::remap::{border_index, expand_fill, Border, BoxSum, Divisor, Image, Sample};

use super::apply_affine;
#[cfg(doc)]
use super::map::ComposedMap;

/// Shrink (input pixels per output pixel along an input axis) above which a chain is
/// prefiltered.
pub const ANTIALIAS_SHRINK: f64 = 2.0;
/// Largest reduction factor per axis (keeps uint8 box sums below 2^31).
pub const MAX_FACTOR: usize = 2048;
/// Estimated single-thread time (ns) per input value read by the reduction.
const NS_PER_VALUE: f64 = 0.5;

/// A box reduction of part of an image: factors, the input position of the first block and
/// the reduced shape.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// Block width and height `[kx, ky]` (input pixels).
    factors: [usize; 2],
    /// Input column and row of the first block's first pixel.
    origin: [i64; 2],
    /// Reduced columns and rows.
    counts: [usize; 2],
    /// Per reduced row, the reduced columns `[start, end)` the resample can read (the others
    /// are left 0 and never read).
    spans: Vec<(usize, usize)>,
}

/// Output pixels per run whose sources' bounding box marks the reduced pixels the resample
/// reads (the spans of [`Plan`]).
const BOX_RUN: usize = 32;

/// The reduction factor for a shrink `s`: the smallest `k` with `s / k <= 2`, i.e.
/// `ceil(s / 2)` (1 up to a shrink of 2). The least reduction "within 2x" blurs least: against
/// cv2's INTER_AREA a 960x720 -> 224x224 resize scores 43.7-46 dB on the in-lab photographs,
/// while `floor(s)` (a residual shrink in [1, 2)) scores 38.1-42 dB.
pub fn factor(s: f64) -> usize {
    if s >= (2 * MAX_FACTOR) as f64 {
        MAX_FACTOR
    } else if s > ANTIALIAS_SHRINK {
        (s / ANTIALIAS_SHRINK).ceil() as usize
    } else {
        1
    }
}

/// Whether a chain of this shrink (see [`ComposedMap::scale`]) is prefiltered.
pub fn needs_prefilter(scale: [f64; 2]) -> bool {
    scale[0] > ANTIALIAS_SHRINK || scale[1] > ANTIALIAS_SHRINK
}

/// The [`bounding_box`] of every run of [`BOX_RUN`] pixels of every row of `sources`
/// (`out_width` per row) that has a non-NaN source, in order (also built for AVX2, picked at
/// run time: minima and maxima are exact, so every version finds the same boxes).
#[multiversion(targets("x86_64+avx2"))]
fn run_boxes(sources: &[[f64; 2]], out_width: usize) -> Vec<[f64; 4]> {
    let mut boxes: Vec<[f64; 4]> = Vec::with_capacity(sources.len() / BOX_RUN + 1);
    for row in sources.chunks(out_width) {
        for run in row.chunks(BOX_RUN) {
            let b = bounding_box(run);
            if b[0] <= b[1] && b[2] <= b[3] {
                boxes.push(b);
            }
        }
    }
    boxes
}

/// Per reduced row (of `rows`, `columns` per row), the reduced columns `[start, end)` that the
/// taps of sources inside `boxes` read once mapped by `to` ([`Plan::to_reduced`]); `(0, 0)`
/// for rows no tap reads (also built for AVX2, picked at run time: integer minima and maxima).
#[multiversion(targets("x86_64+avx2"))]
fn mark_spans(
    boxes: &[[f64; 4]],
    to: &[f64; 6],
    columns: usize,
    rows: usize,
) -> Vec<(usize, usize)> {
    // u32 bounds (reduced sides stay below MAX_PIXELS) so that a row range updates in lanes.
    let mut starts = vec![u32::MAX; rows];
    let mut ends = vec![0u32; rows];
    let (last_column, last_row) = ((columns - 1) as f64, (rows - 1) as f64);
    for b in boxes {
        // The map to reduced coordinates is increasing per axis, so the box of the mapped
        // sources is the mapped box; its taps reach one pixel beyond.
        let lo = apply_affine(to, [b[0], b[2]]);
        let hi = apply_affine(to, [b[1], b[3]]);
        // floor without a libm call (baseline x86-64 has no rounding instruction); the
        // truncation saturates, so the clamp handles any value.
        let index = |v: f64, last: f64| {
            let t = v as i64 as f64;
            (if t > v { t - 1.0 } else { t }).clamp(0.0, last) as usize
        };
        let first = index(lo[0], last_column) as u32;
        let end = index(hi[0] + 1.0, last_column) as u32 + 1;
        let band = index(lo[1], last_row)..index(hi[1] + 1.0, last_row) + 1;
        starts[band.clone()]
            .iter_mut()
            .for_each(|s| *s = (*s).min(first));
        ends[band].iter_mut().for_each(|e| *e = (*e).max(end));
    }
    starts
        .iter()
        .zip(&ends)
        .map(|(&s, &e)| {
            if s >= e {
                (0, 0)
            } else {
                (s as usize, e as usize)
            }
        })
        .collect()
}

/// `[x_min, x_max, y_min, y_max]` of the non-NaN coordinates of `points` (infinities when
/// none), in lanes over the flat coordinates so that it vectorises.
#[inline(always)]
fn bounding_box(points: &[[f64; 2]]) -> [f64; 4] {
    const LANES: usize = 8;
    let flat = points.as_flattened();
    let mut lo = [f64::INFINITY; LANES];
    let mut hi = [f64::NEG_INFINITY; LANES];
    let chunks = flat.chunks_exact(LANES);
    let rest = chunks.remainder();
    // f64::min / max ignore NaN: NaN never enters (of +-0 either may stay, which no later
    // floor or comparison tells apart).
    let take = |v: f64, l: &mut f64, h: &mut f64| {
        *l = l.min(v);
        *h = h.max(v);
    };
    for chunk in chunks {
        let chunk: &[f64; LANES] = chunk.try_into().expect("exact chunk");
        for k in 0..LANES {
            take(chunk[k], &mut lo[k], &mut hi[k]);
        }
    }
    for (k, &v) in rest.iter().enumerate() {
        take(v, &mut lo[k], &mut hi[k]);
    }
    // Even lanes hold x, odd ones y (LANES is even).
    let fold = |v: &[f64; LANES], k: usize, pick: fn(f64, f64) -> f64, init: f64| {
        v.iter().skip(k).step_by(2).copied().fold(init, pick)
    };
    [
        fold(&lo, 0, f64::min, f64::INFINITY),
        fold(&hi, 0, f64::max, f64::NEG_INFINITY),
        fold(&lo, 1, f64::min, f64::INFINITY),
        fold(&hi, 1, f64::max, f64::NEG_INFINITY),
    ]
}

impl Plan {
    /// The reduction for a chain of shrink `scale` ([`ComposedMap::scale`], see
    /// [`needs_prefilter`]) whose output pixels read `sources` (row-major, `out_width` per
    /// row) from an input of `in_shape` with `border`; None when no source is finite.
    pub fn new(
        scale: [f64; 2],
        sources: &[[f64; 2]],
        out_width: usize,
        in_shape: (usize, usize),
        border: Border,
    ) -> Option<Self> {
        let boxes = run_boxes(sources, out_width);
        let bounds = boxes.iter().fold(
            [
                f64::INFINITY,
                f64::NEG_INFINITY,
                f64::INFINITY,
                f64::NEG_INFINITY,
            ],
            |a, b| {
                [
                    a[0].min(b[0]),
                    a[1].max(b[1]),
                    a[2].min(b[2]),
                    a[3].max(b[3]),
                ]
            },
        );
        if boxes.is_empty() {
            return None;
        }
        let sides = [in_shape.1, in_shape.0];
        let mut plan = Plan {
            factors: [1; 2],
            origin: [0; 2],
            counts: [0; 2],
            spans: Vec::new(),
        };
        let mut clipped = false;
        for axis in 0..2 {
            let k = factor(scale[axis]);
            let kf = k as f64;
            // The region: the sources' bounds clipped to the image plus two blocks.
            let (low, high) = (-2.0 * kf, (sides[axis] - 1) as f64 + 2.0 * kf);
            let lo = bounds[2 * axis].clamp(low, high);
            let hi = bounds[2 * axis + 1].clamp(low, high);
            clipped |= lo != bounds[2 * axis] || hi != bounds[2 * axis + 1];
            // A block of margin before the first reduced tap, one after the last.
            let k_i = k as i64;
            let origin = ((lo.floor() as i64).div_euclid(k_i) - 1) * k_i;
            let last = ((hi - origin as f64 - (kf - 1.0) / 2.0) / kf).floor() as i64 + 1;
            plan.factors[axis] = k;
            plan.origin[axis] = origin;
            plan.counts[axis] = (last.max(0) + 1) as usize;
        }
        let [columns, rows] = plan.counts;
        // Only the reduced pixels the taps read are reduced: a tap outside the reduced image
        // reads the fill (constant) or the nearest edge pixel (replicate, where the clamped
        // box says which); reflected taps land anywhere, so then every row is reduced whole.
        if border == Border::Reflect && clipped {
            plan.spans = vec![(0, columns); rows];
            return Some(plan);
        }
        plan.spans = mark_spans(&boxes, &plan.to_reduced(), columns, rows);
        Some(plan)
    }

    /// Reduced `(height, width)`.
    pub fn shape(&self) -> (usize, usize) {
        (self.counts[1], self.counts[0])
    }

    /// The affine map from input coordinates to reduced ones:
    /// `x' = (x - origin - (k - 1) / 2) / k` per axis.
    pub fn to_reduced(&self) -> [f64; 6] {
        let axis = |a: usize| {
            let k = self.factors[a] as f64;
            (1.0 / k, -(self.origin[a] as f64 + (k - 1.0) / 2.0) / k)
        };
        let ((ax, bx), (ay, by)) = (axis(0), axis(1));
        [ax, 0.0, bx, 0.0, ay, by]
    }

    /// The reduced image: each pixel the mean of its block, pixels outside `image` read through
    /// `border` (`fill` for a constant border: one value or one per channel).
    pub fn reduce<T: Sample>(
        &self,
        image: Image<'_, T>,
        border: Border,
        fill: &[f64],
        executor: &Executor,
    ) -> Result<Vec<T>> {
        let c = image.channels();
        let fill = expand_fill::<T>(fill, c)?;
        let (rows, columns) = self.shape();
        let zero = T::from_sum(T::Sum::default(), &Divisor::new(1));
        let mut out = try_filled(rows * columns * c, zero, "reduced image")?;
        let n = self.factors[0] * self.factors[1];
        match (T::bytes(image.data()), T::bytes_mut(&mut out)) {
            // uint8 boxes of up to 257 samples: u16 sums (twice the lanes of u32).
            (Some(data), Some(bytes)) if n * 255 <= u16::MAX as usize => {
                self.reduce_with::<Narrow>(data, &image, border, &fill, executor, bytes)
            }
            _ => self.reduce_with::<Native<T>>(
                image.data(),
                &image,
                border,
                &fill,
                executor,
                &mut out,
            ),
        }
        Ok(out)
    }

    /// [`Self::reduce`] with the sums of `A` into `out`.
    fn reduce_with<A: Sums>(
        &self,
        data: &[A::Value],
        image: &Image<'_, impl Sample>,
        border: Border,
        fill: &[f64],
        executor: &Executor,
        out: &mut [A::Value],
    ) {
        let c = image.channels();
        let fill: Vec<A::Sum> = fill.iter().map(|&v| A::fill(v)).collect();
        let (rows, columns) = self.shape();
        let [kx, ky] = self.factors;
        let ox = self.origin[0];
        let width = image.width();
        let span = columns * kx;
        // Columns of the region inside the image: the contiguous run [inside.0, inside.1).
        let inside = (
            (-ox).clamp(0, span as i64) as usize,
            (width as i64 - ox).clamp(0, span as i64) as usize,
        );
        let outside: Vec<(usize, Option<usize>)> = (0..inside.0)
            .chain(inside.1.max(inside.0)..span)
            .map(|i| (i, border_index(ox + i as i64, width, border)))
            .collect();
        let job = Rows::<A> {
            plan: self,
            data,
            shape: (image.height(), width, c),
            border,
            fill: &fill,
            inside,
            outside: &outside,
            divisor: Divisor::new(kx * ky),
        };
        let work_ns = (rows * ky * span * c) as f64 * NS_PER_VALUE;
        let scratch = || Scratch {
            sums: vec![A::Sum::default(); span * c],
            windows: vec![A::Sum::default(); span * c],
            blocks: vec![A::Sum::default(); columns * c],
        };
        executor.for_each_row_with(out, columns * c, work_ns, scratch, |s, r, reduced| {
            reduce_row(&job, s, r, reduced)
        });
    }
}

/// How box sums of samples are accumulated and turned back into samples.
trait Sums: Sync {
    /// The sample type.
    type Value: Copy + Send + Sync;
    /// The sums.
    type Sum: BoxSum;
    /// A sample as a sum term.
    fn of(value: Self::Value) -> Self::Sum;
    /// A fill value (checked against the dtype) as a sum term.
    fn fill(value: f64) -> Self::Sum;
    /// `total / n` as a sample.
    fn mean(total: Self::Sum, n: &Divisor) -> Self::Value;
}

/// The sums of [`Sample::Sum`].
struct Native<T>(std::marker::PhantomData<T>);

impl<T: Sample> Sums for Native<T> {
    type Value = T;
    type Sum = T::Sum;
    #[inline(always)]
    fn of(value: T) -> T::Sum {
        value.to_sum()
    }
    fn fill(value: f64) -> T::Sum {
        T::sum_of_fill(value)
    }
    #[inline(always)]
    fn mean(total: T::Sum, n: &Divisor) -> T {
        T::from_sum(total, n)
    }
}

/// uint8 samples summed in u16 (boxes of at most 257 samples).
struct Narrow;

impl Sums for Narrow {
    type Value = u8;
    type Sum = u16;
    #[inline(always)]
    fn of(value: u8) -> u16 {
        value as u16
    }
    fn fill(value: f64) -> u16 {
        u8::sum_of_fill(value) as u16
    }
    #[inline(always)]
    fn mean(total: u16, n: &Divisor) -> u8 {
        u8::from_sum(total as u32, n)
    }
}

/// What every reduced row needs (see [`Plan::reduce`]).
struct Rows<'a, A: Sums> {
    plan: &'a Plan,
    data: &'a [A::Value],
    /// Input (height, width, channels).
    shape: (usize, usize, usize),
    border: Border,
    fill: &'a [A::Sum],
    /// The region's columns inside the image, `[inside.0, inside.1)`.
    inside: (usize, usize),
    /// The others, with the image column the border mode reads (None: the fill).
    outside: &'a [(usize, Option<usize>)],
    divisor: Divisor,
}

/// A worker's buffers: the column sums of the region's row of blocks, their sums over
/// windows of `kx` pixels and the block sums.
struct Scratch<S> {
    sums: Vec<S>,
    windows: Vec<S>,
    blocks: Vec<S>,
}

/// `target[i] (+)= values[i]` (assigned for the block's first row, added for the others).
#[inline(always)]
fn accumulate<A: Sums>(target: &mut [A::Sum], values: &[A::Value], first: bool) {
    if first {
        target
            .iter_mut()
            .zip(values)
            .for_each(|(s, &v)| *s = A::of(v));
    } else {
        target
            .iter_mut()
            .zip(values)
            .for_each(|(s, &v)| *s += A::of(v));
    }
}

/// `target[i] (+)= fill[i % c]`.
#[inline(always)]
fn accumulate_fill<S: BoxSum>(target: &mut [S], fill: &[S], first: bool) {
    for pixel in target.chunks_exact_mut(fill.len()) {
        for (s, &f) in pixel.iter_mut().zip(fill) {
            if first {
                *s = f;
            } else {
                *s += f;
            }
        }
    }
}

/// Reduced row `r` into `reduced` (compiled for AVX2 as well, picked at run time; integer sums
/// and the same float operations in every version, so the same values).
#[multiversion(targets("x86_64+avx2"))]
fn reduce_row<A: Sums>(
    job: &Rows<'_, A>,
    scratch: &mut Scratch<A::Sum>,
    r: usize,
    reduced: &mut [A::Value],
) {
    let (height, width, c) = job.shape;
    let [kx, ky] = job.plan.factors;
    let [ox, oy] = job.plan.origin;
    let (start, end) = job.plan.spans[r];
    if start >= end {
        return;
    }
    // The region's columns of the span, and the part of them inside the image.
    let (first_column, end_column) = (start * kx, end * kx);
    let inside_lo = job.inside.0.clamp(first_column, end_column);
    let inside_hi = job.inside.1.clamp(inside_lo, end_column);
    // Every column of the span is written by the block's first row: no clearing needed.
    let sums = &mut scratch.sums[first_column * c..end_column * c];
    for m in 0..ky {
        let first = m == 0;
        let Some(y) = border_index(oy + (r * ky + m) as i64, height, job.border) else {
            accumulate_fill(sums, job.fill, first);
            continue;
        };
        let row = &job.data[y * width * c..(y + 1) * width * c];
        if inside_hi > inside_lo {
            let at = (ox + inside_lo as i64) as usize * c;
            let run = &row[at..at + (inside_hi - inside_lo) * c];
            let target = &mut sums[(inside_lo - first_column) * c..(inside_hi - first_column) * c];
            accumulate::<A>(target, run, first);
        }
        let in_span = |&&(i, _): &&(usize, Option<usize>)| (first_column..end_column).contains(&i);
        for &(i, column) in job.outside.iter().filter(in_span) {
            let i = i - first_column;
            let target = &mut sums[i * c..(i + 1) * c];
            match column {
                Some(x) => accumulate::<A>(target, &row[x * c..(x + 1) * c], first),
                None => accumulate_fill(target, job.fill, first),
            }
        }
    }
    let blocks = &mut scratch.blocks[..(end - start) * c];
    sum_blocks(sums, kx, c, &mut scratch.windows, blocks);
    for (value, &total) in reduced[start * c..end * c].iter_mut().zip(blocks.iter()) {
        *value = A::mean(total, &job.divisor);
    }
}

/// `out[j c + ch] = sum over m < k of sums[(j k + m) c + ch]`: the sums of `k` consecutive
/// pixels of `c` channels, added in that order. The window sums
/// `windows[i] = sums[i] + sums[i + c] + ... + sums[i + (k - 1) c]` run over contiguous
/// memory (so they vectorise), then every `k`-th pixel of them is picked.
#[inline(always)]
fn sum_blocks<S: BoxSum>(sums: &[S], k: usize, c: usize, windows: &mut [S], out: &mut [S]) {
    let blocks = out.len() / c;
    if blocks == 0 {
        return;
    }
    let len = (blocks - 1) * k * c + c;
    let windows = &mut windows[..len];
    windows.copy_from_slice(&sums[..len]);
    for m in 1..k {
        for (w, &v) in windows.iter_mut().zip(&sums[m * c..m * c + len]) {
            *w += v;
        }
    }
    fn pick<S: Copy, const C: usize>(windows: &[S], stride: usize, out: &mut [S]) {
        for (j, o) in out.chunks_exact_mut(C).enumerate() {
            let block: &[S; C] = windows[j * stride..j * stride + C]
                .try_into()
                .expect("C values");
            o.copy_from_slice(block);
        }
    }
    let stride = k * c;
    match c {
        1 => pick::<S, 1>(windows, stride, out),
        3 => pick::<S, 3>(windows, stride, out),
        4 => pick::<S, 4>(windows, stride, out),
        _ => {
            for (j, o) in out.chunks_exact_mut(c).enumerate() {
                o.copy_from_slice(&windows[j * stride..j * stride + c]);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::chain::Chain;
    use crate::remap::Accumulator;

    #[test]
    fn factors_leave_at_most_twice_the_scale() {
        assert_eq!(
            [1.5, 2.0, 2.1, 4.0, 4.3, 9.0].map(factor),
            [1, 1, 2, 2, 3, 5]
        );
        assert_eq!(factor(1e30), MAX_FACTOR);
        for s in [2.01, 3.3, 7.9, 100.0] {
            let k = factor(s) as f64;
            assert!(s / k <= 2.0 && s / (k - 1.0) > 2.0);
        }
    }

    #[test]
    fn prefilter_only_beyond_twice_the_scale() {
        let chain = Chain::new(100, 100).unwrap().resize(50, 50).unwrap();
        assert!(!needs_prefilter(chain.composed().scale()));
        let chain = Chain::new(100, 100).unwrap().resize(49, 100).unwrap();
        assert!(needs_prefilter(chain.composed().scale()));
        let nowhere = [[f64::NAN; 2]; 2];
        assert_eq!(
            Plan::new([3.0, 3.0], &nowhere, 2, (10, 10), Border::Constant),
            None
        );
    }

    #[test]
    fn spans_stay_inside_the_reduced_image_for_sources_far_outside() {
        // One output row whose sources run from far left to far right of a 20 x 20 image:
        // the region is clipped to the image plus two blocks, the boxes are not.
        let sources: Vec<[f64; 2]> = (0..8).map(|i| [-60.0 + 30.0 * i as f64, 10.0]).collect();
        for border in [Border::Constant, Border::Replicate] {
            let plan = Plan::new([4.0, 4.0], &sources, 8, (20, 20), border).unwrap();
            let (_, columns) = plan.shape();
            assert!(
                plan.spans.iter().all(|&(s, e)| s <= e && e <= columns),
                "{border:?}: spans {:?} beyond {columns} columns",
                plan.spans
            );
            assert!(plan.spans.iter().any(|&(s, e)| s == 0 && e == columns));
        }
    }

    #[test]
    fn blocks_are_means_and_the_map_points_at_their_centres() {
        let (h, w) = (12, 16);
        let data: Vec<f64> = (0..h * w).map(|i| i as f64).collect();
        let chain = Chain::new(h, w).unwrap().resize(3, 4).unwrap();
        let map = chain.composed();
        let sources = map.sources((3, 4), &Executor::Serial).unwrap();
        let plan = Plan::new(map.scale(), &sources, 4, (h, w), Border::Replicate).unwrap();
        assert_eq!(plan.factors, [2, 2]);
        let k = 2;
        let image = Image::new(&data, h, w, 1).unwrap();
        let reduced = plan
            .reduce(image, Border::Replicate, &[0.0], &Executor::Serial)
            .unwrap();
        let (rh, rw) = plan.shape();
        let to = plan.to_reduced();
        for j in 0..rh {
            for i in plan.spans[j].0..plan.spans[j].1 {
                let x0 = plan.origin[0] + (i * k) as i64;
                let y0 = plan.origin[1] + (j * k) as i64;
                let mut sum = 0.0;
                for y in y0..y0 + k as i64 {
                    for x in x0..x0 + k as i64 {
                        let (cx, cy) = (x.clamp(0, w as i64 - 1), y.clamp(0, h as i64 - 1));
                        sum += data[cy as usize * w + cx as usize];
                    }
                }
                assert_eq!(reduced[j * rw + i], sum / 4.0, "block ({i}, {j})");
                // The block's centre maps to the reduced pixel.
                let centre = [x0 as f64 + 0.5, y0 as f64 + 0.5];
                let q = crate::chain::apply_affine(&to, centre);
                assert!((q[0] - i as f64).abs() < 1e-12 && (q[1] - j as f64).abs() < 1e-12);
            }
        }
        // Every source's taps lie in the reduced image (a block to spare before the first)
        // and in the rows' spans.
        for s in sources {
            let q = crate::chain::apply_affine(&to, s);
            assert!(
                q[0] >= 1.0 && q[0].floor() + 1.0 <= (rw - 1) as f64,
                "{q:?}"
            );
            assert!(
                q[1] >= 1.0 && q[1].floor() + 1.0 <= (rh - 1) as f64,
                "{q:?}"
            );
            let (i, j) = (q[0].floor() as usize, q[1].floor() as usize);
            for row in [j, j + 1] {
                let (start, end) = plan.spans[row];
                assert!(
                    start <= i && i + 1 < end,
                    "{q:?} outside {:?}",
                    plan.spans[row]
                );
            }
        }
    }

    /// Blocks reaching past the image read the fill (constant border): an image of the fill
    /// value reduces to that value in every reduced pixel, for every sample type.
    fn constant_image_reduces_to_its_fill<T: Sample + PartialEq + std::fmt::Debug>(value: T) {
        let (h, w) = (24, 32);
        let data = vec![value; h * w];
        // A crop reaching 8 px beyond every edge, shrunk by 6.
        let chain = Chain::new(h, w)
            .unwrap()
            .crop(-8.0, -8.0, 48, 40)
            .unwrap()
            .resize(6, 8)
            .unwrap();
        let map = chain.composed();
        let sources = map.sources((6, 8), &Executor::Serial).unwrap();
        let plan = Plan::new(map.scale(), &sources, 8, (h, w), Border::Constant).unwrap();
        let image = Image::new(&data, h, w, 1).unwrap();
        let fill = [value.widen().to_f64()];
        let reduced = plan
            .reduce(image, Border::Constant, &fill, &Executor::Serial)
            .unwrap();
        let (_, rw) = plan.shape();
        let [kx, ky] = plan.factors.map(|k| k as i64);
        let mut outside = 0;
        for (j, &(start, end)) in plan.spans.iter().enumerate() {
            for i in start..end {
                assert_eq!(reduced[j * rw + i], value, "block ({i}, {j})");
                let (x0, y0) = (
                    plan.origin[0] + i as i64 * kx,
                    plan.origin[1] + j as i64 * ky,
                );
                outside += usize::from(x0 < 0 || y0 < 0);
            }
        }
        assert!(outside > 0, "no block reads the fill");
    }

    #[test]
    fn blocks_outside_read_the_fill_for_every_sample_type() {
        constant_image_reduces_to_its_fill(5u8);
        constant_image_reduces_to_its_fill(5000u16);
        constant_image_reduces_to_its_fill(5.25f32);
        constant_image_reduces_to_its_fill(-5.25f64);
    }

    #[test]
    fn checkerboard_shrinks_flat() {
        let (h, w) = (72, 96);
        let data: Vec<u8> = (0..h * w)
            .map(|i| if (i / w + i % w) % 2 == 0 { 255 } else { 0 })
            .collect();
        let chain = Chain::new(h, w).unwrap().resize(22, 22).unwrap();
        let image = Image::new(&data, h, w, 1).unwrap();
        let e = &Executor::Serial;
        let bilinear = crate::remap::Interpolation::Bilinear;
        let out = chain
            .apply_image(image, Border::Reflect, &[0.0], bilinear, true, e)
            .unwrap();
        let (lo, hi) = (out.iter().min().unwrap(), out.iter().max().unwrap());
        assert!(hi - lo <= 1, "{lo}..{hi}");
        let aliased = chain
            .apply_image(image, Border::Reflect, &[0.0], bilinear, false, e)
            .unwrap();
        assert!(aliased.iter().max().unwrap() - aliased.iter().min().unwrap() > 100);
    }

    #[test]
    fn antialiased_channels_equal_each_channel_alone() {
        // Every channel count of the reduction (the fixed sizes and the generic one).
        let (h, w) = (40, 52);
        let chain = Chain::new(h, w).unwrap().resize(9, 11).unwrap();
        let e = &Executor::Serial;
        let bilinear = crate::remap::Interpolation::Bilinear;
        for c in 1..=5 {
            let data: Vec<u8> = (0..h * w * c).map(|i| (i * 37 % 251) as u8).collect();
            let image = Image::new(&data, h, w, c).unwrap();
            let whole = chain
                .apply_image(image, Border::Reflect, &[0.0], bilinear, true, e)
                .unwrap();
            for ch in 0..c {
                let plane: Vec<u8> = data.iter().skip(ch).step_by(c).copied().collect();
                let alone = chain
                    .apply_image(
                        Image::new(&plane, h, w, 1).unwrap(),
                        Border::Reflect,
                        &[0.0],
                        bilinear,
                        true,
                        e,
                    )
                    .unwrap();
                let mine: Vec<u8> = whole.iter().skip(ch).step_by(c).copied().collect();
                assert_eq!(mine, alone, "channel {ch} of {c}");
            }
        }
    }

    #[test]
    fn regions_starting_inside_the_image_average_their_blocks() {
        // Crops that start at or right of the image's first column and run past its right
        // edge: the region's origin is then >= 0 (every other test has it < 0). Kills
        // `width - ox` -> `width / ox` in reduce_with (a division by zero at origin 0).
        let (h, w) = (20, 30);
        let data: Vec<f64> = (0..h * w).map(|i| (i * 37 % 101) as f64).collect();
        let image = Image::new(&data, h, w, 1).unwrap();
        let mut origins = Vec::new();
        for x in 0..12 {
            let chain = Chain::new(h, w)
                .unwrap()
                .crop(x as f64, 0.0, w, h)
                .unwrap()
                .resize(5, 7)
                .unwrap();
            let map = chain.composed();
            let sources = map.sources((5, 7), &Executor::Serial).unwrap();
            for border in [Border::Constant, Border::Replicate] {
                let plan = Plan::new(map.scale(), &sources, 7, (h, w), border).unwrap();
                let reduced = plan
                    .reduce(image, border, &[-3.0], &Executor::Serial)
                    .unwrap();
                let (_, rw) = plan.shape();
                let [kx, ky] = plan.factors;
                origins.push(plan.origin[0]);
                for (j, &(start, end)) in plan.spans.iter().enumerate() {
                    for i in start..end {
                        let mut sum = 0.0;
                        for dy in 0..ky {
                            for dx in 0..kx {
                                let xi = plan.origin[0] + (i * kx + dx) as i64;
                                let yi = plan.origin[1] + (j * ky + dy) as i64;
                                sum += match (
                                    border_index(xi, w, border),
                                    border_index(yi, h, border),
                                ) {
                                    (Some(c), Some(r)) => data[r * w + c],
                                    _ => -3.0,
                                };
                            }
                        }
                        let mean = sum / (kx * ky) as f64;
                        let got = reduced[j * rw + i];
                        assert!(
                            (got - mean).abs() < 1e-9,
                            "x {x}, block ({i}, {j}): {got} {mean}"
                        );
                    }
                }
            }
        }
        assert!(origins.contains(&0) && origins.contains(&9), "{origins:?}");
    }
}
