//! AVX2 builds of the remap kernels, selected at run time: the uint8 three-channel interior
//! kernel of [`crate::remap`], eight output pixels at a time, and the nearest-neighbour tap
//! arithmetic. The former computes exactly the integer formula of `<u8 as Sample>::blend`
//! (and the same coordinate rounding), the latter is the portable code compiled for AVX2, so
//! both are bit-identical to the portable paths; tests compare them on random inputs.

use std::arch::x86_64::*;

use super::pixel::{
    Border, BLEND_SHIFT, COORDINATE_LIMIT, DISPLACED_EXTENT, DISPLACED_SHIFT_LIMIT,
    HORIZONTAL_SHIFT, WEIGHT_BITS, WEIGHT_ONE,
};

/// Pixels per step.
pub(crate) const LANES: usize = 8;
/// Channels the kernel handles.
const CHANNELS: usize = 3;
/// The movemask of a group whose pixels are all interior.
const ALL_LANES: u32 = (1 << LANES) - 1;

/// Whether the running CPU has the kernel's instruction set (cached by std).
pub(crate) fn available() -> bool {
    is_x86_feature_detected!("avx2")
}

/// The contract of both entry points: they write the pixels of the leading groups of
/// [`LANES`] pixels of a run of `n` output pixels (all whole groups) into `out` and return how
/// many pixels that is. Pixels with a tap outside the `height x width x 3` image `data` are not
/// computed here: their indices (into the run) go to `border`, in order, and the count of them
/// is returned second, so the caller can fill them in with the border path; groups without
/// any such pixel take no extra work. With `replicate` (the replicate border) the fixed-point
/// coordinates are clamped to the image first, which is the integer blend of the replicated
/// taps (`Sampler::sample_border` for uint8): only invalid lanes are left to the caller.
///
/// # Safety (both entry points)
/// The CPU must support AVX2 ([`available`]); `data.len() == height * width * 3`,
/// `out.len() >= 3 * n`, `border.len() >= n`, `height, width >= 2`, `data.len() < i32::MAX`
/// and `n <= u16::MAX`.
///
/// This one reads explicit f64 sources `(x, y)` per pixel (`n = sources.len()`).
#[target_feature(enable = "avx2")]
pub(crate) unsafe fn source_groups(
    data: &[u8],
    height: usize,
    width: usize,
    sources: &[[f64; 2]],
    out: &mut [u8],
    border: &mut [u16],
    replicate: bool,
) -> (usize, usize) {
    // clamp_coordinate (NaN -> the lower limit); with `replicate` to one pixel beyond the
    // image instead, so that every lane stays within i32 and its clamp in blend_groups is
    // that of the unclamped coordinate.
    let limits = |n: usize| {
        if replicate {
            (_mm256_set1_pd(-1.0), _mm256_set1_pd(n as f64))
        } else {
            (
                _mm256_set1_pd(-COORDINATE_LIMIT),
                _mm256_set1_pd(COORDINATE_LIMIT),
            )
        }
    };
    let (x_limits, y_limits) = (limits(width), limits(height));
    let scale = _mm256_set1_pd(WEIGHT_ONE as f64);
    let half = _mm256_set1_pd(0.5);
    // Lane order 0 2 1 3 | 4 6 5 7 after the unpacks, restored by one permute.
    let order = _mm256_setr_epi32(0, 2, 1, 3, 4, 6, 5, 7);
    let fixed = |v: __m256d, (low, high): (__m256d, __m256d)| {
        // Clamped, then floor(v * 2^11 + 0.5) as i32 (lanes beyond i32 become i32::MIN and
        // fail the interior test).
        let v = _mm256_min_pd(_mm256_max_pd(v, low), high);
        let q = _mm256_floor_pd(_mm256_add_pd(_mm256_mul_pd(v, scale), half));
        _mm256_cvttpd_epi32(q)
    };
    let group = |start: usize| {
        // SAFETY: the blend loop asks only for whole groups within `sources`.
        let src = sources.as_ptr().add(start).cast::<f64>();
        // (x, y) pairs of pixels 0-1, 2-3, 4-5, 6-7.
        let p01 = _mm256_loadu_pd(src);
        let p23 = _mm256_loadu_pd(src.add(4));
        let p45 = _mm256_loadu_pd(src.add(8));
        let p67 = _mm256_loadu_pd(src.add(12));
        let (xa, ya) = (_mm256_unpacklo_pd(p01, p23), _mm256_unpackhi_pd(p01, p23));
        let (xb, yb) = (_mm256_unpacklo_pd(p45, p67), _mm256_unpackhi_pd(p45, p67));
        let qx = _mm256_setr_m128i(fixed(xa, x_limits), fixed(xb, x_limits));
        let qy = _mm256_setr_m128i(fixed(ya, y_limits), fixed(yb, y_limits));
        let all = _mm256_set1_epi32(-1);
        (
            _mm256_permutevar8x32_epi32(qx, order),
            _mm256_permutevar8x32_epi32(qy, order),
            all,
        )
    };
    blend_groups(
        data,
        height,
        width,
        sources.len(),
        group,
        out,
        border,
        replicate,
    )
}

