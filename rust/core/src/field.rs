//! The displacement field of SPEC §1.1: a sum of normalised Gaussian bumps, evaluated
//! analytically (no blur), accumulated in f64 and stored as f32.

use std::f64::consts::PI;
use std::ops::RangeInclusive;
use std::sync::Arc;

use multiversion::multiversion;

use crate::error::{compact, try_collect, try_filled, try_with_capacity, Error, Result};
use crate::parallel::Executor;

/// Largest accepted number of impulses.
pub const MAX_IMPULSES: usize = 1 << 20;
/// Largest accepted work of one field, in impulse-pixel terms (impulses x pixels; about two
/// seconds of one core): the evaluation cannot be interrupted, so it is bounded instead.
pub const MAX_IMPULSE_WORK: u64 = 1 << 32;
/// Columns of a row whose sums stay in registers while every impulse is added.
const REGISTER_COLUMNS: usize = 16;
/// Pixels scanned side by side when checking a field.
const SCAN_LANES: usize = 8;
/// Estimated single-thread time (ns) of one impulse's term at one pixel (for
/// [`Executor::for_each_row`]'s choice of serial or parallel).
const NS_PER_TERM: f64 = 0.4;
/// Largest accepted image (pixels), so that pixel indices fit in `u32`.
pub const MAX_PIXELS: usize = (u32::MAX as usize) / 2;

/// Impulse positions `s_i = (x, y)` in pixels and their values `(u_i, v_i)`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Impulses {
    /// Positions (x, y).
    pub points: Vec<[f64; 2]>,
    /// Values (u, v).
    pub values: Vec<[f64; 2]>,
}

/// Largest per-axis displacement one impulse can produce: `alpha^2 / (2 pi sigma^2)` pixels
/// (the impulse's own pixel, |u| = alpha).
pub fn peak_displacement(alpha: f64, sigma: f64) -> f64 {
    alpha * alpha / (2.0 * PI * sigma * sigma)
}

/// A dense backward displacement field: source of output pixel `p` is `p + (dx, dy)(p)`.
#[derive(Debug, Clone)]
pub struct DisplacementField {
    height: usize,
    width: usize,
    /// Row-major (dx, dy) per pixel, interleaved so one load serves both.
    d: Vec<[f32; 2]>,
    bound: [f64; 2],
    /// The separable form the grid was evaluated from (None for a field from arrays).
    separable: Option<Arc<ImpulseField>>,
}

/// Fields are equal when their grids are (however they were made).
impl PartialEq for DisplacementField {
    fn eq(&self, other: &Self) -> bool {
        (self.height, self.width, self.bound) == (other.height, other.width, other.bound)
            && self.d == other.d
    }
}

pub(crate) fn check_size(height: usize, width: usize) -> Result<usize> {
    if height == 0 || width == 0 {
        return Err(Error::invalid(
            "height/width",
            format!("must be >= 1, got {height} x {width}"),
        ));
    }
    match height.checked_mul(width) {
        Some(n) if n <= MAX_PIXELS => Ok(n),
        _ => Err(Error::invalid(
            "height/width",
            format!("image of {height} x {width} exceeds {MAX_PIXELS} pixels"),
        )),
    }
}

/// A run of one row of the field: `out[k] = sum_i (wu_i, wv_i) * columns[i][x_start + k]` for
/// the row's `(i, wu_i, wv_i)`, accumulated in f64 from 0 in impulse order. With AVX2 (picked
/// at run time, `vector`) whole blocks take [`evaluate_blocks_avx2`]; neither version fuses
/// the multiply-adds, so both give the same bits.
fn evaluate_span(
    weights: &[(usize, f64, f64)],
    columns: &[f64],
    width: usize,
    x_start: usize,
    out: &mut [[f32; 2]],
    vector: bool,
) {
    let mut done = 0;
    #[cfg(target_arch = "x86_64")]
    if vector && avx2_available() {
        // SAFETY: the CPU has AVX2 (checked just above).
        done = unsafe { evaluate_blocks_avx2(weights, columns, width, x_start, out) };
    }
    let _ = vector;
    let mut blocks = out[done..].chunks_exact_mut(REGISTER_COLUMNS);
    let mut start = x_start + done;
    for block in &mut blocks {
        let block: &mut [[f32; 2]; REGISTER_COLUMNS] = block.try_into().expect("exact chunk");
        accumulate_block(weights, columns, width, start, block);
        start += REGISTER_COLUMNS;
    }
    for (x, out) in blocks.into_remainder().iter_mut().enumerate() {
        accumulate_block::<1>(
            weights,
            columns,
            width,
            start + x,
            std::array::from_mut(out),
        );
    }
}

/// Whether this CPU has AVX2 (cached by std).
fn avx2_available() -> bool {
    #[cfg(target_arch = "x86_64")]
    return std::arch::is_x86_feature_detected!("avx2");
    #[cfg(not(target_arch = "x86_64"))]
    false
}

