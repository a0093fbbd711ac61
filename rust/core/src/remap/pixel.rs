//! Pixel arithmetic of the remap kernels: the border modes and their taps, the sample types,
//! their interpolation arithmetic and the fixed-point format of the uint8 kernel (shared with
//! its AVX2 version).

use std::ops::{Add, AddAssign, Mul, Sub};

use crate::error::{Error, Result};

/// How taps outside the image are read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Border {
    /// The fill value.
    Constant,
    /// The nearest edge pixel.
    Replicate,
    /// Mirrored about the edge pixel (edge not repeated).
    Reflect,
}

impl Border {
    /// Parses "constant", "replicate" or "reflect".
    pub fn parse(name: &str) -> Result<Self> {
        match name {
            "constant" => Ok(Border::Constant),
            "replicate" => Ok(Border::Replicate),
            "reflect" => Ok(Border::Reflect),
            other => Err(Error::invalid(
                "border",
                format!("must be one of 'constant', 'replicate', 'reflect', got {other:?}"),
            )),
        }
    }
}

/// Index of tap `i` (any integer) inside `0..n`, or `None` for a constant border.
#[inline]
pub(crate) fn border_index(i: i64, n: usize, border: Border) -> Option<usize> {
    let last = n as i64 - 1;
    if (0..=last).contains(&i) {
        return Some(i as usize);
    }
    match border {
        Border::Constant => None,
        Border::Replicate => Some(i.clamp(0, last) as usize),
        Border::Reflect => {
            if last == 0 {
                return Some(0);
            }
            let period = 2 * last;
            let r = i.rem_euclid(period);
            Some(if r > last { period - r } else { r } as usize)
        }
    }
}

/// Source coordinates are clamped to +-this before flooring (far outside any image; the
/// uint8 kernel's fixed-point coordinates stay exact in f64 and i64).
pub(crate) const COORDINATE_LIMIT: f64 = (1u64 << 40) as f64;

/// Largest field height and width whose displacements the vector kernel reads directly:
/// within it, the f64 path's `floor(2^11 (p + d) + 0.5)` is the exact value for every
/// |d| < [`DISPLACED_SHIFT_LIMIT`] (its sums are exact for |d| >= 2^-15; smaller shifts
/// leave the value far from a rounding boundary), as is the kernel's float32 formula.
pub(crate) const DISPLACED_EXTENT: usize = 1 << 15;
/// Largest |displacement| (px, exclusive) the vector kernel reads directly; pixels with
/// larger ones take the border path.
pub(crate) const DISPLACED_SHIFT_LIMIT: f32 = 65536.0;

/// Arithmetic type of the interpolation.
pub trait Accumulator:
    Copy + Send + Sync + Add<Output = Self> + Sub<Output = Self> + Mul<Output = Self>
{
    /// 0.
    const ZERO: Self;
    /// 1.
    const ONE: Self;
    /// Narrowing (or identity) conversion from f64.
    fn from_f64(value: f64) -> Self;
    /// Widening (or identity) conversion to f64.
    fn to_f64(self) -> f64;
}

impl Accumulator for f32 {
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;
    #[inline]
    fn from_f64(value: f64) -> Self {
        value as f32
    }
    #[inline]
    fn to_f64(self) -> f64 {
        self as f64
    }
}

impl Accumulator for f64 {
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;
    #[inline]
    fn from_f64(value: f64) -> Self {
        value
    }
    #[inline]
    fn to_f64(self) -> f64 {
        self
    }
}

/// An exact sum of samples (the box sums of the antialiasing prefilter).
pub trait BoxSum: Copy + Default + Send + Sync + AddAssign {}

impl BoxSum for u16 {}

impl BoxSum for u32 {}

impl BoxSum for u64 {}

impl BoxSum for f64 {}

/// A box size `n` as the prefilter divides its sums by it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Divisor {
    /// `1 / n`.
    pub inverse: f64,
    /// `1 / n` in float32 (the uint8 path).
    pub inverse32: f32,
}

impl Divisor {
    /// The divisor of a box of `n >= 1` samples.
    pub fn new(n: usize) -> Self {
        let n = n.max(1) as f64;
        Divisor {
            inverse: 1.0 / n,
            inverse32: (1.0 / n) as f32,
        }
    }
}