/// This one reads pixels `(x_start + i, y)` displaced by the float32 shifts `row[i]`, of a
/// field of at most [`DISPLACED_EXTENT`] rows and columns (`n = row.len()`); see
/// [`DISPLACED_EXTENT`] for why its rounding equals the f64 path's.
#[target_feature(enable = "avx2")]
#[allow(clippy::too_many_arguments)]
pub(crate) unsafe fn displaced_groups(
    data: &[u8],
    height: usize,
    width: usize,
    row: &[[f32; 2]],
    x_start: usize,
    y: usize,
    out: &mut [u8],
    border: &mut [u16],
    replicate: bool,
) -> (usize, usize) {
    debug_assert!(height <= DISPLACED_EXTENT && width <= DISPLACED_EXTENT);
    let scale = _mm256_set1_ps(WEIGHT_ONE as f32);
    let half = _mm256_set1_ps(0.5);
    let shift_limit = _mm256_set1_ps(DISPLACED_SHIFT_LIMIT);
    let sign = _mm256_set1_ps(-0.0);
    let lane_columns = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    let row_q = _mm256_set1_epi32((y << WEIGHT_BITS) as i32);
    // floor(2^11 (p + d) + 0.5) for an integer pixel coordinate p (given as p << 11)
    // and a float32 shift d: with a = 2^11 d (exact), (p << 11) + floor(a) +
    // [a - floor(a) >= 0.5], where the difference and the test are exact in f32. Within
    // DISPLACED_EXTENT and DISPLACED_SHIFT_LIMIT the f64 path gives the exact value
    // too (see there), so both agree. Lanes with |d| at or beyond the limit (or NaN) are
    // flagged for the border path.
    let fixed = |p: __m256i, d: __m256| {
        let a = _mm256_mul_ps(d, scale);
        let floor = _mm256_floor_ps(a);
        let up = _mm256_cmp_ps::<_CMP_GE_OQ>(_mm256_sub_ps(a, floor), half);
        let q = _mm256_sub_epi32(
            _mm256_add_epi32(p, _mm256_cvttps_epi32(floor)),
            _mm256_castps_si256(up),
        );
        let ok = _mm256_cmp_ps::<_CMP_LT_OQ>(_mm256_andnot_ps(sign, d), shift_limit);
        (q, _mm256_castps_si256(ok))
    };
    let group = |start: usize| {
        // SAFETY: the blend loop asks only for whole groups within `row`.
        let d = row.as_ptr().add(start).cast::<f32>();
        // dx dy of pixels 0-3 and 4-7; the even / odd floats are dx / dy of pixels
        // 0 1 4 5 | 2 3 6 7, put in order by one 64-bit permute.
        let (lo, hi) = (_mm256_loadu_ps(d), _mm256_loadu_ps(d.add(8)));
        let order = |v: __m256| {
            _mm256_castpd_ps(_mm256_permute4x64_pd::<0b11_01_10_00>(_mm256_castps_pd(v)))
        };
        let dx = order(_mm256_shuffle_ps::<0b10_00_10_00>(lo, hi));
        let dy = order(_mm256_shuffle_ps::<0b11_01_11_01>(lo, hi));
        let columns = _mm256_add_epi32(_mm256_set1_epi32((x_start + start) as i32), lane_columns);
        let (qx, x_ok) = fixed(_mm256_slli_epi32::<{ WEIGHT_BITS as i32 }>(columns), dx);
        let (qy, y_ok) = fixed(row_q, dy);
        (qx, qy, _mm256_and_si256(x_ok, y_ok))
    };
    blend_groups(
        data,
        height,
        width,
        row.len(),
        group,
        out,
        border,
        replicate,
    )
}