/// [`accumulate_block`] of the leading whole blocks of [`REGISTER_COLUMNS`] pixels of `out`
/// (columns from `x_start`) with AVX2 intrinsics: per impulse one multiply and one add per
/// value (no fused multiply-add, as the portable code), x and y sums in separate registers,
/// interleaved once per block. Returns the pixels written.
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn evaluate_blocks_avx2(
    weights: &[(usize, f64, f64)],
    columns: &[f64],
    width: usize,
    x_start: usize,
    out: &mut [[f32; 2]],
) -> usize {
    use std::arch::x86_64::*;
    const QUARTERS: usize = REGISTER_COLUMNS / 4;
    let mut blocks = out.chunks_exact_mut(REGISTER_COLUMNS);
    let mut start = x_start;
    for block in &mut blocks {
        let mut acc_x = [_mm256_setzero_pd(); QUARTERS];
        let mut acc_y = [_mm256_setzero_pd(); QUARTERS];
        for &(i, wu, wv) in weights {
            let col = &columns[i * width + start..][..REGISTER_COLUMNS];
            let (wu, wv) = (_mm256_set1_pd(wu), _mm256_set1_pd(wv));
            for q in 0..QUARTERS {
                // SAFETY: `col` holds REGISTER_COLUMNS values, so 4q..4q + 4 lies in it.
                let c = _mm256_loadu_pd(col.as_ptr().add(4 * q));
                acc_x[q] = _mm256_add_pd(acc_x[q], _mm256_mul_pd(wu, c));
                acc_y[q] = _mm256_add_pd(acc_y[q], _mm256_mul_pd(wv, c));
            }
        }
        for q in 0..QUARTERS {
            // Rounded to nearest like `as f32`, then (x, y) pairs of four pixels.
            let (x, y) = (_mm256_cvtpd_ps(acc_x[q]), _mm256_cvtpd_ps(acc_y[q]));
            let pairs = &mut block[4 * q..4 * q + 4];
            // SAFETY: `pairs` is four [f32; 2], i.e. eight floats.
            let dst = pairs.as_mut_ptr().cast::<f32>();
            _mm_storeu_ps(dst, _mm_unpacklo_ps(x, y));
            _mm_storeu_ps(dst.add(4), _mm_unpackhi_ps(x, y));
        }
        start += REGISTER_COLUMNS;
    }
    start - x_start
}

/// `N` consecutive columns from `start` of a row (see [`evaluate_span`]); the sums of a block
/// live in registers while the impulses are added.
#[inline(always)]
fn accumulate_block<const N: usize>(
    weights: &[(usize, f64, f64)],
    columns: &[f64],
    width: usize,
    start: usize,
    out: &mut [[f32; 2]; N],
) {
    let mut acc_x = [0.0f64; N];
    let mut acc_y = [0.0f64; N];
    for &(i, wu, wv) in weights {
        let col: &[f64; N] = columns[i * width + start..][..N]
            .try_into()
            .expect("N columns");
        for k in 0..N {
            acc_x[k] += wu * col[k];
            acc_y[k] += wv * col[k];
        }
    }
    for k in 0..N {
        out[k] = [acc_x[k] as f32, acc_y[k] as f32];
    }
}

/// Lane-wise per-axis maxima of the bit patterns of |d| (sign cleared): for finite values
/// the pattern orders as the value, and infinities and NaN lie above every finite one, so one
/// integer maximum gives both the bound and whether every value is finite (exact, so the
/// order does not matter; lanes let the compiler vectorise the scan, also for AVX2).
#[multiversion(targets("x86_64+avx2"))]
fn scan_lanes(d: &[[f32; 2]]) -> [[u32; 2]; SCAN_LANES] {
    let mut max = [[0u32; 2]; SCAN_LANES];
    let chunks = d.chunks_exact(SCAN_LANES);
    let rest = chunks.remainder();
    for chunk in chunks.chain([rest]) {
        for (v, m) in chunk.iter().zip(&mut max) {
            for k in 0..2 {
                m[k] = m[k].max(v[k].to_bits() & ABS_BITS);
            }
        }
    }
    max
}

/// The bits of an f32 but its sign.
const ABS_BITS: u32 = 0x7fff_ffff;

/// Whether displacements are finite and their per-axis maxima of |d|, from lane-wise maxima
/// of the bits of |d| ([`scan_lanes`]); scans of parts merge into the scan of the whole.
#[derive(Debug, Clone, Copy, Default)]
struct Scan {
    /// Per axis, the largest bit pattern of |d| (0 for no value).
    max: [u32; 2],
}

impl Scan {
    fn of(d: &[[f32; 2]]) -> Self {
        let lanes = scan_lanes(d);
        let lane_max = |k: usize| lanes.iter().map(|m| m[k]).max().unwrap_or(0);
        Scan {
            max: [lane_max(0), lane_max(1)],
        }
    }

    fn merge(&mut self, other: Scan) {
        for k in 0..2 {
            self.max[k] = self.max[k].max(other.max[k]);
        }
    }

    /// Whether every value is finite (|d| below infinity's bits).
    fn finite(&self) -> bool {
        self.max.iter().all(|&m| m < f32::INFINITY.to_bits())
    }

    /// `[max |dx|, max |dy|]` (meaningful when every value is finite).
    fn bound(&self) -> [f32; 2] {
        [f32::from_bits(self.max[0]), f32::from_bits(self.max[1])]
    }
}

/// The error of a field whose displacements overflow float32: blamed on `values` when the
/// field of unit values is representable (alpha / (2 pi sigma^2) is finite and within float32),
/// on alpha/sigma otherwise.
fn overflow(impulses: &Impulses, alpha: f64, sigma: f64) -> Error {
    let unit = alpha / (2.0 * PI * sigma * sigma);
    let largest = impulses
        .values
        .iter()
        .flatten()
        .fold(0.0f64, |m, v| m.max(v.abs()));
    if unit.is_finite() && unit * impulses.values.len() as f64 <= f32::MAX as f64 {
        Error::invalid(
            "values",
            format!(
                "values up to {} with alpha={}, sigma={} give displacements beyond float32",
                compact(largest),
                compact(alpha),
                compact(sigma)
            ),
        )
    } else {
        Error::invalid(
            "alpha/sigma",
            format!(
                "alpha={}, sigma={} give displacements beyond float32",
                compact(alpha),
                compact(sigma)
            ),
        )
    }
}

/// Largest distance (pixels) tabulated by [`Gaussian`]: beyond it the factors are computed one
/// by one.
const MAX_TABULATED_DISTANCE: usize = 1 << 16;

