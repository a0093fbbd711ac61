//! Bilinear backward remapping: `out(p) = in(source(p))`, pixel centres at integers.
//!
//! One sampler serves the elastic field and the affine maps of rotation. Borders follow
//! scipy.ndimage.map_coordinates(order=1): `Constant` = "grid-constant" (taps outside the
//! image read the fill value, so edges blend into it), `Replicate` = "nearest" (clamp),
//! `Reflect` = "mirror" (cv2 BORDER_REFLECT_101). Integer outputs are rounded to nearest
//! and clamped to the dtype's range.
//!
//! Rows are processed in chunks: the chunk's source coordinates first, then the taps. A pixel
//! whose four taps lie inside the image takes the interior kernel (`Sample::blend`; integer
//! fixed-point for uint8), any other pixel the border path: for uint8 under the replicate
//! border the same integer blend of the replicated taps (the AVX2 kernel clamps the
//! coordinate to the image instead, with the same result), else float arithmetic.
//!
//! Modules: `pixel` (border modes, sample types, their arithmetic, the uint8 fixed-point
//! format) and `avx2` (the uint8 three-channel interior and border kernels, eight pixels per
//! step, and the nearest taps); this file drives them row by row. Imports run one way:
//! mod -> avx2 -> pixel.

#[cfg(target_arch = "x86_64")]
mod avx2;
mod pixel;

pub(crate) use pixel::border_index;
pub use pixel::{Accumulator, Border, BoxSum, Divisor, Sample};

use pixel::{clamp_coordinate, float_weights, DISPLACED_EXTENT};

use crate::error::{compact, try_filled, Error, Result};
use crate::field::{DisplacementField, ImpulseField};
use crate::parallel::Executor;

/// Output pixels per chunk of a row (an affine map's source coordinates live on the stack).
pub(crate) const CHUNK: usize = 256;
/// Runs of at most this many pixels (the box searches' runs) take a short stack buffer in
/// [`with_run_buffer`].
pub(crate) const SHORT_RUN: usize = 64;
/// Estimated single-thread time (ns) per output value (pixel x channel) of the AVX2 kernel
/// and of the portable one (for [`Executor::for_each_row`]'s choice of serial or parallel).
const VECTOR_NS_PER_VALUE: f64 = 1.0;
const PORTABLE_NS_PER_VALUE: f64 = 4.0;

/// The source coordinates of a run of output pixels of one row, as a vector kernel reads them.
#[derive(Debug, Clone, Copy)]
pub enum Coordinates<'a> {
    /// `(x, y)` per pixel.
    Sources(&'a [[f64; 2]]),
    /// Pixels `(x_start + i, y)` displaced by `row[i]`, in a field of at most
    /// [`DISPLACED_EXTENT`] rows and columns.
    Displaced {
        row: &'a [[f32; 2]],
        x_start: usize,
        y: usize,
    },
}

impl Coordinates<'_> {
    /// Source `(x, y)` of pixel `i` of the run (the bits of [`SourceMap::source`]).
    #[inline(always)]
    pub fn at(&self, i: usize) -> [f64; 2] {
        match *self {
            Coordinates::Sources(sources) => sources[i],
            Coordinates::Displaced { row, x_start, y } => {
                let d = row[i];
                [(x_start + i) as f64 + d[0] as f64, y as f64 + d[1] as f64]
            }
        }
    }
}

/// Whether the AVX2 kernel can serve an image of this size on this CPU (it needs two rows and
/// columns and i32 byte offsets).
fn vector_kernel_fits(height: usize, width: usize, len: usize) -> bool {
    #[cfg(target_arch = "x86_64")]
    if height >= 2 && width >= 2 && len < i32::MAX as usize {
        return avx2::available();
    }
    let _ = (height, width, len);
    false
}

/// The AVX2 kernel on the leading whole groups of `coordinates` where it serves the image
/// (uint8, three channels, see [`Image`]): writes their pixels into `out` except those with a
/// tap outside the image, whose indices it lists in `border` for the border path; returns
/// (pixels covered, border pixels listed). Elsewhere it covers none.
#[inline(always)]
fn vector_groups<T: Sample, const C: usize>(
    image: &Image<'_, T>,
    coordinates: Coordinates<'_>,
    out: &mut [T],
    border: &mut [u16],
    replicate: bool,
) -> (usize, usize) {
    #[cfg(target_arch = "x86_64")]
    if C == 3 && image.vector {
        if let (Some(data), Some(out)) = (T::bytes(image.data), T::bytes_mut(out)) {
            let (height, width) = (image.height, image.width);
            // SAFETY: `image.vector` was set only after checking AVX2 and the kernel's size
            // conditions (Image::new); the row loop passes runs of at most CHUNK pixels, C
            // values per pixel in `out` and CHUNK border slots.
            return unsafe {
                match coordinates {
                    Coordinates::Sources(sources) => {
                        avx2::source_groups(data, height, width, sources, out, border, replicate)
                    }
                    Coordinates::Displaced { row, x_start, y } => avx2::displaced_groups(
                        data, height, width, row, x_start, y, out, border, replicate,
                    ),
                }
            };
        }
    }
    let _ = (image, coordinates, out, border, replicate);
    (0, 0)
}

/// The border path of the AVX2 kernel's image (uint8, three channels; constant and reflect
/// borders: replicate ones take the integer blend) on the `listed` pixels of a run, eight at
/// a time (`avx2::border_pixels`: the taps, fractions and arithmetic of
/// `Sampler::sample_border`; a last partial group is padded with its last pixel); returns how
/// many of `listed` it wrote (all of them, 0 elsewhere).
#[inline(always)]
fn vector_border<T: Sample, const C: usize>(
    sampler: &Sampler<'_, T>,
    coordinates: Coordinates<'_>,
    listed: &[u16],
    out: &mut [T],
) -> usize {
    #[cfg(target_arch = "x86_64")]
    if C == 3 && sampler.image.vector && sampler.border != Border::Replicate {
        if let (Some(data), Some(out)) = (T::bytes(sampler.image.data), T::bytes_mut(out)) {
            use avx2::LANES;
            let (width, height) = (sampler.image.width, sampler.image.height);
            let fill = [0, 1, 2].map(|c| sampler.fill[c].to_f64() as f32);
            for group in listed.chunks(LANES) {
                let (mut xs, mut ys) = ([0.0; LANES], [0.0; LANES]);
                for lane in 0..LANES {
                    let i = usize::from(group[lane.min(group.len() - 1)]);
                    [xs[lane], ys[lane]] = coordinates.at(i);
                }
                let mut pixels = [[0u8; 3]; LANES];
                // SAFETY: `vector` was set only where the CPU has AVX2 and the image has
                // fewer than i32::MAX bytes and at least 2 x 2 pixels (Image::new).
                unsafe {
                    avx2::border_pixels(
                        data,
                        height,
                        width,
                        &xs,
                        &ys,
                        sampler.border,
                        fill,
                        &mut pixels,
                    )
                };
                for (&i, pixel) in group.iter().zip(pixels) {
                    let i = usize::from(i);
                    out[3 * i..3 * i + 3].copy_from_slice(&pixel);
                }
            }
            return listed.len();
        }
    }
    let _ = (sampler, coordinates, listed, out);
    0
}

/// A borrowed row-major `height x width x channels` image.
#[derive(Debug, Clone, Copy)]
pub struct Image<'a, T> {
    data: &'a [T],
    height: usize,
    width: usize,
    channels: usize,
    /// The AVX2 kernel may run: it exists for this sample type and channel count, the CPU
    /// has it and the image meets its size conditions.
    vector: bool,
}