/// A pixel component type.
pub trait Sample: Copy + Send + Sync + 'static {
    /// Smallest representable value (as f64).
    const MIN: f64;
    /// Largest representable value (as f64).
    const MAX: f64;
    /// Interpolation arithmetic of pixels with a tap outside the image (and of all pixels
    /// except uint8 ones, whose interior kernel is fixed-point): f32 for uint8, uint16 and
    /// float32 (errors far below one level), f64 for float64. IEEE operations in a fixed
    /// order, never fused: the same on every platform.
    type Acc: Accumulator;
    /// The fractional part of a coordinate, as the kernels use it.
    type Frac: Copy;
    /// Widening conversion.
    fn widen(self) -> Self::Acc;
    /// Narrowing conversion (rounded to nearest and clamped for integers).
    fn narrow(value: Self::Acc) -> Self;
    /// `(floor(v), fraction)` of a coordinate with |v| <= COORDINATE_LIMIT.
    fn split(v: f64) -> (i64, Self::Frac);
    /// The fraction in `Acc` arithmetic (border path).
    fn frac(f: Self::Frac) -> Self::Acc;
    /// Whether [`Self::blend`] is integer arithmetic, exact on equal taps (uint8): pixels
    /// with taps beyond the edge under the replicate border take it too, with the replicated
    /// taps (`Acc` arithmetic otherwise).
    const INTEGER_BLEND: bool = false;
    /// Bilinear blend of the taps top-left, top-right, bottom-left, bottom-right at the
    /// fractional offsets (fx, fy) from the top-left one (fractions up to one whole step).
    fn blend(fx: Self::Frac, fy: Self::Frac, t00: Self, t10: Self, t01: Self, t11: Self) -> Self;
    /// Box sums: u32 for uint8 (exact for boxes up to 2^22 samples), u64 for uint16, f64 for
    /// floats.
    type Sum: BoxSum;
    /// The sample as a sum term.
    fn to_sum(self) -> Self::Sum;
    /// A fill value (already checked against the dtype's range) as a sum term, rounded to the
    /// dtype's precision.
    fn sum_of_fill(value: f64) -> Self::Sum;
    /// The mean `total / n` as a sample (rounded to nearest and clamped for integers).
    fn from_sum(total: Self::Sum, n: &Divisor) -> Self;
    /// The values as bytes when `Self` is `u8` (the type the vector kernel serves), else None.
    #[inline(always)]
    fn bytes(_values: &[Self]) -> Option<&[u8]> {
        None
    }
    /// [`Self::bytes`] of a mutable buffer.
    #[inline(always)]
    fn bytes_mut(_values: &mut [Self]) -> Option<&mut [u8]> {
        None
    }
}

/// The four bilinear weights in tap order (00, 10, 01, 11).
#[inline(always)]
pub(super) fn float_weights<A: Accumulator>(ax: A, ay: A) -> [A; 4] {
    let one = A::ONE;
    [
        (one - ax) * (one - ay),
        ax * (one - ay),
        (one - ax) * ay,
        ax * ay,
    ]
}

/// `sum_k weights[k] * taps[k]`, summed left to right.
#[inline(always)]
fn float_blend<A: Accumulator>(weights: [A; 4], taps: [A; 4]) -> A {
    weights[0] * taps[0] + weights[1] * taps[1] + weights[2] * taps[2] + weights[3] * taps[3]
}

/// `v` clamped to +-COORDINATE_LIMIT; NaN becomes -COORDINATE_LIMIT.
#[inline(always)]
pub(super) fn clamp_coordinate(v: f64) -> f64 {
    let v = if v >= -COORDINATE_LIMIT {
        v
    } else {
        -COORDINATE_LIMIT
    };
    if v <= COORDINATE_LIMIT {
        v
    } else {
        COORDINATE_LIMIT
    }
}

/// `floor` of a value in +-2^62 without a libm call (baseline x86-64 has no rounding
/// instruction).
#[inline(always)]
pub(super) fn floor_i64(value: f64) -> i64 {
    debug_assert!(value.abs() <= (1u64 << 62) as f64);
    // SAFETY: callers pass clamped coordinates (|value| <= 2^51), finite and within i64.
    let truncated: i64 = unsafe { value.to_int_unchecked() };
    if (truncated as f64) > value {
        truncated - 1
    } else {
        truncated
    }
}

/// `(floor, fraction)` in f64, the fraction narrowed to `A`.
#[inline(always)]
fn float_split<A: Accumulator>(v: f64) -> (i64, A) {
    let floor = floor_i64(v);
    (floor, A::from_f64(v - floor as f64))
}