/// The unnormalised Gaussian factor `exp(-(t - s)^2 / (2 sigma^2))` of pixel `t` for an
/// impulse coordinate `s`. When every impulse coordinate is an integer (sampled fields are),
/// `t - s` is an exact integer whose square does not depend on its sign, so the factor is a
/// function of `|t - s|` and one table of those values serves every impulse and both axes
/// (one exponential per distance up to the farthest pixel, `max(height, width)` for impulses
/// inside the grid, instead of `n (height + width)`), with the bits of the direct formula.
enum Gaussian {
    /// Factors by distance `|t - s|`.
    Table(Vec<f64>),
    /// No table: `1 / (2 sigma^2)`.
    Direct(f64),
}

impl Gaussian {
    fn new(impulses: &Impulses, height: usize, width: usize, inv_two_var: f64) -> Result<Self> {
        // Every distance from an integer coordinate to the pixels of its axis.
        let mut reach = 0.0f64;
        for p in &impulses.points {
            if p[0].fract() != 0.0 || p[1].fract() != 0.0 {
                return Ok(Gaussian::Direct(inv_two_var));
            }
            let far = |s: f64, last: usize| s.abs().max((last as f64 - s).abs());
            reach = reach.max(far(p[0], width - 1)).max(far(p[1], height - 1));
        }
        if reach > MAX_TABULATED_DISTANCE as f64 {
            return Ok(Gaussian::Direct(inv_two_var));
        }
        let mut table = try_with_capacity(reach as usize + 1, "field factor table")?;
        table.extend((0..=reach as usize).map(|k| Self::direct(k as f64, inv_two_var)));
        Ok(Gaussian::Table(table))
    }

    /// `exp(-d^2 / (2 sigma^2))` as the field defines it.
    #[inline]
    fn direct(d: f64, inv_two_var: f64) -> f64 {
        (-d * d * inv_two_var).exp()
    }

    /// The factor of pixel `t` for the impulse coordinate `s`.
    #[inline]
    fn at(&self, t: usize, s: f64) -> f64 {
        let d = t as f64 - s;
        match self {
            // An integer s within the reach: |d| is an exact table index.
            Gaussian::Table(table) => table[d.abs() as usize],
            Gaussian::Direct(inv_two_var) => Self::direct(d, *inv_two_var),
        }
    }
}

/// `(min, max)` over `range` of each impulse's factors in `table` (n x `side`), into `out`.
fn factor_ranges(
    table: &[f64],
    side: usize,
    range: RangeInclusive<usize>,
    out: &mut Vec<(f64, f64)>,
) {
    out.clear();
    out.extend(table.chunks_exact(side).map(|factors| {
        factors[range.clone()]
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &f| {
                (lo.min(f), hi.max(f))
            })
    }));
}

/// The field of impulses in separable form, `d(x, y) = sum_i (u_i, v_i) r_i(y) c_i(x)` with
/// `r_i(y) = alpha / (2 pi sigma^2) exp(-(y - s_y)^2 / (2 sigma^2))` and
/// `c_i(x) = exp(-(x - s_x)^2 / (2 sigma^2))`: runs of a row are evaluated on demand, with the
/// bits of the dense field ([`Self::evaluate`], [`DisplacementField::from_impulses`]), so a
/// warp can read the field without a full-size buffer.
#[derive(Debug, Clone)]
pub struct ImpulseField {
    height: usize,
    width: usize,
    impulses: Impulses,
    alpha: f64,
    sigma: f64,
    /// alpha / (2 pi sigma^2).
    norm: f64,
    /// `c_i(x)` per impulse: n x width.
    columns: Vec<f64>,
    /// `r_i(y)` per impulse: n x height.
    rows: Vec<f64>,
}

/// Per-impulse row factors `(i, u_i r_i(y), v_i r_i(y))` of one row, without the impulses whose
/// factor is 0 ([`ImpulseField::row_weights`]).
pub type RowWeights = Vec<(usize, f64, f64)>;

impl ImpulseField {
    /// Checks the arguments of [`DisplacementField::from_impulses`] and computes the column
    /// factors.
    pub fn new(
        height: usize,
        width: usize,
        impulses: &Impulses,
        alpha: f64,
        sigma: f64,
    ) -> Result<Self> {
        let pixels = check_size(height, width)?;
        if !alpha.is_finite() || alpha < 0.0 {
            return Err(Error::invalid(
                "alpha",
                format!("must be finite and >= 0, got {}", compact(alpha)),
            ));
        }
        if !sigma.is_finite() || sigma <= 0.0 {
            return Err(Error::invalid(
                "sigma",
                format!("must be finite and > 0, got {}", compact(sigma)),
            ));
        }
        let n = impulses.points.len();
        if impulses.values.len() != n {
            return Err(Error::invalid(
                "values",
                format!("has {} rows but points has {n}", impulses.values.len()),
            ));
        }
        if n > MAX_IMPULSES {
            return Err(Error::invalid(
                "points",
                format!("at most {MAX_IMPULSES} impulses, got {n}"),
            ));
        }
        let work = (n as u64).saturating_mul(pixels as u64);
        if work > MAX_IMPULSE_WORK {
            return Err(Error::invalid(
                "points",
                format!(
                    "{n} impulses on {height} x {width} pixels are {work} impulse-pixel terms, \
                     over the limit of {MAX_IMPULSE_WORK}"
                ),
            ));
        }
        let finite = |rows: &[[f64; 2]]| rows.iter().flatten().all(|v| v.is_finite());
        if !finite(&impulses.points) {
            return Err(Error::invalid("points", "must be finite"));
        }
        if !finite(&impulses.values) {
            return Err(Error::invalid("values", "must be finite"));
        }
        let norm = alpha / (2.0 * PI * sigma * sigma);
        let inv_two_var = 1.0 / (2.0 * sigma * sigma);
        let gaussian = Gaussian::new(impulses, height, width, inv_two_var)?;
        // Column factors exp(-(x - s_x)^2 / (2 sigma^2)) and row factors
        // alpha / (2 pi sigma^2) exp(-(y - s_y)^2 / (2 sigma^2)) per impulse.
        let mut columns = try_filled(n.saturating_mul(width), 0.0f64, "field columns")?;
        let mut rows = try_filled(n.saturating_mul(height), 0.0f64, "field rows")?;
        for (i, p) in impulses.points.iter().enumerate() {
            for (x, c) in columns[i * width..(i + 1) * width].iter_mut().enumerate() {
                *c = gaussian.at(x, p[0]);
            }
            for (y, r) in rows[i * height..(i + 1) * height].iter_mut().enumerate() {
                *r = norm * gaussian.at(y, p[1]);
            }
        }
        Ok(ImpulseField {
            height,
            width,
            impulses: impulses.clone(),
            alpha,
            sigma,
            norm,
            columns,
            rows,
        })
    }