/// The body of [`source_groups`] and [`displaced_groups`] for `n` pixels whose fixed-point
/// coordinates (x, y with
/// [`WEIGHT_BITS`] fractional bits, in pixel order) and validity mask `group(start)` gives
/// for the group of pixels `start..start + LANES`; invalid lanes take the border path. With
/// `replicate` the coordinates are clamped to [0, W-1] x [0, H-1] first; one on the last
/// column (row) blends the last two with the full weight on the last one, so every valid lane
/// is interior.
#[target_feature(enable = "avx2")]
#[inline]
#[allow(clippy::too_many_arguments)]
unsafe fn blend_groups(
    data: &[u8],
    height: usize,
    width: usize,
    n: usize,
    group: impl Fn(usize) -> (__m256i, __m256i, __m256i),
    out: &mut [u8],
    border: &mut [u16],
    replicate: bool,
) -> (usize, usize) {
    debug_assert!(data.len() == height * width * CHANNELS && data.len() < i32::MAX as usize);
    debug_assert!(out.len() >= CHANNELS * n && height >= 2 && width >= 2);
    debug_assert!(border.len() >= n && n <= u16::MAX as usize);
    let one = _mm256_set1_epi32(WEIGHT_ONE as i32);
    let zero = _mm256_setzero_si256();
    let x_last = _mm256_set1_epi32(((width - 1) << WEIGHT_BITS) as i32);
    let y_last = _mm256_set1_epi32(((height - 1) << WEIGHT_BITS) as i32);
    let x_pair = _mm256_set1_epi32(width as i32 - 2);
    let y_pair = _mm256_set1_epi32(height as i32 - 2);
    let minus_one = _mm256_set1_epi32(-1);
    let x_end = _mm256_set1_epi32(width as i32 - 1);
    let y_end = _mm256_set1_epi32(height as i32 - 1);
    let row_bytes = _mm256_set1_epi32((width * CHANNELS) as i32);
    let round = _mm256_set1_epi32(1 << (BLEND_SHIFT - 1));
    // Byte shuffles (within each 32-bit lane) building (t00 | t10 << 16) pairs from the
    // dwords at offsets 0 (r00 g00 b00 r10) and 2 (b00 r10 g10 b10) of a tap pair.
    let z = -128i8; // selects zero
    let keep = |a: i8, c: i8| {
        // Byte a of the lane to byte 0 and byte c to byte 2, zeros elsewhere.
        let pick = |v: i8, off: i8| if v < 0 { z } else { v + off };
        let mut bytes = [z; 32];
        for (l, chunk) in bytes.chunks_mut(4).enumerate() {
            let off = (l % 4) as i8 * 4;
            chunk[0] = pick(a, off);
            chunk[2] = pick(c, off);
        }
        _mm256_loadu_si256(bytes.as_ptr().cast())
    };
    let red = keep(0, 3);
    let green_lo = keep(1, -1);
    let green_hi = keep(-1, 2);
    let blue = keep(0, 3);
    // Packs lanes r | g << 8 | b << 16 to 12 bytes per 128-bit half.
    let pack = _mm256_setr_epi8(
        0, 1, 2, 4, 5, 6, 8, 9, 10, 12, 13, 14, z, z, z, z, 0, 1, 2, 4, 5, 6, 8, 9, 10, 12, 13, 14,
        z, z, z, z,
    );
    let pixels = data.as_ptr();
    // The bottom row's 8-byte load starts two bytes before its tap pair.
    let bottom_shift = width * CHANNELS - 2;
    let mut done = 0;
    let mut borders = 0;
    while done + LANES <= n {
        let (mut qx, mut qy, valid) = group(done);
        let mut x0 = _mm256_srai_epi32(qx, WEIGHT_BITS as i32);
        let mut y0 = _mm256_srai_epi32(qy, WEIGHT_BITS as i32);
        if replicate {
            qx = _mm256_min_epi32(_mm256_max_epi32(qx, zero), x_last);
            qy = _mm256_min_epi32(_mm256_max_epi32(qy, zero), y_last);
            x0 = _mm256_min_epi32(_mm256_srai_epi32(qx, WEIGHT_BITS as i32), x_pair);
            y0 = _mm256_min_epi32(_mm256_srai_epi32(qy, WEIGHT_BITS as i32), y_pair);
        }
        let inside = _mm256_and_si256(
            _mm256_and_si256(
                _mm256_and_si256(
                    _mm256_cmpgt_epi32(x0, minus_one),
                    _mm256_cmpgt_epi32(x_end, x0),
                ),
                _mm256_and_si256(
                    _mm256_cmpgt_epi32(y0, minus_one),
                    _mm256_cmpgt_epi32(y_end, y0),
                ),
            ),
            valid,
        );
        let lanes = _mm256_movemask_ps(_mm256_castsi256_ps(inside)) as u32;
        if lanes != ALL_LANES {
            for lane in (0..LANES).filter(|&l| lanes & (1 << l) == 0) {
                border[borders] = (done + lane) as u16;
                borders += 1;
            }
            if lanes == 0 {
                done += LANES;
                continue;
            }
        }
        // In 0..WEIGHT_ONE (the fraction of q), or WEIGHT_ONE on a clamped last column / row.
        let wx = _mm256_sub_epi32(qx, _mm256_slli_epi32(x0, WEIGHT_BITS as i32));
        let wy = _mm256_sub_epi32(qy, _mm256_slli_epi32(y0, WEIGHT_BITS as i32));
        // (1 - w) | w << 16 for madd: both fit i16.
        let wxp = _mm256_or_si256(_mm256_sub_epi32(one, wx), _mm256_slli_epi32(wx, 16));
        let wyp = _mm256_or_si256(_mm256_sub_epi32(one, wy), _mm256_slli_epi32(wy, 16));
        // Border lanes read the image's first tap pair instead (their values are replaced).
        let top = _mm256_and_si256(
            inside,
            _mm256_add_epi32(
                _mm256_mullo_epi32(y0, row_bytes),
                _mm256_add_epi32(x0, _mm256_add_epi32(x0, x0)),
            ),
        );
        let mut offsets = [0i32; LANES];
        _mm256_storeu_si256(offsets.as_mut_ptr().cast(), top);
        // Each pixel's taps as one 8-byte load per row (no gathers, which are slow on many
        // CPUs): top row from the tap pair, r00 g00 b00 r10 g10 b10 . ., bottom row from two
        // bytes before its pair, . . r01 g01 b01 r11 g11 b11. Vector a holds pixels 0 1 | 4 5,
        // vector b pixels 2 3 | 6 7, so that the even / odd dwords of (a, b) are in pixel
        // order.
        let rows = |shift: usize| {
            let load = |lane: usize| {
                // SAFETY: offsets[lane] is the tap pair of an interior pixel (checked above)
                // or of pixel (0, 0); with height, width >= 2 both 8-byte reads lie in `data`.
                _mm_loadl_epi64(pixels.add(offsets[lane] as usize + shift).cast())
            };
            let pair = |l: usize| _mm_unpacklo_epi64(load(l), load(l + 1));
            (
                _mm256_setr_m128i(pair(0), pair(4)),
                _mm256_setr_m128i(pair(2), pair(6)),
            )
        };
        let (top_a, top_b) = rows(0);
        let (bottom_a, bottom_b) = rows(bottom_shift);
        let even = |a: __m256i, b: __m256i| {
            _mm256_castps_si256(_mm256_shuffle_ps::<0b10_00_10_00>(
                _mm256_castsi256_ps(a),
                _mm256_castsi256_ps(b),
            ))
        };
        let odd = |a: __m256i, b: __m256i| {
            _mm256_castps_si256(_mm256_shuffle_ps::<0b11_01_11_01>(
                _mm256_castsi256_ps(a),
                _mm256_castsi256_ps(b),
            ))
        };
        let drop_two = |v: __m256i| _mm256_srli_epi64::<16>(v);
        // Bytes 0-3 and 2-5 of each row's tap pair, as the shuffles below expect.
        let t0 = even(top_a, top_b);
        let t2 = even(drop_two(top_a), drop_two(top_b));
        let b0 = even(drop_two(bottom_a), drop_two(bottom_b));
        let b2 = odd(bottom_a, bottom_b);
        let channel = |lo: __m256i, hi: __m256i| {
            // Horizontal lerp per row, >> 4 to 16 bits, vertical lerp, rounded.
            let h_top = _mm256_srli_epi32(_mm256_madd_epi16(lo, wxp), HORIZONTAL_SHIFT as i32);
            let h_bottom = _mm256_srli_epi32(_mm256_madd_epi16(hi, wxp), HORIZONTAL_SHIFT as i32);
            let pair = _mm256_or_si256(h_top, _mm256_slli_epi32(h_bottom, 16));
            let v = _mm256_add_epi32(_mm256_madd_epi16(pair, wyp), round);
            _mm256_srli_epi32(v, BLEND_SHIFT as i32)
        };
        let r = channel(_mm256_shuffle_epi8(t0, red), _mm256_shuffle_epi8(b0, red));
        let g = channel(
            _mm256_or_si256(
                _mm256_shuffle_epi8(t0, green_lo),
                _mm256_shuffle_epi8(t2, green_hi),
            ),
            _mm256_or_si256(
                _mm256_shuffle_epi8(b0, green_lo),
                _mm256_shuffle_epi8(b2, green_hi),
            ),
        );
        let b = channel(_mm256_shuffle_epi8(t2, blue), _mm256_shuffle_epi8(b2, blue));
        let rgb = _mm256_or_si256(
            r,
            _mm256_or_si256(_mm256_slli_epi32(g, 8), _mm256_slli_epi32(b, 16)),
        );
        let packed = _mm256_shuffle_epi8(rgb, pack);
        let mut bytes = [0u8; 32];
        _mm256_storeu_si256(bytes.as_mut_ptr().cast(), packed);
        let dst = &mut out[done * CHANNELS..(done + LANES) * CHANNELS];
        dst[..12].copy_from_slice(&bytes[..12]);
        dst[12..].copy_from_slice(&bytes[16..28]);
        done += LANES;
    }
    (done, borders)
}

