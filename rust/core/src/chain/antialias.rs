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
use crate::remap::{border_index, expand_fill, Border, BoxSum, Divisor, Image, Sample, CHUNK};

use super::apply_affine;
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

/// The [`bounding_box`] of each run of [`BOX_RUN`] pixels of `sources` into `boxes`, one per
/// run (also built for AVX2, picked at run time: minima and maxima are exact, so every version
/// finds the same boxes).
#[multiversion(targets("x86_64+avx2"))]
fn boxes_of_runs(sources: &[[f64; 2]], boxes: &mut [[f64; 4]]) {
    for (b, run) in boxes.iter_mut().zip(sources.chunks(BOX_RUN)) {
        *b = bounding_box(run);
    }
}

/// Whether a [`bounding_box`] holds a source (some coordinate of its run is not NaN).
fn holds_a_source(b: &[f64; 4]) -> bool {
    b[0] <= b[1] && b[2] <= b[3]
}

/// The bounding boxes of the runs of [`BOX_RUN`] pixels of every row of the sources of `map`
/// over a `(height, width)` output that hold a source, in order; the map is evaluated chunk
/// by chunk into one buffer per worker (no table of every output pixel: the resample
/// evaluates it again per run).
pub fn source_boxes(
    map: &ComposedMap<'_>,
    shape: (usize, usize),
    executor: &Executor,
) -> Result<Vec<[f64; 4]>> {
    // Chunks of whole runs: the boxes of a row are those of its chunks.
    const _: () = assert!(CHUNK.is_multiple_of(BOX_RUN));
    let (height, width) = shape;
    let runs = width.div_ceil(BOX_RUN);
    let mut boxes = try_filled(height * runs, [0.0f64; 4], "run boxes")?;
    let buffer = || vec![[0.0f64; 2]; width.min(CHUNK)];
    let work_ns = map.work_ns(height * width);
    executor.for_each_row_with(&mut boxes, runs, work_ns, buffer, |sources, y, row| {
        for (k, chunk) in row.chunks_mut(CHUNK / BOX_RUN).enumerate() {
            let x = k * CHUNK;
            let sources = &mut sources[..CHUNK.min(width - x)];
            map.evaluate_run(x, y, sources);
            boxes_of_runs(sources, chunk);
        }
    });
    boxes.retain(holds_a_source);
    Ok(boxes)
}