    /// Rows.
    pub fn height(&self) -> usize {
        self.height
    }
    /// Columns.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Whether every displacement is certainly finite in float32, from the bound
    /// `|d| <= alpha / (2 pi sigma^2) sum_i max(|u_i|, |v_i|)` (each factor is at most 1),
    /// with a factor of 2 to spare for rounding. When false the dense field must be evaluated
    /// to know ([`Self::evaluate`] then fails or succeeds).
    pub fn certainly_finite(&self) -> bool {
        let sum = self
            .impulses
            .values
            .iter()
            .fold(0.0f64, |s, v| s + v[0].abs().max(v[1].abs()));
        let bound = self.norm * sum;
        bound.is_finite() && bound <= f32::MAX as f64 / 2.0
    }

    /// The factors of row `y` for [`Self::evaluate_span`].
    pub fn row_weights(&self, y: usize) -> RowWeights {
        let mut weights = Vec::with_capacity(self.impulses.points.len());
        self.fill_row_weights(y, &mut weights);
        weights
    }

    /// [`Self::row_weights`] into `weights` (cleared first; a buffer reused across rows).
    fn fill_row_weights(&self, y: usize, weights: &mut RowWeights) {
        weights.clear();
        weights.extend(
            self.impulses
                .values
                .iter()
                .enumerate()
                .filter_map(|(i, v)| {
                    let factor = self.row_factor(i, y);
                    (factor != 0.0).then(|| (i, factor * v[0], factor * v[1]))
                }),
        );
    }

    /// `r_i(y) = alpha / (2 pi sigma^2) exp(-(y - s_y)^2 / (2 sigma^2))`.
    #[inline]
    fn row_factor(&self, i: usize, y: usize) -> f64 {
        self.rows[i * self.height + y]
    }

    /// Bounds `[[dx_lo, dx_hi], [dy_lo, dy_hi]]` that contain every displacement of the
    /// dense grid ([`Self::evaluate`]'s float32 values) on a rectangle of pixels, given the
    /// `(min, max)` of each impulse's column factor `c_i` over its columns
    /// ([`Self::column_ranges`]) and of its row factor `r_i` over its rows
    /// ([`Self::row_ranges`]). Interval arithmetic with the grid's own roundings: every term
    /// `(r_i u_i) c_i` lies between those of the factors' range ends, and rounded products,
    /// sums (in impulse order from 0) and the conversion to float32 are monotone, so the
    /// bounds hold exactly, without slack. They are looser than the grid's extremes where the
    /// terms' extremes lie at different pixels.
    pub fn displacement_bounds(
        &self,
        column_ranges: &[(f64, f64)],
        row_ranges: &[(f64, f64)],
    ) -> [[f32; 2]; 2] {
        let mut lo = [0.0f64; 2];
        let mut hi = [0.0f64; 2];
        for ((v, &(c_lo, c_hi)), &(r_lo, r_hi)) in self
            .impulses
            .values
            .iter()
            .zip(column_ranges)
            .zip(row_ranges)
        {
            for k in 0..2 {
                // r, c >= 0: the term (r u) c is monotone in r and in c with u's sign, so its
                // extremes are the terms of (r_lo, c_lo) and (r_hi, c_hi), in either order.
                let (a, b) = ((r_lo * v[k]) * c_lo, (r_hi * v[k]) * c_hi);
                lo[k] += a.min(b);
                hi[k] += a.max(b);
            }
        }
        [[lo[0] as f32, hi[0] as f32], [lo[1] as f32, hi[1] as f32]]
    }

    /// `(min, max)` of the column factor `c_i(x)` over `xs`, per impulse, into `out`.
    pub fn column_ranges(&self, xs: RangeInclusive<usize>, out: &mut Vec<(f64, f64)>) {
        factor_ranges(&self.columns, self.width, xs, out);
    }

    /// `(min, max)` of the row factor `r_i(y)` over `ys`, per impulse, into `out`.
    pub fn row_ranges(&self, ys: RangeInclusive<usize>, out: &mut Vec<(f64, f64)>) {
        factor_ranges(&self.rows, self.height, ys, out);
    }

    /// Displacements of pixels `(x_start + k, y)` into `out[k]`, `weights` those of row `y`
    /// ([`Self::row_weights`]): the dense field's bits. `x_start + out.len()` must not exceed
    /// the width.
    #[inline]
    pub fn evaluate_span(&self, weights: &RowWeights, x_start: usize, out: &mut [[f32; 2]]) {
        evaluate_span(weights, &self.columns, self.width, x_start, out, true);
    }