impl<'a, T: Sample> Image<'a, T> {
    /// Checks the buffer length against the shape.
    pub fn new(data: &'a [T], height: usize, width: usize, channels: usize) -> Result<Self> {
        if height == 0 || width == 0 || channels == 0 {
            return Err(Error::invalid(
                "image",
                format!("must not be empty, got shape {height} x {width} x {channels}"),
            ));
        }
        let expected = height
            .checked_mul(width)
            .and_then(|n| n.checked_mul(channels));
        if expected != Some(data.len()) {
            return Err(Error::invalid(
                "image",
                format!(
                    "buffer of {} values does not match {height} x {width} x {channels}",
                    data.len()
                ),
            ));
        }
        Ok(Image {
            data,
            height,
            width,
            channels,
            vector: T::bytes(data).is_some()
                && channels == 3
                && vector_kernel_fits(height, width, data.len()),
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
    /// Channels.
    pub fn channels(&self) -> usize {
        self.channels
    }
    /// The values, row-major.
    pub fn data(&self) -> &'a [T] {
        self.data
    }
}

/// Checks a fill value (one number, or one per channel) against the image and the dtype and
/// expands it to one value per channel.
pub fn expand_fill<T: Sample>(fill: &[f64], channels: usize) -> Result<Vec<f64>> {
    let values = match fill.len() {
        1 => vec![fill[0]; channels],
        n if n == channels => fill.to_vec(),
        n => {
            return Err(Error::invalid(
                "fill",
                format!("needs 1 or {channels} values (one per channel), got {n}"),
            ))
        }
    };
    if let Some(bad) = values
        .iter()
        .find(|v| !v.is_finite() || **v < T::MIN || **v > T::MAX)
    {
        return Err(Error::invalid(
            "fill",
            format!(
                "must be finite and within [{}, {}] for this dtype, got {}",
                compact(T::MIN),
                compact(T::MAX),
                compact(*bad)
            ),
        ));
    }
    Ok(values)
}

/// Maps output pixels to their source coordinates.
pub trait SourceMap: Sync {
    /// Source `(x, y)` of output pixel `(x, y)`.
    fn source(&self, x: usize, y: usize) -> [f64; 2];
    /// `kernel` applied to the coordinates of the output pixels `(x_start + i, y)`,
    /// `i in 0..n` (n <= CHUNK).
    fn with_coordinates<R>(
        &self,
        x_start: usize,
        y: usize,
        n: usize,
        kernel: impl FnOnce(Coordinates<'_>) -> R,
    ) -> R {
        with_sources(self, x_start, y, n, kernel)
    }
}

/// `f` on `n <= CHUNK` zeroed values on the stack: a [`SHORT_RUN`] buffer for short runs
/// (zeroing a whole chunk's buffer, 4 KiB of sources, costs more than a short run's work).
#[inline(always)]
pub(crate) fn with_run_buffer<T: Copy + Default, R>(n: usize, f: impl FnOnce(&mut [T]) -> R) -> R {
    if n <= SHORT_RUN {
        f(&mut [T::default(); SHORT_RUN][..n])
    } else {
        f(&mut [T::default(); CHUNK][..n])
    }
}

/// [`SourceMap::with_coordinates`] through explicit sources (computed on the stack).
fn with_sources<M: SourceMap + ?Sized, R>(
    map: &M,
    x_start: usize,
    y: usize,
    n: usize,
    kernel: impl FnOnce(Coordinates<'_>) -> R,
) -> R {
    with_run_buffer(n, |sources: &mut [[f64; 2]]| {
        for (i, s) in sources.iter_mut().enumerate() {
            *s = map.source(x_start + i, y);
        }
        kernel(Coordinates::Sources(sources))
    })
}

/// `p + d(p)` for a displacement field.
pub struct ElasticMap<'a>(pub &'a DisplacementField);

impl SourceMap for ElasticMap<'_> {
    #[inline]
    fn source(&self, x: usize, y: usize) -> [f64; 2] {
        self.0.source(x, y)
    }
    #[inline]
    fn with_coordinates<R>(
        &self,
        x_start: usize,
        y: usize,
        n: usize,
        kernel: impl FnOnce(Coordinates<'_>) -> R,
    ) -> R {
        let field = self.0;
        if field.height() > DISPLACED_EXTENT || field.width() > DISPLACED_EXTENT {
            return with_sources(self, x_start, y, n, kernel);
        }
        let start = y * field.width() + x_start;
        let row = &field.displacements()[start..start + n];
        kernel(Coordinates::Displaced { row, x_start, y })
    }
}

/// `p + d(p)` for the field of impulses, evaluated a run at a time on the stack (no full-size
/// field buffer): the same coordinates, bit for bit, as [`ElasticMap`] of the dense field.
pub struct ImpulseMap<'a>(pub &'a ImpulseField);

impl SourceMap for ImpulseMap<'_> {
    #[inline]
    fn source(&self, x: usize, y: usize) -> [f64; 2] {
        let mut d = [[0.0f32; 2]];
        self.0.evaluate_span(&self.0.row_weights(y), x, &mut d);
        [x as f64 + d[0][0] as f64, y as f64 + d[0][1] as f64]
    }
    #[inline]
    fn with_coordinates<R>(
        &self,
        x_start: usize,
        y: usize,
        n: usize,
        kernel: impl FnOnce(Coordinates<'_>) -> R,
    ) -> R {
        let field = self.0;
        with_run_buffer(n, |row: &mut [[f32; 2]]| {
            field.evaluate_span(&field.row_weights(y), x_start, row);
            let displaced = Coordinates::Displaced { row, x_start, y };
            if field.height() > DISPLACED_EXTENT || field.width() > DISPLACED_EXTENT {
                return with_run_buffer(n, |sources: &mut [[f64; 2]]| {
                    for (i, s) in sources.iter_mut().enumerate() {
                        *s = displaced.at(i);
                    }
                    kernel(Coordinates::Sources(sources))
                });
            }
            kernel(displaced)
        })
    }
}

/// Explicit sources per output pixel, row-major, `width` per row (a source map computed
/// beforehand; runs are handed to the kernels as slices of it).
pub struct TableMap<'a> {
    /// Output columns.
    pub width: usize,
    /// `(x, y)` per output pixel.
    pub sources: &'a [[f64; 2]],
}

impl SourceMap for TableMap<'_> {
    #[inline]
    fn source(&self, x: usize, y: usize) -> [f64; 2] {
        self.sources[y * self.width + x]
    }
    #[inline]
    fn with_coordinates<R>(
        &self,
        x_start: usize,
        y: usize,
        n: usize,
        kernel: impl FnOnce(Coordinates<'_>) -> R,
    ) -> R {
        let start = y * self.width + x_start;
        kernel(Coordinates::Sources(&self.sources[start..start + n]))
    }
}

/// `A (x, y, 1)` for a 2 x 3 affine matrix (row-major).
pub struct AffineMap(pub [f64; 6]);

impl SourceMap for AffineMap {
    #[inline]
    fn source(&self, x: usize, y: usize) -> [f64; 2] {
        let m = &self.0;
        let (x, y) = (x as i64 as f64, y as i64 as f64);
        [m[0] * x + m[1] * y + m[2], m[3] * x + m[4] * y + m[5]]
    }
}

#[derive(Clone, Copy)]
struct Sampler<'a, T: Sample> {
    image: Image<'a, T>,
    border: Border,
    fill: &'a [T::Acc],
}