/// The boxes of [`source_boxes`] from a table of sources (`out_width` per row).
#[cfg(test)]
fn run_boxes(sources: &[[f64; 2]], out_width: usize) -> Vec<[f64; 4]> {
    let mut boxes = Vec::new();
    for row in sources.chunks(out_width) {
        let mut per_run = vec![[0.0f64; 4]; row.len().div_ceil(BOX_RUN)];
        boxes_of_runs(row, &mut per_run);
        boxes.extend(per_run.into_iter().filter(holds_a_source));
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
    /// [`needs_prefilter`]) whose output pixels read the sources of `boxes` ([`source_boxes`])
    /// from an input of `in_shape` with `border`; None when there is no box (no source is
    /// finite).
    pub fn new(
        scale: [f64; 2],
        boxes: &[[f64; 4]],
        in_shape: (usize, usize),
        border: Border,
    ) -> Option<Self> {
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
        plan.spans = mark_spans(boxes, &plan.to_reduced(), columns, rows);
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
    /// [`pair_sums`] (blocks two pixels wide).
    #[inline(always)]
    fn pair_sums(sums: &[Self::Sum], c: usize, out: &mut [Self::Sum]) {
        pair_sums(sums, c, out);
    }
    /// `out[i] = totals[i] / n` as samples, for boxes of `n` samples (`divisor` its inverse).
    fn means(totals: &[Self::Sum], n: usize, divisor: &Divisor, out: &mut [Self::Value]);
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
    fn means(totals: &[T::Sum], _n: usize, divisor: &Divisor, out: &mut [T]) {
        for (value, &total) in out.iter_mut().zip(totals) {
            *value = T::from_sum(total, divisor);
        }
    }
}

/// uint8 samples summed in u16 (boxes of at most 257 samples).
struct Narrow;

impl Sums for Narrow {
    type Value = u8;
    type Sum = u16;
    /// Three channels (the common case, which the compiler does not vectorise): the sums of a
    /// block as one u64 addition of four u16 lanes, `sums[6 j..6 j + 4] + sums[6 j + 3..6 j +
    /// 7]`, stored to `out[3 j..3 j + 4]` (the fourth lane, a stray sum, is overwritten by the
    /// next block; the last block goes the plain way). No lane carries into the next: a lane
    /// adds two column sums of at most `ky * 255`, and `2 ky * 255 <= u16::MAX` (the boxes of
    /// [`Narrow`]).
    #[inline(always)]
    fn pair_sums(sums: &[u16], c: usize, out: &mut [u16]) {
        let blocks = out.len() / 3;
        if c != 3 || blocks < 2 {
            return pair_sums(sums, c, out);
        }
        assert!(sums.len() >= 6 * blocks, "sums of {blocks} blocks");
        let (src, dst) = (sums.as_ptr(), out.as_mut_ptr());
        for j in 0..blocks - 1 {
            // SAFETY: j <= blocks - 2, so the reads end at sums[6 j + 7] <= sums[6 blocks - 5]
            // and the write at out[3 j + 3] <= out[3 blocks - 3], inside both slices.
            unsafe {
                let low = src.add(6 * j).cast::<u64>().read_unaligned();
                let high = src.add(6 * j + 3).cast::<u64>().read_unaligned();
                dst.add(3 * j).cast::<u64>().write_unaligned(low + high);
            }
        }
        let last = blocks - 1;
        pair_sums(
            &sums[6 * last..6 * blocks],
            3,
            &mut out[3 * last..3 * blocks],
        );
    }
    #[inline(always)]
    fn of(value: u8) -> u16 {
        value as u16
    }
    fn fill(value: f64) -> u16 {
        u8::sum_of_fill(value) as u16
    }
    /// For a power of two `n = 2^s`, `(total + n / 2) >> s` in u16 lanes (twice those of the
    /// f32 lanes of `u8::from_sum`, and no conversions): the same value, as `from_sum`'s f32
    /// arithmetic is exact there (`total / n` has at most `s <= 8` fractional bits) and
    /// rounds half up (`total + n / 2 <= 255.5 n` fits u16 for `n <= 256`).
    #[inline(always)]
    fn means(totals: &[u16], n: usize, divisor: &Divisor, out: &mut [u8]) {
        if n.is_power_of_two() {
            let (half, shift) = ((n / 2) as u16, n.trailing_zeros());
            for (value, &total) in out.iter_mut().zip(totals) {
                *value = ((total + half) >> shift) as u8;
            }
        } else {
            for (value, &total) in out.iter_mut().zip(totals) {
                *value = u8::from_sum(total as u32, divisor);
            }
        }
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
    let values = &mut reduced[start * c..end * c];
    if kx == 1 {
        // The column sums are the block sums.
        A::means(sums, ky, &job.divisor, values);
        return;
    }
    let blocks = &mut scratch.blocks[..(end - start) * c];
    if kx == 2 {
        A::pair_sums(sums, c, blocks);
    } else {
        sum_blocks(sums, kx, c, &mut scratch.windows, blocks);
    }
    A::means(blocks, kx * ky, &job.divisor, values);
}

/// [`sum_blocks`] for `k = 2`: pixel pairs directly, `out[j c + ch] = sums[2 j c + ch] +
/// sums[(2 j + 1) c + ch]` (the same additions, without the window buffer and the pick),
/// inlined with a constant channel count for the common ones.
#[inline(always)]
fn pair_sums<S: BoxSum>(sums: &[S], c: usize, out: &mut [S]) {
    #[inline(always)]
    fn pairs<S: BoxSum>(sums: &[S], c: usize, out: &mut [S]) {
        for (o, pair) in out.chunks_exact_mut(c).zip(sums.chunks_exact(2 * c)) {
            for ch in 0..c {
                let mut total = pair[ch];
                total += pair[c + ch];
                o[ch] = total;
            }
        }
    }
    match c {
        1 => pairs(sums, 1, out),
        3 => pairs(sums, 3, out),
        4 => pairs(sums, 4, out),
        _ => pairs(sums, c, out),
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
        // Up to the cap the factor is ceil(s / 2); from 2 MAX_FACTOR on it is the cap.
        assert_eq!(
            [2050.5, 3000.0, 4094.0, 4095.0, 4096.0, 5000.0].map(factor),
            [1026, 1500, 2047, MAX_FACTOR, MAX_FACTOR, MAX_FACTOR]
        );
        for s in [2.01, 3.3, 7.9, 100.0, 3999.0] {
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
            Plan::new(
                [3.0, 3.0],
                &run_boxes(&nowhere, 2),
                (10, 10),
                Border::Constant
            ),
            None
        );
    }

    #[test]
    fn spans_stay_inside_the_reduced_image_for_sources_far_outside() {
        // One output row whose sources run from far left to far right of a 20 x 20 image:
        // the region is clipped to the image plus two blocks, the boxes are not.
        let sources: Vec<[f64; 2]> = (0..8).map(|i| [-60.0 + 30.0 * i as f64, 10.0]).collect();
        for border in [Border::Constant, Border::Replicate] {
            let plan = Plan::new([4.0, 4.0], &run_boxes(&sources, 8), (20, 20), border).unwrap();
            let (_, columns) = plan.shape();
            assert!(
                plan.spans.iter().all(|&(s, e)| s <= e && e <= columns),
                "{border:?}: spans {:?} beyond {columns} columns",
                plan.spans
            );
            assert!(plan.spans.iter().any(|&(s, e)| s == 0 && e == columns));
        }
        // The same down the image (sources from far above to far below): every reduced row
        // is marked, none beyond the last.
        let sources: Vec<[f64; 2]> = (0..8).map(|i| [10.0, -60.0 + 30.0 * i as f64]).collect();
        for border in [Border::Constant, Border::Replicate] {
            let plan = Plan::new([4.0, 4.0], &run_boxes(&sources, 8), (20, 20), border).unwrap();
            let (rows, _) = plan.shape();
            assert_eq!(plan.spans.len(), rows, "{border:?}");
            assert!(
                plan.spans.iter().all(|&(s, e)| s < e),
                "{border:?}: unmarked rows in {:?}",
                plan.spans
            );
        }
    }

    /// The bilinear taps of reduced coordinate `q` (columns floor(x), +1 on rows floor(y),
    /// +1) lie in those rows' spans.
    fn assert_taps_in_spans(plan: &Plan, q: [f64; 2]) {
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

    #[test]
    fn blocks_are_means_and_the_map_points_at_their_centres() {
        let (h, w) = (12, 16);
        let data: Vec<f64> = (0..h * w).map(|i| i as f64).collect();
        let chain = Chain::new(h, w).unwrap().resize(3, 4).unwrap();
        let map = chain.composed();
        let sources = map.sources((3, 4), &Executor::Serial).unwrap();
        let plan = Plan::new(
            map.scale(),
            &run_boxes(&sources, 4),
            (h, w),
            Border::Replicate,
        )
        .unwrap();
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
            assert_taps_in_spans(&plan, q);
        }
    }

    #[test]
    fn taps_on_integer_reduced_coordinates_stay_in_their_spans() {
        // A tap at an integer reduced coordinate reads its right (lower) neighbour with weight
        // 0: the spans must still hold it, as every other tap. Sources land exactly on
        // integers after a crop by whole pixels then a shrink by 4 (crop 1: x = 4 i + 2.5,
        // factor 2, origin 0, so 2 i + 1) or by 8 (crop 2: factor 4). Kills `t > v` ->
        // `t >= v` in mark_spans' floor (the last column and row of such a box were left out).
        let e = &Executor::Serial;
        let mut on_integers = 0;
        for (crop, (ch, cw), (oh, ow)) in [
            (1, (40, 40), (10, 10)),
            (3, (24, 40), (6, 10)),
            (2, (48, 64), (6, 8)),
            (1, (20, 36), (5, 9)),
        ] {
            let (h, w) = (ch + crop + 1, cw + crop + 1);
            let chain = Chain::new(h, w)
                .unwrap()
                .crop(crop as f64, crop as f64, cw, ch)
                .unwrap()
                .resize(oh, ow)
                .unwrap();
            let map = chain.composed();
            let boxes = source_boxes(&map, (oh, ow), e).unwrap();
            let plan = Plan::new(map.scale(), &boxes, (h, w), Border::Replicate).unwrap();
            let to = plan.to_reduced();
            for s in map.sources((oh, ow), e).unwrap() {
                let q = crate::chain::apply_affine(&to, s);
                on_integers +=
                    usize::from(q[0] == q[0].floor()) + usize::from(q[1] == q[1].floor());
                assert_taps_in_spans(&plan, q);
            }
        }
        assert!(
            on_integers > 100,
            "{on_integers} taps on integers: the test tells nothing"
        );
    }

    #[test]
    fn a_box_starting_just_left_of_the_reduced_image_keeps_its_edge_column() {
        // Replicate border: a tap left of the reduced image reads its column 0. The crop at
        // x = -8 then the shrink by 4 put the first source at x = -6.5, left of the region
        // (clipped at -4, origin -6), at reduced x = -0.5. Kills `t - 1.0` -> `t + 1.0` in
        // mark_spans' floor (the span then started at column 1).
        let e = &Executor::Serial;
        let chain = Chain::new(20, 20)
            .unwrap()
            .crop(-8.0, 0.0, 40, 20)
            .unwrap()
            .resize(5, 10)
            .unwrap();
        let map = chain.composed();
        let boxes = source_boxes(&map, (5, 10), e).unwrap();
        let plan = Plan::new(map.scale(), &boxes, (20, 20), Border::Replicate).unwrap();
        let (rh, rw) = plan.shape();
        let to = plan.to_reduced();
        let mut left_of_the_image = 0;
        for s in map.sources((5, 10), e).unwrap() {
            let q = crate::chain::apply_affine(&to, s);
            left_of_the_image += usize::from(q[0] > -1.0 && q[0] < 0.0);
            let tap = |v: f64, last: usize| (v.floor().max(0.0) as usize).min(last);
            let (i0, i1) = (tap(q[0], rw - 1), tap(q[0] + 1.0, rw - 1));
            for row in [tap(q[1], rh - 1), tap(q[1] + 1.0, rh - 1)] {
                let (start, end) = plan.spans[row];
                assert!(
                    start <= i0 && i1 < end,
                    "{q:?} outside {:?}",
                    plan.spans[row]
                );
            }
        }
        assert!(left_of_the_image > 0, "no source at reduced x in (-1, 0)");
    }

    #[test]
    fn uint8_blocks_are_rounded_means_for_every_factor_and_channel_count() {
        // The u16 sums (Narrow) of every block width path: k = 1 (no pairs), 2 (the pairs, the
        // three-channel u64 lanes), 3 and 4 (windows), power-of-two boxes (shifts) and others;
        // and boxes of more than 257 samples (17 x 18, 16 x 17), whose sums of bright pixels
        // overflow u16, so they take u32 sums (Native).
        let e = &Executor::Serial;
        for ((h, w), (kx, out_w), (ky, out_h)) in [
            ((48, 60), (1, 30), (2, 16)),
            ((48, 60), (2, 20), (2, 16)),
            ((48, 60), (2, 20), (1, 24)),
            ((48, 60), (2, 20), (4, 6)),
            ((48, 60), (3, 12), (2, 16)),
            ((48, 60), (4, 8), (4, 6)),
            ((70, 68), (17, 2), (18, 2)),
            ((68, 64), (16, 2), (17, 2)),
        ] {
            let chain = Chain::new(h, w).unwrap().resize(out_h, out_w).unwrap();
            let map = chain.composed();
            let boxes = source_boxes(&map, (out_h, out_w), e).unwrap();
            let plan = Plan::new(map.scale(), &boxes, (h, w), Border::Replicate).unwrap();
            assert_eq!(plan.factors, [kx, ky]);
            for (c, bright) in (1..=5).flat_map(|c| [(c, false), (c, true)]) {
                let value = |i: usize| match bright {
                    false => (i * 97 % 256) as u8,
                    true => 255 - (i * 97 % 13) as u8,
                };
                let data: Vec<u8> = (0..h * w * c).map(value).collect();
                let image = Image::new(&data, h, w, c).unwrap();
                let reduced = plan.reduce(image, Border::Replicate, &[0.0], e).unwrap();
                let (_, rw) = plan.shape();
                let divisor = Divisor::new(kx * ky);
                let mut checked = 0;
                for (j, &(start, end)) in plan.spans.iter().enumerate() {
                    checked += end - start;
                    for i in start..end {
                        let x0 = plan.origin[0] + (i * kx) as i64;
                        let y0 = plan.origin[1] + (j * ky) as i64;
                        for ch in 0..c {
                            let mut sum = 0u32;
                            for y in y0..y0 + ky as i64 {
                                for x in x0..x0 + kx as i64 {
                                    let cx = x.clamp(0, w as i64 - 1) as usize;
                                    let cy = y.clamp(0, h as i64 - 1) as usize;
                                    sum += data[(cy * w + cx) * c + ch] as u32;
                                }
                            }
                            assert_eq!(
                                reduced[(j * rw + i) * c + ch],
                                u8::from_sum(sum, &divisor),
                                "k {kx} x {ky}, {c} channels (bright {bright}), block ({i}, {j}) channel {ch}"
                            );
                        }
                    }
                }
                assert!(
                    checked >= out_w * out_h / 2,
                    "k {kx} x {ky}: {checked} blocks"
                );
            }
        }
    }

    #[test]
    fn power_of_two_means_equal_the_float_mean_for_every_total() {
        for n in [1usize, 2, 4, 8, 16, 32, 64, 128, 256] {
            let totals: Vec<u16> = (0..=(255 * n) as u16).collect();
            let mut shifted = vec![0u8; totals.len()];
            Narrow::means(&totals, n, &Divisor::new(n), &mut shifted);
            for (&total, &mean) in totals.iter().zip(&shifted) {
                assert_eq!(
                    mean,
                    u8::from_sum(total as u32, &Divisor::new(n)),
                    "{total} / {n}"
                );
            }
        }
    }

    #[test]
    fn three_channel_lanes_equal_the_plain_pair_sums() {
        // Column sums up to the largest of two-pixel-wide boxes (ky = 128), every block count
        // from the plain path's (one) up.
        let mut rng = crate::rng::PortableRng::new(5);
        for blocks in 1..=9 {
            let sums: Vec<u16> = (0..6 * blocks)
                .map(|_| (rng.next_f64() * (128.0 * 255.0 + 1.0)) as u16)
                .collect();
            let mut lanes = vec![0u16; 3 * blocks];
            Narrow::pair_sums(&sums, 3, &mut lanes);
            let mut plain = vec![0u16; 3 * blocks];
            pair_sums(&sums, 3, &mut plain);
            assert_eq!(lanes, plain, "{blocks} blocks");
        }
    }

    #[test]
    fn chunked_boxes_equal_the_boxes_of_the_whole_source_table() {
        // Rows longer than a chunk, not a multiple of a run, with an elastic step first.
        let e = &Executor::Serial;
        let imp = crate::rng::sample_impulses(40, 530, 3, 200.0, 8).unwrap();
        let field =
            crate::field::DisplacementField::from_impulses(40, 530, &imp, 200.0, 9.0, e).unwrap();
        let chain = Chain::new(100, 1600)
            .unwrap()
            .rotate(17.0, None, false)
            .unwrap()
            .resize(40, 530)
            .unwrap()
            .elastic(std::sync::Arc::new(field))
            .unwrap();
        let map = chain.composed();
        let sources = map.sources((40, 530), e).unwrap();
        assert_eq!(
            source_boxes(&map, (40, 530), e).unwrap(),
            run_boxes(&sources, 530)
        );
        let pool = Executor::with_threads(3).unwrap().with_min_work(0.0);
        assert_eq!(
            source_boxes(&map, (40, 530), &pool).unwrap(),
            run_boxes(&sources, 530)
        );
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
        let plan = Plan::new(
            map.scale(),
            &run_boxes(&sources, 8),
            (h, w),
            Border::Constant,
        )
        .unwrap();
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
    fn rows_reading_only_beyond_the_left_edge_get_the_fill() {
        // A sheared shrink, backward (x, y) = (4 xo + 16 yo - 60, 4 yo): output row 0 reads
        // x in [-60, -44] only, so its reduced rows' spans lie wholly left of the image (in
        // the region's margin, ending columns before it), while row 4 reads the image.
        let (h, w) = (20, 20);
        let data: Vec<u8> = (0..h * w * 3).map(|i| (i * 37 % 251) as u8).collect();
        let forward = [0.25, -1.0, 15.0, 0.0, 0.25, 0.0];
        let chain = Chain::new(h, w)
            .unwrap()
            .affine(forward, Some((5, 5)))
            .unwrap();
        let image = Image::new(&data, h, w, 3).unwrap();
        let bilinear = crate::remap::Interpolation::Bilinear;
        let fill = [7.0, 8.0, 9.0];
        let out = chain
            .apply_image(
                image,
                Border::Constant,
                &fill,
                bilinear,
                true,
                &Executor::Serial,
            )
            .unwrap();
        assert_eq!(&out[..5 * 3], &[7, 8, 9].repeat(5)[..]);
        assert!(out[4 * 5 * 3..].chunks(3).any(|p| p != [7, 8, 9]));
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
        // Every channel count of the reduction (the fixed sizes and the generic one), for a
        // plain resize (spans from the region's first column), a rotated crop inside the image
        // (a region origin right of column 0, spans starting inside their rows) and one that
        // reaches beyond the left edge (spans starting left of the image).
        let (h, w) = (40, 52);
        let resize = Chain::new(h, w).unwrap().resize(9, 11).unwrap();
        let rotated = Chain::new(h, w)
            .unwrap()
            .rotate(30.0, None, false)
            .unwrap()
            .crop(14.0, 8.0, 30, 26)
            .unwrap()
            .resize(7, 8)
            .unwrap();
        let beyond_left = Chain::new(h, w)
            .unwrap()
            .rotate(30.0, None, false)
            .unwrap()
            .crop(-9.0, 4.0, 30, 26)
            .unwrap()
            .resize(7, 8)
            .unwrap();
        let e = &Executor::Serial;
        let bilinear = crate::remap::Interpolation::Bilinear;
        let chains = [
            ("resize", resize),
            ("rotated crop", rotated),
            ("rotated crop beyond the left edge", beyond_left),
        ];
        for (name, chain) in chains {
            for border in [Border::Reflect, Border::Constant, Border::Replicate] {
                for c in 1..=5 {
                    let data: Vec<u8> = (0..h * w * c).map(|i| (i * 37 % 251) as u8).collect();
                    let image = Image::new(&data, h, w, c).unwrap();
                    let whole = chain
                        .apply_image(image, border, &[9.0], bilinear, true, e)
                        .unwrap();
                    for ch in 0..c {
                        let plane: Vec<u8> = data.iter().skip(ch).step_by(c).copied().collect();
                        let plane = Image::new(&plane, h, w, 1).unwrap();
                        let alone = chain
                            .apply_image(plane, border, &[9.0], bilinear, true, e)
                            .unwrap();
                        let mine: Vec<u8> = whole.iter().skip(ch).step_by(c).copied().collect();
                        assert_eq!(mine, alone, "{name}, {border:?}: channel {ch} of {c}");
                    }
                }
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
                let plan = Plan::new(map.scale(), &run_boxes(&sources, 7), (h, w), border).unwrap();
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