    /// The dense field (row by row; rows are independent, so the result does not depend on
    /// the executor). Fails when a displacement overflows float32.
    pub fn evaluate(&self, executor: &Executor) -> Result<DisplacementField> {
        let (height, width) = (self.height, self.width);
        let pixels = height * width;
        let n = self.impulses.points.len();
        let work_ns = pixels as f64 * (n.max(1) as f64) * NS_PER_TERM;
        let (d, scan) = if executor.parallel_for(work_ns) {
            let mut d = try_filled(pixels, [0.0f32; 2], "field")?;
            executor.for_each_row(&mut d, width, work_ns, |y, row| {
                self.evaluate_span(&self.row_weights(y), 0, row);
            });
            let scan = Scan::of(&d);
            (d, scan)
        } else {
            // Row by row, each scanned while it is in cache: no zero fill of the field and no
            // second pass over it (and one buffer of row factors).
            let mut d = try_with_capacity(pixels, "field")?;
            let mut row = try_filled(width, [0.0f32; 2], "field row")?;
            let mut weights = try_with_capacity(n, "field row factors")?;
            let mut scan = Scan::default();
            for y in 0..height {
                self.fill_row_weights(y, &mut weights);
                self.evaluate_span(&weights, 0, &mut row);
                scan.merge(Scan::of(&row));
                d.extend_from_slice(&row);
            }
            (d, scan)
        };
        let separable = Some(Arc::new(self.clone()));
        DisplacementField::from_scanned(height, width, d, scan, separable)
            .map_err(|_| overflow(&self.impulses, self.alpha, self.sigma))
    }
}

impl DisplacementField {
    /// Evaluates `alpha * sum_i (u_i, v_i) g(p - s_i)` at every pixel, with
    /// `g(d) = exp(-|d|^2 / (2 sigma^2)) / (2 pi sigma^2)`; impulses are not reflected at the
    /// border. Rows are independent, so the result does not depend on the executor.
    pub fn from_impulses(
        height: usize,
        width: usize,
        impulses: &Impulses,
        alpha: f64,
        sigma: f64,
        executor: &Executor,
    ) -> Result<Self> {
        ImpulseField::new(height, width, impulses, alpha, sigma)?.evaluate(executor)
    }

    /// Checks that every displacement is finite (by its [`Scan`]) and records the per-axis
    /// bound.
    fn from_scanned(
        height: usize,
        width: usize,
        d: Vec<[f32; 2]>,
        scan: Scan,
        separable: Option<Arc<ImpulseField>>,
    ) -> Result<Self> {
        if !scan.finite() {
            let name = if d.iter().all(|v| v[0].is_finite()) {
                "dy"
            } else {
                "dx"
            };
            return Err(Error::invalid(name, "must be finite"));
        }
        let bound = scan.bound();
        Ok(DisplacementField {
            height,
            width,
            d,
            bound: [bound[0] as f64, bound[1] as f64],
            separable,
        })
    }

    /// Wraps user-supplied row-major planes (all values must be finite).
    pub fn from_arrays(height: usize, width: usize, dx: &[f32], dy: &[f32]) -> Result<Self> {
        let pixels = check_size(height, width)?;
        for (name, a) in [("dx", dx), ("dy", dy)] {
            if a.len() != pixels {
                return Err(Error::invalid(
                    name,
                    format!("has {} values, expected {height} x {width}", a.len()),
                ));
            }
        }
        let d = try_collect(dx.iter().zip(dy).map(|(&x, &y)| [x, y]), "field")?;
        let scan = Scan::of(&d);
        Self::from_scanned(height, width, d, scan, None)
    }

    /// Rows.
    pub fn height(&self) -> usize {
        self.height
    }
    /// Columns.
    pub fn width(&self) -> usize {
        self.width
    }
    /// Displacement `(dx, dy)` per pixel, row-major.
    pub fn displacements(&self) -> &[[f32; 2]] {
        &self.d
    }
    /// A row-major copy of one component (0: dx, 1: dy).
    pub fn plane(&self, axis: usize) -> Result<Vec<f32>> {
        try_collect(self.d.iter().map(|v| v[axis]), "field plane")
    }
    /// The separable form this grid was evaluated from, if any.
    pub fn separable(&self) -> Option<&ImpulseField> {
        self.separable.as_deref()
    }
    /// Per-axis maximum |displacement| `[max |dx|, max |dy|]` in pixels.
    pub fn bound(&self) -> [f64; 2] {
        self.bound
    }
    /// Displacement at integer pixel (x, y) in f64.
    #[inline]
    pub fn at(&self, x: usize, y: usize) -> [f64; 2] {
        let v = self.d[y * self.width + x];
        [v[0] as f64, v[1] as f64]
    }
    /// Source `p + d(p)` of integer pixel p = (x, y), in f64.
    #[inline]
    pub fn source(&self, x: usize, y: usize) -> [f64; 2] {
        let d = self.at(x, y);
        [x as f64 + d[0], y as f64 + d[1]]
    }
}