/// `pixel::nearest_taps_sources` compiled for AVX2 (the same arithmetic, so the same taps).
///
/// # Safety
/// The CPU must support AVX2 ([`available`]).
#[target_feature(enable = "avx2")]
pub(crate) unsafe fn nearest_taps_sources(
    sources: &[[f64; 2]],
    width: usize,
    height: usize,
    taps: &mut [i32],
) {
    super::pixel::nearest_taps_sources(sources, width, height, taps)
}

/// `pixel::nearest_taps_displaced` compiled for AVX2 (the same arithmetic, so the same taps).
///
/// # Safety
/// The CPU must support AVX2 ([`available`]).
#[target_feature(enable = "avx2")]
pub(crate) unsafe fn nearest_taps_displaced(
    row: &[[f32; 2]],
    x_start: usize,
    y: usize,
    width: usize,
    height: usize,
    taps: &mut [i32],
) {
    super::pixel::nearest_taps_displaced(row, x_start, y, width, height, taps)
}

/// The border path (`Sampler::sample_border` for uint8, three channels, constant and reflect
/// borders) of eight pixels at once, bit-identical to it: per pixel its source
/// `(xs[lane], ys[lane])`, rounded and split as `<u8 as Sample>::split` of the clamped
/// coordinate ([`border_axis`]), the four taps of `border_index` under `border` (top-left,
/// top-right, bottom-left, bottom-right), and the result in `out`. The weights and sums are float32 in the portable order, without fused
/// operations.
///
/// # Safety
/// The CPU must support AVX2 ([`available`]); `data.len() == height * width * 3`,
/// `height, width >= 2` and `data.len() < i32::MAX`.
#[target_feature(enable = "avx2")]
#[allow(clippy::too_many_arguments)]
pub(crate) unsafe fn border_pixels(
    data: &[u8],
    height: usize,
    width: usize,
    xs: &[f64; LANES],
    ys: &[f64; LANES],
    border: Border,
    fill: [f32; CHANNELS],
    out: &mut [[u8; CHANNELS]; LANES],
) {
    debug_assert!(data.len() == height * width * CHANNELS && data.len() < i32::MAX as usize);
    debug_assert!(height >= 2 && width >= 2);
    let (fx, [x0, x1]) = border_axis(xs, width, border);
    let (fy, [y0, y1]) = border_axis(ys, height, border);
    let zero = _mm256_setzero_si256();
    let row = _mm256_set1_epi32(width as i32);
    let three = |v: __m256i| _mm256_add_epi32(v, _mm256_add_epi32(v, v));
    // The first byte of pixel (tx, ty), or -1 where either index is -1 (the fill).
    let tap = |ty: __m256i, tx: __m256i| {
        let fills = _mm256_or_si256(_mm256_cmpgt_epi32(zero, tx), _mm256_cmpgt_epi32(zero, ty));
        let offset = three(_mm256_add_epi32(_mm256_mullo_epi32(ty, row), tx));
        _mm256_or_si256(offset, fills)
    };
    let taps = [tap(y0, x0), tap(y0, x1), tap(y1, x0), tap(y1, x1)];
    border_blend(data, fx, fy, taps, fill, out)
}