/// Fractional bits of the fixed-point coordinates of the uint8 kernel: coordinates are
/// rounded to multiples of 2^-11 px (error <= 2^-12 px per axis, so a blend is off by at most
/// 255 * 2^-11 < 0.13 grey levels), the horizontal lerps are truncated to 2^-7 levels
/// (< 0.008 more) so that every operand of the vertical lerp fits in 16 bits (as the AVX2
/// kernel needs), and the result is rounded half up.
pub(crate) const WEIGHT_BITS: u32 = 11;
/// Fixed-point 1.
pub(crate) const WEIGHT_ONE: u32 = 1 << WEIGHT_BITS;
/// Right shift of the uint8 kernel's horizontal lerps (255 * 2^11 >> 4 < 2^15).
pub(crate) const HORIZONTAL_SHIFT: u32 = 4;
/// Right shift of the uint8 kernel's final value.
pub(crate) const BLEND_SHIFT: u32 = 2 * WEIGHT_BITS - HORIZONTAL_SHIFT;

/// Round half up (negatives end at 0 anyway); `as` saturates, NaN gives 0.
macro_rules! round_to {
    ($t:ty, $value:expr) => {
        ($value + 0.5) as $t
    };
}

impl Sample for u8 {
    const INTEGER_BLEND: bool = true;
    type Sum = u32;
    #[inline(always)]
    fn to_sum(self) -> u32 {
        self as u32
    }
    fn sum_of_fill(value: f64) -> u32 {
        round_to!(u8, value) as u32
    }
    #[inline(always)]
    fn from_sum(total: u32, n: &Divisor) -> Self {
        // In float32 (eight lanes): boxes of at most 2^22 samples keep total < 2^31, and the
        // mean is off by at most 255 * 2^-23 before rounding (half up).
        let v = (total as i32 as f32 * n.inverse32 + 0.5).min(255.0);
        // SAFETY: 0.5 <= v <= 255 (finite): the plain truncation (which vectorises, unlike
        // the saturating `as`) is in range.
        unsafe { v.to_int_unchecked::<i32>() as u8 }
    }
    const MIN: f64 = 0.0;
    const MAX: f64 = u8::MAX as f64;
    type Acc = f32;
    /// Multiples of 2^-WEIGHT_BITS in 0..WEIGHT_ONE.
    type Frac = u32;
    #[inline(always)]
    fn widen(self) -> f32 {
        self as f32
    }
    #[inline(always)]
    fn narrow(value: f32) -> Self {
        round_to!(u8, value)
    }
    #[inline(always)]
    fn split(v: f64) -> (i64, u32) {
        // Exact scaling by a power of two; |v| * 2^11 + 0.5 <= 2^51 is exact too.
        let q = floor_i64(v * WEIGHT_ONE as f64 + 0.5);
        (q >> WEIGHT_BITS, (q & (WEIGHT_ONE as i64 - 1)) as u32)
    }
    #[inline(always)]
    fn frac(f: u32) -> f32 {
        f as f32 / WEIGHT_ONE as f32
    }
    #[inline(always)]
    fn bytes(values: &[u8]) -> Option<&[u8]> {
        Some(values)
    }
    #[inline(always)]
    fn bytes_mut(values: &mut [u8]) -> Option<&mut [u8]> {
        Some(values)
    }
    #[inline(always)]
    fn blend(wx: u32, wy: u32, t00: u8, t10: u8, t01: u8, t11: u8) -> u8 {
        // Horizontal lerps (< 2^19), truncated to 16 bits, then the vertical lerp (< 2^27),
        // all in integers (exact on every platform), rounded half up.
        let top = (t00 as u32 * (WEIGHT_ONE - wx) + t10 as u32 * wx) >> HORIZONTAL_SHIFT;
        let bottom = (t01 as u32 * (WEIGHT_ONE - wx) + t11 as u32 * wx) >> HORIZONTAL_SHIFT;
        let value = top * (WEIGHT_ONE - wy) + bottom * wy;
        ((value + (1 << (BLEND_SHIFT - 1))) >> BLEND_SHIFT) as u8
    }
}

macro_rules! float_kernel {
    ($t:ty, $acc:ty) => {
        type Frac = $acc;
        #[inline(always)]
        fn split(v: f64) -> (i64, $acc) {
            float_split(v)
        }
        #[inline(always)]
        fn frac(f: $acc) -> $acc {
            f
        }
        #[inline(always)]
        fn blend(fx: $acc, fy: $acc, t00: $t, t10: $t, t01: $t, t11: $t) -> $t {
            let taps = [t00, t10, t01, t11].map(<$t>::widen);
            Self::narrow(float_blend(float_weights(fx, fy), taps))
        }
    };
}