#[cfg(test)]
impl DisplacementField {
    /// The uniform shift `(sx, sy)` on an `h x w` grid (for the crate's tests).
    pub(crate) fn uniform(h: usize, w: usize, sx: f32, sy: f32) -> Self {
        Self::from_arrays(h, w, &vec![sx; h * w], &vec![sy; h * w]).unwrap()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn direct(h: usize, w: usize, imp: &Impulses, alpha: f64, sigma: f64) -> (Vec<f64>, Vec<f64>) {
        let mut dx = vec![0.0; h * w];
        let mut dy = vec![0.0; h * w];
        for y in 0..h {
            for x in 0..w {
                for (p, v) in imp.points.iter().zip(&imp.values) {
                    let d2 = (x as f64 - p[0]).powi(2) + (y as f64 - p[1]).powi(2);
                    let g = (-d2 / (2.0 * sigma * sigma)).exp() / (2.0 * PI * sigma * sigma);
                    dx[y * w + x] += alpha * v[0] * g;
                    dy[y * w + x] += alpha * v[1] * g;
                }
            }
        }
        (dx, dy)
    }

    #[test]
    fn matches_direct_per_pixel_sum() {
        let imp = Impulses {
            points: vec![[3.0, 4.0], [20.5, 1.0], [-5.0, 30.0]],
            values: vec![[100.0, -50.0], [-30.0, 80.0], [60.0, 60.0]],
        };
        let (h, w, alpha, sigma) = (25, 31, 50.0, 6.0);
        let f =
            DisplacementField::from_impulses(h, w, &imp, alpha, sigma, &Executor::Serial).unwrap();
        let (ex, ey) = direct(h, w, &imp, alpha, sigma);
        for i in 0..h * w {
            let d = f.displacements()[i];
            assert!((d[0] as f64 - ex[i]).abs() <= 1e-5 * (1.0 + ex[i].abs()));
            assert!((d[1] as f64 - ey[i]).abs() <= 1e-5 * (1.0 + ey[i].abs()));
        }
        let bx = ex.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        assert!((f.bound()[0] - bx).abs() < 1e-4);
    }

    #[test]
    fn single_impulse_peak_is_the_documented_bound() {
        let (alpha, sigma) = (500.0, 40.0);
        let imp = Impulses {
            points: vec![[50.0, 60.0]],
            values: vec![[alpha, -alpha]],
        };
        let f = DisplacementField::from_impulses(120, 100, &imp, alpha, sigma, &Executor::Serial)
            .unwrap();
        let peak = peak_displacement(alpha, sigma);
        assert!((peak - 24.868).abs() < 1e-3);
        assert!((f.at(50, 60)[0] - peak).abs() < 1e-4);
        assert!((f.at(50, 60)[1] + peak).abs() < 1e-4);
    }

    #[test]
    fn vector_evaluation_is_bit_identical_to_the_portable_one() {
        let mut rng = crate::rng::PortableRng::new(31);
        for width in [1, 15, 16, 17, 40, 71] {
            let n = 5;
            let columns: Vec<f64> = (0..n * width).map(|_| rng.next_f64()).collect();
            // Signs, magnitudes over many octaves, and a dropped impulse (index gaps).
            let weights: Vec<(usize, f64, f64)> = [0, 1, 3, 4]
                .iter()
                .map(|&i| {
                    let scale = 10f64.powi(rng.below(12) as i32 - 4);
                    (
                        i,
                        (rng.next_f64() - 0.5) * scale,
                        (rng.next_f64() - 0.5) * scale,
                    )
                })
                .collect();
            for x_start in [0, width / 3, width - 1] {
                let run = |vector: bool| {
                    let mut out = vec![[0.0f32; 2]; width - x_start];
                    evaluate_span(&weights, &columns, width, x_start, &mut out, vector);
                    out.iter()
                        .flatten()
                        .map(|v| v.to_bits())
                        .collect::<Vec<_>>()
                };
                let portable = run(false);
                assert_eq!(run(true), portable, "width {width}, start {x_start}");
                // The portable sums are those of the definition.
                for (k, pair) in portable.chunks(2).enumerate() {
                    let x = x_start + k;
                    let sum = |axis: usize| {
                        weights.iter().fold(0.0f64, |acc, &(i, wu, wv)| {
                            acc + [wu, wv][axis] * columns[i * width + x]
                        }) as f32
                    };
                    assert_eq!(pair, [sum(0).to_bits(), sum(1).to_bits()]);
                }
            }
        }
    }

    #[test]
    fn parallel_equals_serial_bitwise() {
        let imp = crate::rng::sample_impulses(300, 200, 7, 40.0, 9).unwrap();
        let a =
            DisplacementField::from_impulses(300, 200, &imp, 40.0, 8.0, &Executor::Serial).unwrap();
        let pool = Executor::with_threads(4).unwrap().with_min_work(0.0);
        let b = DisplacementField::from_impulses(300, 200, &imp, 40.0, 8.0, &pool).unwrap();
        assert_eq!(a, b);
    }

    #[test]
    fn certainly_finite_fields_are_finite_and_others_are_evaluated_to_know() {
        let (alpha, sigma) = (500.0, 40.0);
        let imp = crate::rng::sample_impulses(50, 60, 3, alpha, 4).unwrap();
        let field = ImpulseField::new(50, 60, &imp, alpha, sigma).unwrap();
        assert!(field.certainly_finite());
        // Each |d| is within the bound alpha / (2 pi sigma^2) sum_i max(|u_i|, |v_i|).
        let dense = field.evaluate(&Executor::Serial).unwrap();
        let limit = imp
            .values
            .iter()
            .map(|v| v[0].abs().max(v[1].abs()))
            .sum::<f64>()
            * alpha
            / (2.0 * PI * sigma * sigma);
        assert!(dense.bound()[0] <= limit && dense.bound()[1] <= limit);
        // Values near float32's limit: not certain; the one that overflows fails to evaluate.
        let big = |value: f64| Impulses {
            points: vec![[1.0, 1.0]],
            values: vec![[value, 0.0]],
        };
        let unit = 1.0 / (2.0 * PI);
        let near = ImpulseField::new(3, 3, &big(0.9 * f32::MAX as f64 / unit), 1.0, 1.0).unwrap();
        assert!(!near.certainly_finite());
        assert!(near.evaluate(&Executor::Serial).is_ok());
        let over = ImpulseField::new(3, 3, &big(4.0 * f32::MAX as f64 / unit), 1.0, 1.0).unwrap();
        assert!(!over.certainly_finite());
        assert!(over.evaluate(&Executor::Serial).is_err());
        // The bound is the product of the scale and the values' sum: moderate factors whose
        // product overflows are not certain (and fail), a tiny scale makes huge values safe.
        let alpha_of = |norm: f64| norm * 2.0 * PI; // sigma = 1
        let product = ImpulseField::new(3, 3, &big(1e20), alpha_of(1e20), 1.0).unwrap();
        assert!(!product.certainly_finite());
        assert!(product.evaluate(&Executor::Serial).is_err());
        let tiny = ImpulseField::new(3, 3, &big(3e38), alpha_of(1e-30), 1.0).unwrap();
        assert!(tiny.certainly_finite());
        assert!(tiny.evaluate(&Executor::Serial).unwrap().bound()[0] <= 3e8 * 1.000001);
    }

    #[test]
    fn an_overflow_blames_alpha_sigma_only_when_unit_values_overflow() {
        // Two impulses on one pixel; sigma so small that g is alpha / (2 pi sigma^2) there and
        // 0 elsewhere. unit = 0.75 f32::MAX: values (1, 0) overflow (1.5 f32::MAX), and so
        // would any unit values, so alpha/sigma is to blame. unit = 0.25 f32::MAX: unit values
        // stay finite, and values (3, 0) are to blame.
        let argument = |unit: f64, value: f64| {
            let sigma = (1.0 / (2.0 * PI * unit)).sqrt();
            let imp = Impulses {
                points: vec![[1.0, 1.0]; 2],
                values: vec![[value, 0.0]; 2],
            };
            match DisplacementField::from_impulses(3, 3, &imp, 1.0, sigma, &Executor::Serial) {
                Err(Error::InvalidArgument { argument, .. }) => argument,
                other => panic!("unit {unit}, value {value}: {other:?}"),
            }
        };
        let max = f32::MAX as f64;
        assert_eq!(argument(0.75 * max, 1.0), "alpha/sigma");
        assert_eq!(argument(0.25 * max, 3.0), "values");
    }

    #[test]
    fn the_scan_gives_the_largest_magnitude_per_axis_and_rejects_any_non_finite_value() {
        // 1..=37 pixels (whole lanes and remainders), the extreme value at every position.
        for n in 1..=37usize {
            for at in 0..n {
                let mut dx = vec![-0.0f32; n];
                let mut dy: Vec<f32> = (0..n).map(|i| 0.25 * i as f32 - 3.0).collect();
                dx[at] = -7.5;
                let field = DisplacementField::from_arrays(1, n, &dx, &dy).unwrap();
                let largest_y = dy.iter().fold(0.0f32, |m, v| m.max(v.abs()));
                assert_eq!(field.bound(), [7.5, largest_y as f64], "{n} px, at {at}");
                for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, -f32::NAN] {
                    dy[at] = bad;
                    let error = DisplacementField::from_arrays(1, n, &dx, &dy).unwrap_err();
                    assert!(error.to_string().contains("dy"), "{error}");
                    let error = DisplacementField::from_arrays(1, n, &dy, &dx).unwrap_err();
                    assert!(error.to_string().contains("dx"), "{error}");
                }
                dy[at] = f32::MAX;
                let field = DisplacementField::from_arrays(1, n, &dx, &dy).unwrap();
                assert_eq!(field.bound()[1], f32::MAX as f64);
            }
        }
        let zero = DisplacementField::from_arrays(2, 2, &[0.0; 4], &[-0.0; 4]).unwrap();
        assert_eq!(zero.bound(), [0.0, 0.0]);
    }