impl<T: Sample> Sampler<'_, T> {
    /// Writes the bilinear sample at (x, y) into `out` (one value per channel; `C` is the
    /// channel count, or 0 for "read it from the image").
    #[inline(always)]
    fn sample<const C: usize>(&self, x: f64, y: f64, out: &mut [T]) {
        let channels = if C == 0 { self.image.channels } else { C };
        let out = &mut out[..channels];
        let (x0, fx) = T::split(clamp_coordinate(x));
        let (y0, fy) = T::split(clamp_coordinate(y));
        let width = self.image.width;
        // One unsigned compare per axis also rejects negative taps.
        if (x0 as u64) < (width - 1) as u64 && (y0 as u64) < (self.image.height - 1) as u64 {
            let i00 = (y0 as usize * width + x0 as usize) * channels;
            let top = &self.image.data[i00..i00 + 2 * channels];
            let bottom = &self.image.data[i00 + width * channels..][..2 * channels];
            for (c, out) in out.iter_mut().enumerate() {
                let (t00, t10) = (top[c], top[channels + c]);
                *out = T::blend(fx, fy, t00, t10, bottom[c], bottom[channels + c]);
            }
            return;
        }
        self.sample_border::<C>(x0, y0, fx, fy, out);
    }

    /// The border path of [`Self::sample`]: taps outside the image follow the border mode.
    /// Under the replicate border every tap exists, and a sample type with an integer blend
    /// (uint8) takes that blend of the replicated taps (the same as the blend at the
    /// coordinate clamped to the image: equal taps blend exactly); all others blend in
    /// `Acc` arithmetic with the fill where a tap reads it.
    #[inline(never)]
    fn sample_border<const C: usize>(
        &self,
        x0: i64,
        y0: i64,
        fx: T::Frac,
        fy: T::Frac,
        out: &mut [T],
    ) {
        let channels = if C == 0 { self.image.channels } else { C };
        let (width, height) = (self.image.width, self.image.height);
        let data = self.image.data;
        let xs = [
            border_index(x0, width, self.border),
            border_index(x0 + 1, width, self.border),
        ];
        let ys = [
            border_index(y0, height, self.border),
            border_index(y0 + 1, height, self.border),
        ];
        // The first value of each tap (top-left, top-right, bottom-left, bottom-right), None
        // where it reads the fill.
        let tap = |ty: Option<usize>, tx: Option<usize>| Some((ty? * width + tx?) * channels);
        let taps = [
            tap(ys[0], xs[0]),
            tap(ys[0], xs[1]),
            tap(ys[1], xs[0]),
            tap(ys[1], xs[1]),
        ];
        if T::INTEGER_BLEND && self.border == Border::Replicate {
            let [t00, t10, t01, t11] = taps.map(|t| t.expect("replicated taps exist"));
            for (c, out) in out[..channels].iter_mut().enumerate() {
                *out = T::blend(
                    fx,
                    fy,
                    data[t00 + c],
                    data[t10 + c],
                    data[t01 + c],
                    data[t11 + c],
                );
            }
            return;
        }
        let weights = float_weights(T::frac(fx), T::frac(fy));
        if C > 0 {
            // Tap by tap across the channels (the same sums as below, in the same order per
            // channel), which the compiler vectorises.
            let mut v = [T::Acc::ZERO; C];
            for (weight, tap) in weights.iter().zip(&taps) {
                let mut values = [T::Acc::ZERO; C];
                match tap {
                    Some(start) => {
                        for (value, sample) in values.iter_mut().zip(&data[*start..][..C]) {
                            *value = sample.widen();
                        }
                    }
                    None => values.copy_from_slice(&self.fill[..C]),
                }
                for (v, value) in v.iter_mut().zip(values) {
                    *v = *v + *weight * value;
                }
            }
            for (out, v) in out[..C].iter_mut().zip(v) {
                *out = T::narrow(v);
            }
            return;
        }
        for (c, out) in out[..channels].iter_mut().enumerate() {
            let mut v = T::Acc::ZERO;
            for (weight, tap) in weights.iter().zip(&taps) {
                let value = match tap {
                    Some(start) => data[start + c].widen(),
                    None => self.fill[c],
                };
                v = v + *weight * value;
            }
            *out = T::narrow(v);
        }
    }
}

/// Remaps `image` onto an `out_height x out_width` canvas: output pixel p reads
/// `image(source(p))` (see [`SourceMap`]). `fill` is one value or one per channel (constant border).
pub fn remap<T: Sample, M: SourceMap>(
    image: Image<'_, T>,
    out_height: usize,
    out_width: usize,
    map: &M,
    border: Border,
    fill: &[f64],
    executor: &Executor,
) -> Result<Vec<T>> {
    crate::field::check_size(out_height, out_width)?;
    let channels = image.channels;
    let fill: Vec<T::Acc> = expand_fill::<T>(fill, channels)?
        .into_iter()
        .map(T::Acc::from_f64)
        .collect();
    let len = out_height
        .checked_mul(out_width)
        .and_then(|n| n.checked_mul(channels))
        .ok_or_else(|| Error::invalid("image", "output too large"))?;
    let zero = T::narrow(T::Acc::ZERO);
    let mut out = try_filled(len, zero, "output image")?;
    let sampler = Sampler {
        image,
        border,
        fill: &fill,
    };
    fn run<T: Sample, M: SourceMap, const C: usize>(
        sampler: &Sampler<'_, T>,
        out: &mut [T],
        out_width: usize,
        map: &M,
        executor: &Executor,
    ) {
        let channels = if C == 0 { sampler.image.channels } else { C };
        let per_value = if sampler.image.vector {
            VECTOR_NS_PER_VALUE
        } else {
            PORTABLE_NS_PER_VALUE
        };
        let work_ns = out.len() as f64 * per_value;
        executor.for_each_row(out, out_width * channels, work_ns, |y, row| {
            // A local copy keeps the image's pointer and sizes in registers.
            let sampler = *sampler;
            let replicate = sampler.border == Border::Replicate;
            let mut border = [0u16; CHUNK];
            for (k, pixels) in row.chunks_mut(CHUNK * channels).enumerate() {
                let (x_start, n) = (k * CHUNK, pixels.len() / channels);
                // The chunk's coordinates serve the vector kernel and then the pixels it
                // leaves (border taps, the tail, or all of them without it).
                map.with_coordinates(x_start, y, n, |coordinates| {
                    let (done, listed) = if sampler.image.vector {
                        vector_groups::<T, C>(
                            &sampler.image,
                            coordinates,
                            pixels,
                            &mut border,
                            replicate,
                        )
                    } else {
                        (0, 0)
                    };
                    let listed = &border[..listed];
                    let blended = vector_border::<T, C>(&sampler, coordinates, listed, pixels);
                    let listed = listed[blended..].iter().map(|&i| usize::from(i));
                    for i in listed.chain(done..n) {
                        let [sx, sy] = coordinates.at(i);
                        sampler.sample::<C>(sx, sy, &mut pixels[i * channels..]);
                    }
                });
            }
        });
    }
    match channels {
        1 => run::<T, M, 1>(&sampler, &mut out, out_width, map, executor),
        3 => run::<T, M, 3>(&sampler, &mut out, out_width, map, executor),
        4 => run::<T, M, 4>(&sampler, &mut out, out_width, map, executor),
        _ => run::<T, M, 0>(&sampler, &mut out, out_width, map, executor),
    }
    Ok(out)
}

/// How a source coordinate between pixel centres is read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Interpolation {
    /// The bilinear blend of the four surrounding pixels ([`remap`]).
    Bilinear,
    /// The nearest pixel, `floor(x + 0.5)` per axis ([`remap_nearest`]): the output holds only
    /// input values (and the fill), as label maps and masks need.
    Nearest,
}

impl Interpolation {
    /// Parses "bilinear" or "nearest".
    pub fn parse(name: &str) -> Result<Self> {
        match name {
            "bilinear" => Ok(Interpolation::Bilinear),
            "nearest" => Ok(Interpolation::Nearest),
            other => Err(Error::invalid(
                "interpolation",
                format!("must be one of 'bilinear', 'nearest', got {other:?}"),
            )),
        }
    }
}

/// Estimated single-thread time (ns) per output value of [`remap_nearest`].
const NEAREST_NS_PER_VALUE: f64 = 2.0;

/// [`remap`] with nearest-neighbour sampling: output pixel p copies the pixel nearest to
/// `source(p)` (`floor(x + 0.5)`, `floor(y + 0.5)`); outside the image the border mode picks
/// the pixel (`Constant`: the fill value, with no blending).
pub fn remap_nearest<T: Sample, M: SourceMap>(
    image: Image<'_, T>,
    out_height: usize,
    out_width: usize,
    map: &M,
    border: Border,
    fill: &[f64],
    executor: &Executor,
) -> Result<Vec<T>> {
    crate::field::check_size(out_height, out_width)?;
    let channels = image.channels;
    let fill: Vec<T> = expand_fill::<T>(fill, channels)?
        .into_iter()
        .map(|v| T::narrow(T::Acc::from_f64(v)))
        .collect();
    let len = out_height
        .checked_mul(out_width)
        .and_then(|n| n.checked_mul(channels))
        .ok_or_else(|| Error::invalid("image", "output too large"))?;
    let mut out = try_filled(len, fill[0], "output image")?;
    let vector = vector_taps_available();
    let (o, w, f, e) = (&mut out, out_width, &fill[..], executor);
    match channels {
        1 => nearest_rows::<T, M, 1>(image, o, w, map, border, f, vector, e),
        3 => nearest_rows::<T, M, 3>(image, o, w, map, border, f, vector, e),
        4 => nearest_rows::<T, M, 4>(image, o, w, map, border, f, vector, e),
        _ => nearest_rows::<T, M, 0>(image, o, w, map, border, f, vector, e),
    }
    Ok(out)
}

/// `pixel[..] = source[..pixel.len()]`, with a length known at compile time for `C > 0`
/// (`C` channels, or 0 for "as long as `pixel`").
#[inline(always)]
fn copy_pixel<T: Copy, const C: usize>(pixel: &mut [T], source: &[T]) {
    if C == 0 {
        pixel.copy_from_slice(&source[..pixel.len()]);
    } else {
        pixel[..C].copy_from_slice(&source[..C]);
    }
}