/// One axis of [`border_pixels`] for the eight coordinates `v` on an axis of `n >= 2`
/// pixels: the fixed-point fraction (in 0..WEIGHT_ONE) and the two taps `border_index(i0)`,
/// `border_index(i0 + 1)` of the floor `i0`, as i32 lanes (-1 where the constant border reads
/// the fill). All in f64, exact: the clamped coordinate scaled by 2^11 is exact, q = its
/// floor after adding 0.5 is an integer below 2^52, i0 = floor(q / 2^11) and the fraction
/// q - 2^11 i0 are exact, as are the integer operations of the border modes (below 2^53).
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn border_axis(v: &[f64; LANES], n: usize, border: Border) -> (__m256i, [__m256i; 2]) {
    let limit = _mm256_set1_pd(COORDINATE_LIMIT);
    let neg_limit = _mm256_set1_pd(-COORDINATE_LIMIT);
    let (scale, inverse) = (
        _mm256_set1_pd(WEIGHT_ONE as f64),
        _mm256_set1_pd(1.0 / WEIGHT_ONE as f64),
    );
    let (zero, one, half) = (
        _mm256_setzero_pd(),
        _mm256_set1_pd(1.0),
        _mm256_set1_pd(0.5),
    );
    let last = _mm256_set1_pd((n - 1) as f64);
    let period = _mm256_set1_pd(2.0 * (n - 1) as f64);
    let minus_one = _mm256_set1_pd(-1.0);
    // border_index of the integers i (f64 lanes): the index, or -1 for the fill.
    let index = |i: __m256d| {
        let inside = _mm256_and_pd(
            _mm256_cmp_pd::<_CMP_GE_OQ>(i, zero),
            _mm256_cmp_pd::<_CMP_LE_OQ>(i, last),
        );
        match border {
            Border::Constant => _mm256_blendv_pd(minus_one, i, inside),
            // The replicate border's pixels take the integer blend (remap::vector_border).
            Border::Replicate => unreachable!("border_pixels is not called for replicate"),
            Border::Reflect => {
                // i mod period (rem_euclid), then mirrored about `last`. The quotient's floor
                // is exact: |i| <= 2^40 + 1 keeps i / period at least 1 / period from the
                // next integer, far beyond its rounding error.
                let r = _mm256_sub_pd(
                    i,
                    _mm256_mul_pd(period, _mm256_floor_pd(_mm256_div_pd(i, period))),
                );
                let mirrored = _mm256_blendv_pd(
                    r,
                    _mm256_sub_pd(period, r),
                    _mm256_cmp_pd::<_CMP_GT_OQ>(r, last),
                );
                _mm256_blendv_pd(mirrored, i, inside)
            }
        }
    };
    let mut fractions = [_mm_setzero_si128(); 2];
    let mut taps = [[_mm_setzero_si128(); 2]; 2];
    for half_lanes in 0..2 {
        let v = _mm256_loadu_pd(v.as_ptr().add(4 * half_lanes));
        // clamp_coordinate (NaN -> -limit), then the split of `<u8 as Sample>::split`.
        let v = _mm256_min_pd(_mm256_max_pd(v, neg_limit), limit);
        let q = _mm256_floor_pd(_mm256_add_pd(_mm256_mul_pd(v, scale), half));
        let i0 = _mm256_floor_pd(_mm256_mul_pd(q, inverse));
        fractions[half_lanes] = _mm256_cvtpd_epi32(_mm256_sub_pd(q, _mm256_mul_pd(i0, scale)));
        taps[0][half_lanes] = _mm256_cvtpd_epi32(index(i0));
        taps[1][half_lanes] = _mm256_cvtpd_epi32(index(_mm256_add_pd(i0, one)));
    }
    let join = |pair: [__m128i; 2]| _mm256_setr_m128i(pair[0], pair[1]);
    (join(fractions), taps.map(join))
}