    #[test]
    fn tabulated_factors_have_the_bits_of_the_direct_formula() {
        // Integer impulses inside, on the edges of and outside a grid (negative ones too):
        // every column and row factor is the direct formula's, bit for bit.
        let (h, w) = (37, 53);
        let points = vec![
            [0.0, 0.0],
            [52.0, 36.0],
            [17.0, 9.0],
            [-40.0, 90.0],
            [-0.0, -3.0],
        ];
        let values = vec![[1.5, -2.0]; points.len()];
        let imp = Impulses { points, values };
        for sigma in [0.7, 6.0, 40.0] {
            let inv_two_var = 1.0 / (2.0 * sigma * sigma);
            let table = Gaussian::new(&imp, h, w, inv_two_var).unwrap();
            assert!(matches!(table, Gaussian::Table(_)));
            let direct = Gaussian::Direct(inv_two_var);
            for p in &imp.points {
                for (s, side) in [(p[0], w), (p[1], h)] {
                    for t in 0..side {
                        let (a, b) = (table.at(t, s), direct.at(t, s));
                        assert_eq!(a.to_bits(), b.to_bits(), "t={t} s={s} sigma={sigma}");
                    }
                }
            }
            let field = ImpulseField::new(h, w, &imp, 300.0, sigma).unwrap();
            let norm = 300.0 / (2.0 * PI * sigma * sigma);
            for (i, p) in imp.points.iter().enumerate() {
                for y in 0..h {
                    let d = y as f64 - p[1];
                    let expected = norm * (-d * d * inv_two_var).exp();
                    assert_eq!(field.row_factor(i, y).to_bits(), expected.to_bits());
                }
                for x in 0..w {
                    let d = x as f64 - p[0];
                    let expected = (-d * d * inv_two_var).exp();
                    assert_eq!(field.columns[i * w + x].to_bits(), expected.to_bits());
                }
            }
        }
        // Fractional or far impulses are computed one by one.
        let inv = 1.0 / 50.0;
        let fractional = Impulses {
            points: vec![[3.0, 4.0], [2.5, 1.0]],
            values: vec![[1.0, 1.0]; 2],
        };
        assert!(matches!(
            Gaussian::new(&fractional, h, w, inv).unwrap(),
            Gaussian::Direct(_)
        ));
        let far = Impulses {
            points: vec![[(MAX_TABULATED_DISTANCE + 1) as f64, 0.0]],
            values: vec![[1.0, 1.0]],
        };
        assert!(matches!(
            Gaussian::new(&far, h, w, inv).unwrap(),
            Gaussian::Direct(_)
        ));
    }