/// Whether the AVX2 build of the nearest-tap arithmetic may run (this CPU has it).
fn vector_taps_available() -> bool {
    #[cfg(target_arch = "x86_64")]
    return avx2::available();
    #[cfg(not(target_arch = "x86_64"))]
    false
}

/// The interior taps of a run of nearest-neighbour samples (`pixel::nearest_taps_sources`),
/// with the AVX2 build of the same arithmetic when `vector`.
fn nearest_taps(
    coordinates: Coordinates<'_>,
    width: usize,
    height: usize,
    taps: &mut [i32],
    vector: bool,
) {
    #[cfg(target_arch = "x86_64")]
    if vector {
        // SAFETY: `vector` is set only where the CPU has AVX2 (vector_taps_available).
        unsafe {
            match coordinates {
                Coordinates::Sources(sources) => {
                    avx2::nearest_taps_sources(sources, width, height, taps)
                }
                Coordinates::Displaced { row, x_start, y } => {
                    avx2::nearest_taps_displaced(row, x_start, y, width, height, taps)
                }
            }
        }
        return;
    }
    let _ = vector;
    match coordinates {
        Coordinates::Sources(sources) => pixel::nearest_taps_sources(sources, width, height, taps),
        Coordinates::Displaced { row, x_start, y } => {
            pixel::nearest_taps_displaced(row, x_start, y, width, height, taps)
        }
    }
}

/// The rows of [`remap_nearest`], a chunk of coordinates at a time (`C` channels, or 0 for
/// "read it from the image"): the interior taps of the chunk first ([`nearest_taps`], AVX2
/// when `vector`), then the copies, with the border mode for the taps outside.
#[allow(clippy::too_many_arguments)]
fn nearest_rows<T: Sample, M: SourceMap, const C: usize>(
    image: Image<'_, T>,
    out: &mut [T],
    out_width: usize,
    map: &M,
    border: Border,
    fill: &[T],
    vector: bool,
    executor: &Executor,
) {
    let channels = if C == 0 { image.channels } else { C };
    let (width, height) = (image.width, image.height);
    // Pixel indices of the taps are i32.
    let indexed = height * width < i32::MAX as usize;
    let nearest = |v: f64| pixel::floor_i64(clamp_coordinate(v) + 0.5);
    let work_ns = out.len() as f64 * NEAREST_NS_PER_VALUE;
    executor.for_each_row(out, out_width * channels, work_ns, |y, row| {
        let data = image.data;
        let mut taps = [pixel::NO_TAP; CHUNK];
        for (k, pixels) in row.chunks_mut(CHUNK * channels).enumerate() {
            let n = pixels.len() / channels;
            let taps = &mut taps[..n];
            map.with_coordinates(k * CHUNK, y, n, |coordinates| {
                if indexed {
                    nearest_taps(coordinates, width, height, taps, vector);
                }
                for (i, &tap) in taps.iter().enumerate() {
                    let pixel = &mut pixels[i * channels..(i + 1) * channels];
                    if tap >= 0 {
                        // `tap` is a pixel index of the image (nearest_tap).
                        copy_pixel::<T, C>(pixel, &data[tap as usize * channels..]);
                        continue;
                    }
                    let [sx, sy] = coordinates.at(i);
                    let tap = border_index(nearest(sx), width, border).zip(border_index(
                        nearest(sy),
                        height,
                        border,
                    ));
                    let source = match tap {
                        Some((tx, ty)) => &data[(ty * width + tx) * channels..],
                        None => fill,
                    };
                    copy_pixel::<T, C>(pixel, source);
                }
            });
        }
    });
}

/// The error of an image whose shape is not its field's `height` x `width`.
fn check_field_shape<T>(image: &Image<'_, T>, height: usize, width: usize) -> Result<()> {
    if image.height != height || image.width != width {
        return Err(Error::invalid(
            "image",
            format!(
                "shape {} x {} does not match the field's {height} x {width}",
                image.height, image.width
            ),
        ));
    }
    Ok(())
}

/// Warps `image` (same size as the field) through the field: `out(p) = in(p + d(p))`.
pub fn warp_image<T: Sample>(
    image: Image<'_, T>,
    field: &DisplacementField,
    border: Border,
    fill: &[f64],
    executor: &Executor,
) -> Result<Vec<T>> {
    check_field_shape(&image, field.height(), field.width())?;
    remap(
        image,
        field.height(),
        field.width(),
        &ElasticMap(field),
        border,
        fill,
        executor,
    )
}

/// [`warp_image`] through the field of impulses without its dense buffer ([`ImpulseMap`]):
/// the same bits as `warp_image(image, &field.evaluate(..)?, ..)` for a field that
/// [`ImpulseField::certainly_finite`] (any other one may overflow float32, which the dense
/// evaluation reports and this does not).
pub fn warp_image_impulses<T: Sample>(
    image: Image<'_, T>,
    field: &ImpulseField,
    border: Border,
    fill: &[f64],
    executor: &Executor,
) -> Result<Vec<T>> {
    check_field_shape(&image, field.height(), field.width())?;
    remap(
        image,
        field.height(),
        field.width(),
        &ImpulseMap(field),
        border,
        fill,
        executor,
    )
}

#[cfg(test)]
mod tests {
    use super::pixel::{floor_i64, COORDINATE_LIMIT, DISPLACED_SHIFT_LIMIT, WEIGHT_ONE};
    use super::*;

    #[test]
    fn zero_field_is_identity_for_all_dtypes() {
        let (h, w, c) = (5, 7, 3);
        let data: Vec<u8> = (0..h * w * c).map(|i| (i * 37 % 256) as u8).collect();
        let field = DisplacementField::uniform(h, w, 0.0, 0.0);
        for border in [Border::Constant, Border::Replicate, Border::Reflect] {
            let img = Image::new(&data, h, w, c).unwrap();
            let out = warp_image(img, &field, border, &[0.0], &Executor::Serial).unwrap();
            assert_eq!(out, data);
        }
        let floats: Vec<f32> = data.iter().map(|&v| v as f32 * 0.37).collect();
        let img = Image::new(&floats, h, w, c).unwrap();
        let out = warp_image(img, &field, Border::Constant, &[0.0], &Executor::Serial).unwrap();
        assert_eq!(out, floats);
        let wide: Vec<u16> = data.iter().map(|&v| v as u16 * 250).collect();
        let img = Image::new(&wide, h, w, c).unwrap();
        let out = warp_image(img, &field, Border::Reflect, &[0.0], &Executor::Serial).unwrap();
        assert_eq!(out, wide);
    }

    #[test]
    fn integer_shift_is_exact() {
        let (h, w) = (6, 9);
        let data: Vec<u16> = (0..h * w).map(|i| (i * 1000) as u16).collect();
        let field = DisplacementField::uniform(h, w, 2.0, -1.0);
        let img = Image::new(&data, h, w, 1).unwrap();
        let out = warp_image(img, &field, Border::Constant, &[7.0], &Executor::Serial).unwrap();
        for y in 0..h {
            for x in 0..w {
                let (sx, sy) = (x as i64 + 2, y as i64 - 1);
                let expected = if sx < w as i64 && sy >= 0 {
                    data[sy as usize * w + sx as usize]
                } else {
                    7
                };
                assert_eq!(out[y * w + x], expected, "pixel ({x}, {y})");
            }
        }
    }

    #[test]
    fn borders_on_a_hand_checked_row() {
        // One row [10, 20, 30]; sample at x = -1.5, -0.5, 2.5, 3.5 (y = 0).
        let data = [10.0f64, 20.0, 30.0];
        let img = Image::new(&data, 1, 3, 1).unwrap();
        let cases = [
            (Border::Constant, [0.0, 5.0, 15.0, 0.0]),
            (Border::Replicate, [10.0, 10.0, 30.0, 30.0]),
            // mirror: -1.5 -> 1.5 (25), -0.5 -> 0.5 (15), 2.5 -> 1.5 (25), 3.5 -> 0.5 (15)
            (Border::Reflect, [25.0, 15.0, 25.0, 15.0]),
        ];
        for (border, expected) in cases {
            let xs = [-1.5, -0.5, 2.5, 3.5];
            let sampler = Sampler::<f64> {
                image: img,
                border,
                fill: &[0.0],
            };
            for (x, e) in xs.iter().zip(expected) {
                let mut out = [0.0f64];
                sampler.sample::<1>(*x, 0.0, &mut out);
                assert!((out[0] - e).abs() < 1e-12, "{border:?} at {x}: {}", out[0]);
            }
        }
    }