impl Sample for u16 {
    type Sum = u64;
    #[inline(always)]
    fn to_sum(self) -> u64 {
        self as u64
    }
    fn sum_of_fill(value: f64) -> u64 {
        round_to!(u16, value) as u64
    }
    #[inline(always)]
    fn from_sum(total: u64, n: &Divisor) -> Self {
        round_to!(u16, total as f64 * n.inverse)
    }
    const MIN: f64 = 0.0;
    const MAX: f64 = u16::MAX as f64;
    type Acc = f32;
    float_kernel!(u16, f32);
    #[inline(always)]
    fn widen(self) -> f32 {
        self as f32
    }
    #[inline(always)]
    fn narrow(value: f32) -> Self {
        round_to!(u16, value)
    }
}

impl Sample for f32 {
    type Sum = f64;
    #[inline(always)]
    fn to_sum(self) -> f64 {
        self as f64
    }
    fn sum_of_fill(value: f64) -> f64 {
        value as f32 as f64
    }
    #[inline(always)]
    fn from_sum(total: f64, n: &Divisor) -> Self {
        (total * n.inverse) as f32
    }
    const MIN: f64 = f32::MIN as f64;
    const MAX: f64 = f32::MAX as f64;
    type Acc = f32;
    float_kernel!(f32, f32);
    #[inline(always)]
    fn widen(self) -> f32 {
        self
    }
    #[inline(always)]
    fn narrow(value: f32) -> Self {
        value
    }
}

impl Sample for f64 {
    type Sum = f64;
    #[inline(always)]
    fn to_sum(self) -> f64 {
        self
    }
    fn sum_of_fill(value: f64) -> f64 {
        value
    }
    #[inline(always)]
    fn from_sum(total: f64, n: &Divisor) -> Self {
        total * n.inverse
    }
    const MIN: f64 = f64::MIN;
    const MAX: f64 = f64::MAX;
    type Acc = f64;
    float_kernel!(f64, f64);
    #[inline(always)]
    fn widen(self) -> f64 {
        self
    }
    #[inline(always)]
    fn narrow(value: f64) -> Self {
        value
    }
}

/// The tap of a nearest-neighbour sample that [`nearest_taps_sources`] leaves to the border
/// path.
pub(crate) const NO_TAP: i32 = -1;

/// The pixel index `ty * width + tx` of the nearest tap `(floor(sx + 0.5), floor(sy + 0.5))`
/// when it lies inside the `height x width` image, else [`NO_TAP`] (also for NaN). The image
/// must have fewer than `i32::MAX` pixels. Plain arithmetic without branches, so that it
/// vectorises where it is compiled for AVX2.
#[inline(always)]
fn nearest_tap(sx: f64, sy: f64, width: usize, height: usize) -> i32 {
    let (fx, fy) = (sx + 0.5, sy + 0.5);
    let inside = fx >= 0.0 && fx < width as f64 && fy >= 0.0 && fy < height as f64;
    let (fx, fy) = if inside { (fx, fy) } else { (0.0, 0.0) };
    // SAFETY: 0 <= fx < width and 0 <= fy < height (or both 0), within i32; for those the
    // truncation is the floor.
    let (tx, ty) = unsafe { (fx.to_int_unchecked::<i32>(), fy.to_int_unchecked::<i32>()) };
    if inside {
        ty * width as i32 + tx
    } else {
        NO_TAP
    }
}

/// [`nearest_tap`] of explicit sources `(x, y)` into `taps` (as long as `sources`).
#[inline(always)]
pub(crate) fn nearest_taps_sources(
    sources: &[[f64; 2]],
    width: usize,
    height: usize,
    taps: &mut [i32],
) {
    for (t, s) in taps.iter_mut().zip(sources) {
        *t = nearest_tap(s[0], s[1], width, height);
    }
}

/// [`nearest_tap`] of the sources `(x_start + i, y) + row[i]` (in f64, as
/// `DisplacementField::source`) into `taps` (as long as `row`).
#[inline(always)]
pub(crate) fn nearest_taps_displaced(
    row: &[[f32; 2]],
    x_start: usize,
    y: usize,
    width: usize,
    height: usize,
    taps: &mut [i32],
) {
    let yf = y as f64;
    for (i, (t, d)) in taps.iter_mut().zip(row).enumerate() {
        let sx = (x_start + i) as f64 + d[0] as f64;
        *t = nearest_tap(sx, yf + d[1] as f64, width, height);
    }
}