    #[test]
    fn rejects_bad_arguments() {
        let imp = Impulses::default();
        let e = &Executor::Serial;
        assert!(DisplacementField::from_impulses(0, 3, &imp, 1.0, 1.0, e).is_err());
        assert!(DisplacementField::from_impulses(3, 3, &imp, f64::NAN, 1.0, e).is_err());
        assert!(DisplacementField::from_impulses(3, 3, &imp, 1.0, 0.0, e).is_err());
        let huge = Impulses {
            points: vec![[0.0, 0.0]],
            values: vec![[1e30, 0.0]],
        };
        assert!(DisplacementField::from_impulses(3, 3, &huge, 1e30, 1e-10, e).is_err());
        assert!(DisplacementField::from_arrays(2, 2, &[0.0; 3], &[0.0; 4]).is_err());
        assert!(DisplacementField::from_arrays(1, 1, &[f32::NAN], &[0.0]).is_err());
    }

    #[test]
    fn images_are_accepted_up_to_max_pixels_and_refused_beyond() {
        // The limit keeps pixel indices in u32; the check needs no allocation, so it is tested
        // at its edge: MAX_PIXELS pixels pass (refused afterwards only for the planes' length),
        // one more, 2^31 and an overflowing product are refused naming the shape.
        let argument = |r: Result<DisplacementField>| match r {
            Err(Error::InvalidArgument { argument, .. }) => argument,
            other => panic!("expected a refusal, got {other:?}"),
        };
        assert_eq!(MAX_PIXELS, (1 << 31) - 1);
        assert_eq!(check_size(MAX_PIXELS, 1).unwrap(), MAX_PIXELS);
        assert_eq!(check_size(1, MAX_PIXELS).unwrap(), MAX_PIXELS);
        assert_eq!(
            argument(DisplacementField::from_arrays(MAX_PIXELS, 1, &[], &[])),
            "dx"
        );
        for (h, w) in [(MAX_PIXELS + 1, 1), (1 << 16, 1 << 15), (usize::MAX, 2)] {
            assert_eq!(
                argument(DisplacementField::from_arrays(h, w, &[], &[])),
                "height/width",
                "{h} x {w}"
            );
        }
    }

    #[test]
    fn fields_are_equal_exactly_when_their_shapes_and_grids_are() {
        let e = &Executor::Serial;
        let imp = crate::rng::sample_impulses(6, 4, 2, 30.0, 5).unwrap();
        let sampled = DisplacementField::from_impulses(6, 4, &imp, 30.0, 3.0, e).unwrap();
        let (dx, dy) = (sampled.plane(0).unwrap(), sampled.plane(1).unwrap());
        // The same grid from arrays (no separable form) is equal.
        assert_eq!(
            DisplacementField::from_arrays(6, 4, &dx, &dy).unwrap(),
            sampled
        );
        // One value changed in either plane, or the same values in another shape, are not.
        let mut other = dx.clone();
        other[7] = f32::from_bits(other[7].to_bits() ^ 1);
        for (h, w, x, y) in [
            (6, 4, &other, &dy),
            (6, 4, &dx, &other),
            (4, 6, &dx, &dy),
            (3, 8, &dx, &dy),
        ] {
            let field = DisplacementField::from_arrays(h, w, x, y).unwrap();
            assert_ne!(field, sampled, "{h} x {w}");
        }
    }

    #[test]
    fn displacement_bounds_of_one_impulse_are_the_grids_extremes_exactly() {
        // With one impulse r depends on y only and c on x only, so the term's extremes over a
        // rectangle are attained at its pixels: the bounds must equal the dense grid's min and
        // max there, bit for bit (the interval arithmetic has no slack to hide a wrong
        // product, a swapped range or a lost sign). Several impulses: the bounds hold the
        // grid's values. Rectangles across the impulse's row and column, beside it and at the
        // far edges; positive and negative values.
        let e = &Executor::Serial;
        let (h, w) = (37, 45);
        for (imp, sigma) in [
            (vec![[20.0, 14.0]], 6.0),
            (vec![[-3.0, 40.5]], 9.0),
            (vec![[44.0, 0.0], [10.0, 30.0], [25.5, -4.0]], 5.0),
        ] {
            let values: Vec<[f64; 2]> = (0..imp.len())
                .map(|i| [[300.0, -200.0], [-150.0, 90.0], [40.0, 40.0]][i])
                .collect();
            let impulses = Impulses {
                points: imp.clone(),
                values,
            };
            let separable = ImpulseField::new(h, w, &impulses, 80.0, sigma).unwrap();
            let grid = separable.evaluate(e).unwrap();
            for (xs, ys) in [
                (0..=44, 0..=36),
                (15..=25, 10..=20),
                (0..=3, 30..=36),
                (40..=44, 0..=0),
                (22..=22, 5..=9),
            ] {
                let (mut columns, mut rows) = (Vec::new(), Vec::new());
                separable.column_ranges(xs.clone(), &mut columns);
                separable.row_ranges(ys.clone(), &mut rows);
                let bounds = separable.displacement_bounds(&columns, &rows);
                for (k, bound) in bounds.iter().enumerate() {
                    let values: Vec<f32> = ys
                        .clone()
                        .flat_map(|y| xs.clone().map(move |x| (x, y)))
                        .map(|(x, y)| grid.displacements()[y * w + x][k])
                        .collect();
                    let min = values.iter().copied().fold(f32::INFINITY, f32::min);
                    let max = values.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                    if imp.len() == 1 {
                        assert_eq!(*bound, [min, max], "{xs:?} x {ys:?}, axis {k}");
                    } else {
                        assert!(bound[0] <= min && max <= bound[1], "{xs:?} x {ys:?}");
                    }
                }
            }
        }
    }
}