    #[test]
    fn far_and_nan_coordinates_clamp_to_their_own_side() {
        // A 2 x 3 image; with the replicate border a source far beyond an edge reads that
        // edge, on each side and axis (|v| > COORDINATE_LIMIT clamps to the limit of its
        // sign), and NaN reads like -infinity (the first row or column).
        let data = [10.0f64, 20.0, 30.0, 40.0, 50.0, 60.0];
        let img = Image::new(&data, 2, 3, 1).unwrap();
        let sampler = Sampler::<f64> {
            image: img,
            border: Border::Replicate,
            fill: &[0.0],
        };
        let far = 4.0 * COORDINATE_LIMIT;
        for (x, y, expected) in [
            (-1e300, 0.0, 10.0),
            (-far, 1.0, 40.0),
            (far, 0.0, 30.0),
            (1.0, -1e300, 20.0),
            (1.0, far, 50.0),
            (f64::NAN, 1.0, 40.0),
            (2.0, f64::NAN, 30.0),
        ] {
            let mut out = [0.0f64];
            sampler.sample::<1>(x, y, &mut out);
            assert_eq!(out[0], expected, "replicate at ({x:e}, {y:e})");
        }
    }

    #[test]
    fn floor_matches_std() {
        for v in [
            -2.5,
            -2.0,
            -1e-300,
            0.0,
            0.3,
            1.0,
            7.999,
            -COORDINATE_LIMIT,
            1e12 + 0.5,
        ] {
            assert_eq!(floor_i64(v), v.floor() as i64, "{v}");
        }
    }

    #[test]
    fn integer_outputs_round_to_nearest() {
        let data = [0u8, 255, 1, 2];
        let img = Image::new(&data, 1, 4, 1).unwrap();
        let field = DisplacementField::uniform(1, 4, 0.5, 0.0);
        let out = warp_image(img, &field, Border::Replicate, &[0.0], &Executor::Serial).unwrap();
        assert_eq!(out, vec![128, 128, 2, 2]);
    }

    /// Bilinear value at (x, y) in f64 with a constant-0 border (taps outside read 0).
    fn exact_bilinear<T: Sample>(
        data: &[T],
        h: usize,
        w: usize,
        c: usize,
        x: f64,
        y: f64,
        k: usize,
    ) -> f64 {
        let (x0, y0) = (x.floor(), y.floor());
        let (ax, ay) = (x - x0, y - y0);
        let tap = |tx: f64, ty: f64| {
            if tx < 0.0 || ty < 0.0 || tx >= w as f64 || ty >= h as f64 {
                0.0
            } else {
                data[(ty as usize * w + tx as usize) * c + k]
                    .widen()
                    .to_f64()
            }
        };
        (1.0 - ax) * (1.0 - ay) * tap(x0, y0)
            + ax * (1.0 - ay) * tap(x0 + 1.0, y0)
            + (1.0 - ax) * ay * tap(x0, y0 + 1.0)
            + ax * ay * tap(x0 + 1.0, y0 + 1.0)
    }

    #[test]
    fn uint8_fixed_point_is_within_rounding_of_exact_bilinear() {
        let (h, w, c) = (60, 70, 3);
        let mut rng = crate::rng::PortableRng::new(5);
        let data: Vec<u8> = (0..h * w * c)
            .map(|_| (rng.next_f64() * 256.0) as u8)
            .collect();
        let imp = crate::rng::sample_impulses(h, w, 4, 80.0, 2).unwrap();
        let field =
            DisplacementField::from_impulses(h, w, &imp, 80.0, 9.0, &Executor::Serial).unwrap();
        let img = Image::new(&data, h, w, c).unwrap();
        let out = warp_image(img, &field, Border::Constant, &[0.0], &Executor::Serial).unwrap();
        let mut worst = 0.0f64;
        for y in 0..h {
            for x in 0..w {
                let [sx, sy] = field.source(x, y);
                for k in 0..c {
                    let exact = exact_bilinear(&data, h, w, c, sx, sy, k);
                    worst = worst.max((out[(y * w + x) * c + k] as f64 - exact).abs());
                }
            }
        }
        // Rounding (0.5) plus the fixed-point error (< 0.13).
        assert!(worst < 0.63, "worst deviation {worst}");
    }