/// The float arithmetic of [`border_pixels`]: per lane the fixed-point fractions `fx`, `fy`
/// (in 0..WEIGHT_ONE) and the byte offsets of the four taps (-1 where the tap reads `fill`).
///
/// # Safety
/// The CPU must support AVX2 ([`available`]); every offset is -1 or the first byte of a pixel
/// of `data` (a multiple of 3 below `data.len()`), and `data.len() >= 4`.
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn border_blend(
    data: &[u8],
    fx: __m256i,
    fy: __m256i,
    taps: [__m256i; 4],
    fill: [f32; CHANNELS],
    out: &mut [[u8; CHANNELS]; LANES],
) {
    debug_assert!(data.len() >= 4);
    let one = _mm256_set1_ps(1.0);
    let scale = _mm256_set1_ps(WEIGHT_ONE as f32);
    let ax = _mm256_div_ps(_mm256_cvtepi32_ps(fx), scale);
    let ay = _mm256_div_ps(_mm256_cvtepi32_ps(fy), scale);
    let (bx, by) = (_mm256_sub_ps(one, ax), _mm256_sub_ps(one, ay));
    let weights = [
        _mm256_mul_ps(bx, by),
        _mm256_mul_ps(ax, by),
        _mm256_mul_ps(bx, ay),
        _mm256_mul_ps(ax, ay),
    ];
    let zero = _mm256_setzero_si256();
    let byte = _mm256_set1_epi32(0xff);
    let mut sums = [_mm256_setzero_ps(); CHANNELS];
    for (weight, offsets) in weights.iter().zip(taps) {
        let reads_fill = _mm256_castsi256_ps(_mm256_cmpgt_epi32(zero, offsets));
        // A dword from one byte before the tap (so the last pixel's read ends at the last
        // byte), shifted down by that byte; offset 0 and the fill lanes read from byte 0.
        let before = _mm256_cmpgt_epi32(offsets, zero);
        let start = _mm256_max_epi32(_mm256_add_epi32(offsets, before), zero);
        let shift = _mm256_and_si256(before, _mm256_set1_epi32(8));
        let dwords = _mm256_i32gather_epi32::<1>(data.as_ptr().cast(), start);
        let values = _mm256_srlv_epi32(dwords, shift);
        for (c, sum) in sums.iter_mut().enumerate() {
            let channel = _mm256_and_si256(
                _mm256_srlv_epi32(values, _mm256_set1_epi32(8 * c as i32)),
                byte,
            );
            let tap = _mm256_blendv_ps(
                _mm256_cvtepi32_ps(channel),
                _mm256_set1_ps(fill[c]),
                reads_fill,
            );
            *sum = _mm256_add_ps(*sum, _mm256_mul_ps(*weight, tap));
        }
    }
    // Rounded half up and saturated as `<u8 as Sample>::narrow` (the sums are finite, >= 0).
    let half = _mm256_set1_ps(0.5);
    for (c, sum) in sums.iter().enumerate() {
        let v = _mm256_cvttps_epi32(_mm256_add_ps(*sum, half));
        let v = _mm256_min_epi32(_mm256_max_epi32(v, zero), byte);
        let mut lanes = [0i32; LANES];
        _mm256_storeu_si256(lanes.as_mut_ptr().cast(), v);
        for (pixel, value) in out.iter_mut().zip(lanes) {
            pixel[c] = value as u8;
        }
    }
}