    #[test]
    fn vector_kernel_is_bit_identical_to_the_portable_one() {
        let (h, w, c) = (37, 53, 3);
        let mut rng = crate::rng::PortableRng::new(17);
        let data: Vec<u8> = (0..h * w * c)
            .map(|_| (rng.next_f64() * 256.0) as u8)
            .collect();
        // Mostly interior sources (long vector runs), some outside (scattered, and whole
        // rows), some on exact grid and half-step positions, a few extreme or NaN.
        let (out_h, out_w) = (41, 67);
        let table: Vec<[f64; 2]> = (0..out_h * out_w)
            .map(|i| {
                let u = rng.next_f64();
                let (x, y) = (rng.next_f64(), rng.next_f64());
                match i % 29 {
                    // Whole rows outside: groups with no interior pixel at all.
                    _ if (i / out_w) % 9 == 4 => [-3.0 - x * 10.0, y * (h - 1) as f64],
                    0 => [f64::NAN, y],
                    1 => [1e300, -1e300],
                    2 => [(x * w as f64).floor(), (y * h as f64).floor() + 0.5],
                    _ if u < 0.1 => [x * (w as f64 + 8.0) - 4.0, y * (h as f64 + 8.0) - 4.0],
                    _ => [x * (w - 1) as f64, y * (h - 1) as f64],
                }
            })
            .collect();
        let map = TableMap {
            width: out_w,
            sources: &table,
        };
        let mut image = Image::new(&data, h, w, c).unwrap();
        for border in [Border::Constant, Border::Replicate, Border::Reflect] {
            let run = |image: Image<'_, u8>| {
                remap(image, out_h, out_w, &map, border, &[7.0], &Executor::Serial).unwrap()
            };
            image.vector = vector_kernel_fits(h, w, data.len());
            let fast = run(image);
            image.vector = false;
            let portable = run(image);
            assert_eq!(fast, portable, "{border:?}");
        }
    }

    #[test]
    fn vector_border_path_is_bit_identical_far_outside() {
        // Sources only outside the image: near and far (up to the coordinate limit and
        // beyond), next to whole periods of the mirror, at half steps of the fixed point,
        // infinite and NaN; every run length, so partial groups too.
        let mut rng = crate::rng::PortableRng::new(31);
        for (h, w) in [(2, 3), (5, 4), (19, 33)] {
            let data: Vec<u8> = (0..h * w * 3)
                .map(|_| (rng.next_f64() * 256.0) as u8)
                .collect();
            let far = |rng: &mut crate::rng::PortableRng, n: usize| -> f64 {
                let period = 2.0 * (n - 1) as f64;
                let k =
                    (rng.below(1 << 20) as f64 - (1 << 19) as f64) * 1e5_f64.powf(rng.next_f64());
                let half_step = (rng.below(9) as f64 - 4.0) / WEIGHT_ONE as f64;
                match rng.below(8) {
                    0 => (k * period).round() + half_step,
                    1 => [f64::NAN, f64::INFINITY, -f64::INFINITY, 1e300][rng.below(4) as usize],
                    2 => {
                        COORDINATE_LIMIT * [1.0, -1.0, 0.5, -0.25][rng.below(4) as usize]
                            + half_step
                    }
                    3 => -1.0 + rng.next_f64() * 0.999,
                    4 => (n - 1) as f64 + rng.next_f64() * 2.0,
                    _ => (rng.next_f64() - 0.5) * 6.0 * n as f64,
                }
            };
            let (out_h, out_w) = (23, 61);
            let table: Vec<[f64; 2]> = (0..out_h * out_w)
                .map(|i| {
                    let (x, y) = (far(&mut rng, w), far(&mut rng, h));
                    // Some pixels with one axis inside.
                    match i % 5 {
                        0 => [rng.next_f64() * (w - 1) as f64, y],
                        1 => [x, rng.next_f64() * (h - 1) as f64],
                        _ => [x, y],
                    }
                })
                .collect();
            let mut image = Image::new(&data, h, w, 3).unwrap();
            for border in [Border::Constant, Border::Replicate, Border::Reflect] {
                for out_w in [61, 24] {
                    let map = TableMap {
                        width: out_w,
                        sources: &table[..out_h * out_w],
                    };
                    let run = |image: Image<'_, u8>| {
                        remap(
                            image,
                            out_h,
                            out_w,
                            &map,
                            border,
                            &[200.0],
                            &Executor::Serial,
                        )
                        .unwrap()
                    };
                    image.vector = vector_kernel_fits(h, w, data.len());
                    let fast = run(image);
                    image.vector = false;
                    assert_eq!(fast, run(image), "{border:?} {h} x {w}, {out_w} columns");
                }
            }
        }
    }

    #[test]
    fn uint8_replicate_border_is_the_integer_blend_of_the_edge_padded_image() {
        // Any channel count, vector kernel or not: a source beyond the edge reads the image
        // padded by its edge pixels, blended as an interior pixel is (far sources as the
        // nearest one a pixel beyond the edge).
        const PAD: usize = 4;
        let mut rng = crate::rng::PortableRng::new(41);
        for (h, w, c) in [(2, 3, 3), (19, 33, 3), (17, 13, 1), (9, 11, 4)] {
            let data: Vec<u8> = (0..h * w * c)
                .map(|_| (rng.next_f64() * 256.0) as u8)
                .collect();
            let (ph, pw) = (h + 2 * PAD, w + 2 * PAD);
            let padded: Vec<u8> = (0..ph * pw * c)
                .map(|i| {
                    let (x, y, k) = ((i / c) % pw, i / c / pw, i % c);
                    let clamp = |v: usize, n: usize| v.saturating_sub(PAD).min(n - 1);
                    data[(clamp(y, h) * w + clamp(x, w)) * c + k]
                })
                .collect();
            let (out_h, out_w) = (13, 45);
            let coordinate = |rng: &mut crate::rng::PortableRng, n: usize| match rng.below(6) {
                0 => [-1e12, 3e9, -7.5, n as f64 + 9.25][rng.below(4) as usize],
                1 => (rng.below(2 * n as u64 + 2) as f64 - 1.0) / 2.0,
                _ => rng.next_f64() * (n as f64 + 5.0) - 2.5,
            };
            let table: Vec<[f64; 2]> = (0..out_h * out_w)
                .map(|_| [coordinate(&mut rng, w), coordinate(&mut rng, h)])
                .collect();
            let shifted: Vec<[f64; 2]> = table
                .iter()
                .map(|s| [s[0].clamp(-1.0, w as f64), s[1].clamp(-1.0, h as f64)])
                .map(|s| [s[0] + PAD as f64, s[1] + PAD as f64])
                .collect();
            let run = |image: Image<'_, u8>, sources: &[[f64; 2]], border: Border| {
                let map = TableMap {
                    width: out_w,
                    sources,
                };
                remap(image, out_h, out_w, &map, border, &[0.0], &Executor::Serial).unwrap()
            };
            let mut image = Image::new(&data, h, w, c).unwrap();
            let mut wide = Image::new(&padded, ph, pw, c).unwrap();
            let fits = (image.vector, wide.vector);
            for vector in [false, true] {
                (image.vector, wide.vector) = (fits.0 && vector, fits.1 && vector);
                assert_eq!(
                    run(image, &table, Border::Replicate),
                    run(wide, &shifted, Border::Constant),
                    "{h} x {w} x {c}, vector {vector}"
                );
            }
        }
    }

    /// A float32 shift whose 2^11-scaled value is `k + 0.5` nudged by `ulps` (the rounding
    /// boundaries of the fixed-point coordinates).
    fn near_half_step(k: i32, ulps: i32) -> f32 {
        let boundary = (k as f32 + 0.5) / WEIGHT_ONE as f32;
        f32::from_bits((boundary.to_bits() as i32 + ulps) as u32)
    }

    #[test]
    fn vector_kernel_reads_displacements_bit_identically() {
        let (h, w, c) = (29, 45, 3);
        let mut rng = crate::rng::PortableRng::new(23);
        let data: Vec<u8> = (0..h * w * c)
            .map(|_| (rng.next_f64() * 256.0) as u8)
            .collect();
        // Shifts at and next to every rounding boundary (both signs, small and large), tiny
        // and signed-zero shifts, ones at and beyond the kernel's limit, and plain ones.
        let mut shift = |i: usize| -> f32 {
            let k = (rng.below(64) as i32) - 32;
            match i % 11 {
                0 => near_half_step(k, (rng.below(5) as i32) - 2),
                1 => near_half_step(k * 4099, (rng.below(3) as i32) - 1),
                2 => [1e-30, -1e-30, 0.0, -0.0, f32::MIN_POSITIVE][rng.below(5) as usize],
                3 => {
                    let big = DISPLACED_SHIFT_LIMIT;
                    [big, -big, big * 2.0, f32::MAX, next_down(big)][rng.below(5) as usize]
                }
                4 => -(rng.below(4) as f32) / WEIGHT_ONE as f32,
                _ => ((rng.next_f64() - 0.5) * 12.0) as f32,
            }
        };
        let dx: Vec<f32> = (0..h * w).map(&mut shift).collect();
        let dy: Vec<f32> = (0..h * w).map(|i| shift(i + 5)).collect();
        let field = DisplacementField::from_arrays(h, w, &dx, &dy).unwrap();
        let mut image = Image::new(&data, h, w, c).unwrap();
        for border in [Border::Constant, Border::Replicate, Border::Reflect] {
            image.vector = vector_kernel_fits(h, w, data.len());
            let fast = warp_image(image, &field, border, &[3.0], &Executor::Serial).unwrap();
            image.vector = false;
            let portable = warp_image(image, &field, border, &[3.0], &Executor::Serial).unwrap();
            assert_eq!(fast, portable, "{border:?}");
        }
    }

    /// `remap_nearest` of one pixel as SPEC defines it (floor(x + 0.5) per axis, then the
    /// border mode), for the kernels' tests.
    fn nearest_reference<T: Sample>(
        image: &Image<'_, T>,
        [sx, sy]: [f64; 2],
        border: Border,
        fill: &[T],
    ) -> Vec<T> {
        let nearest = |v: f64| floor_i64(clamp_coordinate(v) + 0.5);
        let tap = border_index(nearest(sx), image.width, border).zip(border_index(
            nearest(sy),
            image.height,
            border,
        ));
        match tap {
            Some((tx, ty)) => {
                let start = (ty * image.width + tx) * image.channels;
                image.data[start..start + image.channels].to_vec()
            }
            None => fill.to_vec(),
        }
    }

    #[test]
    fn nearest_vector_taps_are_bit_identical_to_the_portable_ones_and_the_definition() {
        let (h, w) = (23, 31);
        let mut rng = crate::rng::PortableRng::new(29);
        let (out_h, out_w) = (19, 300);
        // Half steps (the rounding boundary) and their neighbours, the edges (also one axis
        // alone), outside, NaN and extreme sources.
        let table: Vec<[f64; 2]> = (0..out_h * out_w)
            .map(|i| {
                let (x, y) = (rng.next_f64(), rng.next_f64());
                let half = |v: f64, n: usize| (v * n as f64).floor() - 0.5;
                match i % 13 {
                    0 => [half(x, w), half(y, h)],
                    1 => [next_up(half(x, w)), next_down64(half(y, h))],
                    2 => [w as f64 - 0.5, h as f64 - 0.5],
                    3 => [next_down64(w as f64 - 0.5), -0.5],
                    4 => [f64::NAN, y],
                    5 => [1e300, -1e300],
                    6 => [x * (w as f64 + 20.0) - 10.0, y * (h as f64 + 20.0) - 10.0],
                    // On the far half step of one axis only, inside on the other.
                    7 => [w as f64 - 0.5, y * (h - 1) as f64],
                    8 => [x * (w - 1) as f64, h as f64 - 0.5],
                    _ => [x * (w - 1) as f64, y * (h - 1) as f64],
                }
            })
            .collect();
        let map = TableMap {
            width: out_w,
            sources: &table,
        };
        let dx: Vec<f32> = (0..h * w)
            .map(|i| ((i * 7919 % 97) as f32 - 48.0) / 8.0)
            .collect();
        let dy: Vec<f32> = (0..h * w)
            .map(|i| ((i * 104729 % 89) as f32 - 44.0) / 4.0 + 0.5)
            .collect();
        let field = DisplacementField::from_arrays(h, w, &dx, &dy).unwrap();
        let field_sources: Vec<[f64; 2]> = (0..h * w).map(|i| field.source(i % w, i / w)).collect();
        for c in [1, 2, 3, 4] {
            let data: Vec<u8> = (0..h * w * c)
                .map(|_| (rng.next_f64() * 256.0) as u8)
                .collect();
            let image = Image::new(&data, h, w, c).unwrap();
            let fill: Vec<u8> = (0..c).map(|k| 200 + k as u8).collect();
            for border in [Border::Constant, Border::Replicate, Border::Reflect] {
                let run = |vector: bool, elastic: bool| {
                    let (oh, ow) = if elastic { (h, w) } else { (out_h, out_w) };
                    let mut out = vec![0u8; oh * ow * c];
                    let e = &Executor::Serial;
                    match (c, elastic) {
                        (1, false) => nearest_rows::<u8, _, 1>(
                            image, &mut out, ow, &map, border, &fill, vector, e,
                        ),
                        (3, false) => nearest_rows::<u8, _, 3>(
                            image, &mut out, ow, &map, border, &fill, vector, e,
                        ),
                        (_, false) => nearest_rows::<u8, _, 0>(
                            image, &mut out, ow, &map, border, &fill, vector, e,
                        ),
                        (_, true) => {
                            let map = ElasticMap(&field);
                            nearest_rows::<u8, _, 0>(
                                image, &mut out, ow, &map, border, &fill, vector, e,
                            )
                        }
                    }
                    out
                };
                for (elastic, sources) in [(false, &table), (true, &field_sources)] {
                    let expected: Vec<u8> = sources
                        .iter()
                        .flat_map(|&s| nearest_reference(&image, s, border, &fill))
                        .collect();
                    if vector_taps_available() {
                        assert_eq!(run(true, elastic), expected, "{c} {border:?} {elastic}");
                    }
                    assert_eq!(run(false, elastic), expected, "{c} {border:?} {elastic}");
                }
            }
        }
    }

    #[test]
    fn remap_nearest_copies_the_nearest_pixel_or_the_fill() {
        let (h, w, c) = (7, 9, 2);
        let data: Vec<u16> = (0..h * w * c).map(|i| (i * 811 % 65521) as u16).collect();
        let image = Image::new(&data, h, w, c).unwrap();
        let table: Vec<[f64; 2]> = (0..5 * 6)
            .map(|i| [(i % 6) as f64 * 1.9 - 2.2, (i / 6) as f64 * 1.7 - 1.4])
            .collect();
        let map = TableMap {
            width: 6,
            sources: &table,
        };
        for border in [Border::Constant, Border::Replicate, Border::Reflect] {
            let out =
                remap_nearest(image, 5, 6, &map, border, &[9.0, 8.0], &Executor::Serial).unwrap();
            let expected: Vec<u16> = table
                .iter()
                .flat_map(|&s| nearest_reference(&image, s, border, &[9, 8]))
                .collect();
            assert_eq!(out, expected, "{border:?}");
        }
    }

    fn next_up(v: f64) -> f64 {
        if v >= 0.0 {
            f64::from_bits(v.to_bits() + 1)
        } else {
            f64::from_bits(v.to_bits() - 1)
        }
    }

    fn next_down64(v: f64) -> f64 {
        -next_up(-v)
    }

    fn next_down(v: f32) -> f32 {
        f32::from_bits(v.to_bits() - 1)
    }

    #[test]
    fn warp_through_impulses_equals_the_warp_through_the_dense_field() {
        let mut rng = crate::rng::PortableRng::new(41);
        let pool = Executor::with_threads(3).unwrap().with_min_work(0.0);
        // The vector kernel's displacement reads, a width over several chunks, and a field
        // wider than DISPLACED_EXTENT (explicit sources).
        for (h, w) in [(37, 53), (9, 2 * CHUNK + 7), (2, DISPLACED_EXTENT + 5)] {
            let imp = crate::rng::sample_impulses(h, w, 4, 300.0, rng.below(1000)).unwrap();
            let separable = ImpulseField::new(h, w, &imp, 300.0, 7.0).unwrap();
            let dense = separable.evaluate(&Executor::Serial).unwrap();
            assert!(separable.certainly_finite());
            for c in [1, 3, 4] {
                let data: Vec<u8> = (0..h * w * c)
                    .map(|_| (rng.next_f64() * 256.0) as u8)
                    .collect();
                let image = Image::new(&data, h, w, c).unwrap();
                let floats: Vec<f32> = data.iter().map(|&v| v as f32 * 0.7).collect();
                let float_image = Image::new(&floats, h, w, c).unwrap();
                for border in [Border::Constant, Border::Replicate, Border::Reflect] {
                    for e in [&Executor::Serial, &pool] {
                        let expected = warp_image(image, &dense, border, &[9.0], e).unwrap();
                        let got = warp_image_impulses(image, &separable, border, &[9.0], e);
                        assert_eq!(got.unwrap(), expected, "{h} x {w} x {c} {border:?}");
                        let expected = warp_image(float_image, &dense, border, &[9.0], e);
                        let got = warp_image_impulses(float_image, &separable, border, &[9.0], e);
                        assert_eq!(got.unwrap(), expected.unwrap());
                    }
                }
            }
            let map = ImpulseMap(&separable);
            for (x, y) in [(0, 0), (w - 1, h - 1), (w / 2, h / 3)] {
                assert_eq!(map.source(x, y), dense.source(x, y));
            }
        }
        let wrong = ImpulseField::new(5, 6, &Default::default(), 1.0, 1.0).unwrap();
        let data = [0u8; 5 * 7];
        let image = Image::new(&data, 5, 7, 1).unwrap();
        let e = &Executor::Serial;
        assert!(warp_image_impulses(image, &wrong, Border::Constant, &[0.0], e).is_err());
    }

    #[test]
    fn parallel_equals_serial_any_channels() {
        let (h, w, c) = (200, 150, 5);
        let data: Vec<f32> = (0..h * w * c).map(|i| ((i * 7919) % 1000) as f32).collect();
        let imp = crate::rng::sample_impulses(h, w, 4, 60.0, 5).unwrap();
        let field =
            DisplacementField::from_impulses(h, w, &imp, 60.0, 10.0, &Executor::Serial).unwrap();
        let img = Image::new(&data, h, w, c).unwrap();
        let a = warp_image(img, &field, Border::Reflect, &[0.0], &Executor::Serial).unwrap();
        let pool = Executor::with_threads(4).unwrap().with_min_work(0.0);
        let b = warp_image(img, &field, Border::Reflect, &[0.0], &pool).unwrap();
        assert_eq!(a, b);
    }

    /// The bit-identity tests above compare the vector kernel with the portable one only where
    /// `Image::new` enables it: it must do so for every uint8 three-channel image of at least
    /// 2 x 2 pixels on an AVX2 CPU, and for nothing else.
    #[test]
    fn the_vector_kernel_serves_every_uint8_rgb_image_of_two_by_two_or_more() {
        let avx2 = vector_taps_available();
        for (h, w) in [(2, 2), (2, 9), (9, 2), (37, 53)] {
            let data = vec![0u8; h * w * 3];
            assert_eq!(
                Image::new(&data, h, w, 3).unwrap().vector,
                avx2,
                "{h} x {w}"
            );
            let single = vec![0u8; h * w];
            assert!(!Image::new(&single, h, w, 1).unwrap().vector);
            let wide = vec![0u16; h * w * 3];
            assert!(!Image::new(&wide, h, w, 3).unwrap().vector);
        }
        for (h, w) in [(1, 9), (9, 1), (1, 1)] {
            let data = vec![0u8; h * w * 3];
            assert!(!Image::new(&data, h, w, 3).unwrap().vector, "{h} x {w}");
        }
    }

    #[test]
    fn rejects_bad_fill_and_shapes() {
        let data = [0u8; 12];
        assert!(Image::new(&data, 2, 2, 2).is_err());
        assert!(Image::new(&data, 0, 2, 2).is_err());
        let img = Image::new(&data, 2, 2, 3).unwrap();
        let field = DisplacementField::uniform(2, 2, 0.0, 0.0);
        let e = &Executor::Serial;
        assert!(warp_image(img, &field, Border::Constant, &[1.0, 2.0], e).is_err());
        assert!(warp_image(img, &field, Border::Constant, &[300.0], e).is_err());
        assert!(warp_image(img, &field, Border::Constant, &[f64::NAN], e).is_err());
        assert!(warp_image(
            img,
            &DisplacementField::uniform(3, 2, 0.0, 0.0),
            Border::Constant,
            &[0.0],
            e
        )
        .is_err());
        assert!(Border::parse("wrap").is_err());
    }

    #[test]
    fn bilinear_samples_of_every_dtype_are_the_weighted_taps() {
        // Interior sources at random fractions against the textbook blend in f64: float32 and
        // uint16 interpolate in f32 (within 1e-4 relative of it, then rounded for uint16),
        // float64 in f64; uint8 in fixed point (within one level).
        fn check<T: Sample>((absolute, relative): (f64, f64), value: impl Fn(usize) -> T) {
            let (h, w, c) = (6, 7, 2);
            let data: Vec<T> = (0..h * w * c).map(value).collect();
            let mut rng = crate::rng::PortableRng::new(9);
            let sources: Vec<[f64; 2]> = (0..40)
                .map(|_| [rng.next_f64() * 5.9, rng.next_f64() * 4.9])
                .collect();
            let table = TableMap {
                width: 8,
                sources: &sources,
            };
            let image = Image::new(&data, h, w, c).unwrap();
            let e = &Executor::Serial;
            let out = remap(image, 5, 8, &table, Border::Constant, &[0.0], e).unwrap();
            for (i, &[x, y]) in sources.iter().enumerate() {
                for ch in 0..c {
                    let expected = exact_bilinear(&data, h, w, c, x, y, ch);
                    let got = out[i * c + ch].widen().to_f64();
                    let name = std::any::type_name::<T>();
                    assert!(
                        (got - expected).abs() <= absolute + relative * expected.abs(),
                        "{name} at ({x}, {y}) channel {ch}: {got} vs {expected}"
                    );
                }
            }
        }
        check::<f64>((1e-12, 1e-12), |i| (i * 37 % 101) as f64 - 40.5);
        check::<f32>((1e-4, 1e-4), |i| (i * 37 % 101) as f32 * 0.75 - 30.0);
        check::<u16>((0.5, 1e-4), |i| (i * 7919 % 65536) as u16);
        check::<u8>((1.0, 0.0), |i| (i * 37 % 256) as u8);
    }

    #[test]
    fn fills_are_accepted_up_to_the_dtype_limits_inclusive() {
        fn limits<T: Sample>(below: f64, above: f64) {
            let name = std::any::type_name::<T>();
            assert_eq!(
                expand_fill::<T>(&[T::MIN, T::MAX], 2).unwrap(),
                [T::MIN, T::MAX],
                "{name}"
            );
            assert_eq!(expand_fill::<T>(&[T::MAX], 3).unwrap(), [T::MAX; 3]);
            for bad in [below, above, f64::INFINITY, f64::NAN] {
                let err = expand_fill::<T>(&[bad], 1).unwrap_err().to_string();
                assert!(err.contains("fill"), "{name} {bad}: {err}");
            }
        }
        limits::<u8>(-0.5, 255.5);
        limits::<u16>(-0.5, 65535.5);
        limits::<f32>(-f64::MAX, f64::MAX);
        limits::<f64>(f64::NEG_INFINITY, f64::INFINITY);
    }

    #[test]
    fn rows_wider_than_a_chunk_read_the_sources_of_their_own_pixels() {
        // Sources one pixel to the right: every output pixel is its right neighbour, the last
        // column the fill, in every chunk of CHUNK pixels (the other wide tests compare two
        // paths through the same chunking). Bilinear (the AVX2 uint8 kernel and the float one)
        // and nearest.
        let (h, w) = (3, 2 * CHUNK + 9);
        let sources: Vec<[f64; 2]> = (0..h * w)
            .map(|i| [(i % w) as f64 + 1.0, (i / w) as f64])
            .collect();
        let table = TableMap {
            width: w,
            sources: &sources,
        };
        fn shifted<T: Sample + PartialEq + std::fmt::Debug>(
            data: &[T],
            out: &[T],
            (h, w, c): (usize, usize, usize),
            fill: T,
        ) {
            for i in 0..h * w {
                for ch in 0..c {
                    let expected = if i % w + 1 < w {
                        data[(i + 1) * c + ch]
                    } else {
                        fill
                    };
                    assert_eq!(out[i * c + ch], expected, "pixel {i} channel {ch}");
                }
            }
        }
        let e = &Executor::Serial;
        let bytes: Vec<u8> = (0..h * w * 3).map(|i| (i * 37 % 251) as u8).collect();
        let image = Image::new(&bytes, h, w, 3).unwrap();
        let out = remap(image, h, w, &table, Border::Constant, &[7.0], e).unwrap();
        shifted(&bytes, &out, (h, w, 3), 7);
        let out = remap_nearest(image, h, w, &table, Border::Constant, &[7.0], e).unwrap();
        shifted(&bytes, &out, (h, w, 3), 7);
        let floats: Vec<f32> = (0..h * w).map(|i| (i * 37 % 251) as f32 * 0.5).collect();
        let image = Image::new(&floats, h, w, 1).unwrap();
        let out = remap(image, h, w, &table, Border::Constant, &[7.0], e).unwrap();
        shifted(&floats, &out, (h, w, 1), 7.0);
    }

    #[test]
    fn tall_impulse_fields_warp_as_their_dense_fields() {
        // Taller than DISPLACED_EXTENT: the run buffers must become explicit sources (the slow
        // impulse test covers only a wide field). Kills `field.height() > DISPLACED_EXTENT`
        // -> `<` in ImpulseMap::with_coordinates.
        let (h, w) = (DISPLACED_EXTENT + 5, 2);
        let imp = crate::rng::sample_impulses(h, w, 3, 300.0, 7).unwrap();
        let separable = ImpulseField::new(h, w, &imp, 300.0, 7.0).unwrap();
        let dense = separable.evaluate(&Executor::Serial).unwrap();
        let data: Vec<u8> = (0..h * w * 3).map(|i| (i * 37 % 251) as u8).collect();
        let image = Image::new(&data, h, w, 3).unwrap();
        let e = &Executor::Serial;
        let expected = warp_image(image, &dense, Border::Replicate, &[0.0], e).unwrap();
        let got = warp_image_impulses(image, &separable, Border::Replicate, &[0.0], e).unwrap();
        assert_eq!(got, expected);
    }

    #[test]
    fn fields_beyond_the_direct_read_extent_warp_as_their_explicit_sources() {
        // A field taller (or wider) than DISPLACED_EXTENT must take explicit sources: the
        // direct displacement reads are exact only within it. Kills `field.height() >
        // DISPLACED_EXTENT` -> `==`, `<` in ElasticMap::with_coordinates (the tall field then
        // took the direct reads; the slow impulse test covers only a wide field).
        let e = &Executor::Serial;
        let mut rng = crate::rng::PortableRng::new(5);
        for (h, w) in [(DISPLACED_EXTENT + 5, 2), (2, DISPLACED_EXTENT + 5)] {
            let mut shift = || ((rng.next_f64() - 0.5) * 6.0) as f32;
            let (dx, dy): (Vec<f32>, Vec<f32>) = (0..h * w).map(|_| (shift(), shift())).unzip();
            let field = DisplacementField::from_arrays(h, w, &dx, &dy).unwrap();
            let data: Vec<u8> = (0..h * w * 3).map(|i| (i * 37 % 251) as u8).collect();
            let image = Image::new(&data, h, w, 3).unwrap();
            let sources: Vec<[f64; 2]> = (0..h * w).map(|i| field.source(i % w, i / w)).collect();
            let table = TableMap {
                width: w,
                sources: &sources,
            };
            let expected = remap(image, h, w, &table, Border::Replicate, &[0.0], e).unwrap();
            let got = warp_image(image, &field, Border::Replicate, &[0.0], e).unwrap();
            assert_eq!(got, expected, "{h} x {w}");
        }
    }

    #[test]
    fn a_table_map_reads_its_own_entries() {
        // Kills TableMap::source -> [0.0; 2] (no kernel test reads single pixels of a table).
        let sources: Vec<[f64; 2]> = (0..12).map(|i| [i as f64 * 0.5, -(i as f64)]).collect();
        let map = TableMap {
            width: 4,
            sources: &sources,
        };
        for (i, s) in sources.iter().enumerate() {
            assert_eq!(map.source(i % 4, i / 4), *s);
        }
    }
}
