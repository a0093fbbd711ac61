//! Sub-pixel preimage of the bilinearly interpolated map `P(p) = p + d(p)`.
//!
//! Every preimage of `L` lies within `L +- bound` (per-axis max |d|), so only the cells of that
//! window (plus a margin) are searched. In a cell the map is bilinear; a cell can hold a root
//! only if `L` is inside the bounding box of its four corner images, and there the root is
//! found in closed form (a quadratic) and polished by damped Gauss-Newton. Without any root
//! (the content left the frame, or the map folds away) the few best pixels and grid-segment
//! points of the window are refined to a local minimum of the residual instead.

use multiversion::multiversion;

use crate::error::{try_filled, Result};
use crate::field::{DisplacementField, ImpulseField};

/// Residuals at or below this count as exact; exact preimages are ranked by distance to L.
pub const EXACT_RESIDUAL: f64 = 1e-6;
/// Slack of the corner bounding-box test, in pixels.
const BOX_SLACK: f64 = 1e-7;
/// Gauss-Newton iterations per start.
const MAX_ITERATIONS: usize = 40;
/// Step halvings per iteration before giving up.
const MAX_HALVINGS: usize = 20;
/// Levenberg damping relative to the Jacobian's scale.
const DAMPING: f64 = 1e-12;
/// Parameter tolerance in cell units.
const STEP_TOLERANCE: f64 = 1e-13;
/// Best window pixels refined when no exact root exists.
const FALLBACK_STARTS: usize = 8;
/// Cells [`nearby_root`]'s Newton steps visit at most.
const NEWTON_STEPS: usize = 8;
/// Pixels added to a first root's distance when the cells near it are searched ([`solve`]).
const NEAR_SLACK: f64 = 1.0;

/// The best point found and its residual |P(p) - L| in pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Solution {
    /// (x, y) in the field's domain [0, W-1] x [0, H-1].
    pub point: [f64; 2],
    /// |P(point) - L|.
    pub residual: f64,
}

/// Cells per side of the tiles of [`TileBounds`].
const TILE: usize = 16;

/// Bounding boxes of the corner images `p + d(p)` of the cells of each `TILE x TILE` tile of
/// cells (cell `(x0, y0)` has corners `x0..=min(x0 + 1, W - 1)`, likewise in y), so that a
/// whole tile is skipped when the target is outside its box. Built once per recovery call and
/// shared by the landmarks of one call: for every tile ([`Self::new`]) or only for the tiles
/// that the searches of given targets read ([`Self::around`]); a tile without a computed box
/// is never skipped.
pub struct TileBounds {
    columns: usize,
    /// `[x_min, x_max, y_min, y_max]` per tile, row-major.
    boxes: Vec<[f64; 4]>,
}

/// The box of a tile that was not computed: the whole plane (the tile is searched).
const EVERYWHERE: [f64; 4] = [
    f64::NEG_INFINITY,
    f64::INFINITY,
    f64::NEG_INFINITY,
    f64::INFINITY,
];

/// Tile columns and rows of a field of `width` x `height` pixels.
fn tile_grid(width: usize, height: usize) -> (usize, usize) {
    let tiles = |pixels: usize| (pixels - 1).max(1).div_ceil(TILE);
    (tiles(width), tiles(height))
}

/// The tile holding cell `cell` of `count` tiles (the last tile also holds the degenerate
/// cell of the last pixel).
fn tile_of(cell: usize, count: usize) -> usize {
    (cell / TILE).min(count - 1)
}

/// The indices `lo..=hi` (cells or pixels) that tile `tile` of `count` holds, as
/// `(first, last)`: the last tile holds everything beyond its start (the degenerate cell of the
/// last pixel, and the last pixel itself).
fn tile_span(tile: usize, count: usize, lo: usize, hi: usize) -> (usize, usize) {
    let last = if tile + 1 == count {
        hi
    } else {
        hi.min(tile * TILE + TILE - 1)
    };
    (lo.max(tile * TILE), last)
}

impl TileBounds {
    /// The boxes of every tile.
    pub fn new(field: &DisplacementField) -> Result<Self> {
        let (columns, rows) = tile_grid(field.width(), field.height());
        Self::build(field, &vec![true; columns * rows])
    }

    /// The boxes of the tiles that [`solve`] reads for `targets` with `margin` (those meeting
    /// the search window of a finite target); the others are not computed. The solutions are
    /// those of [`Self::new`]'s boxes (a skipped tile holds no cell that could contain the
    /// target), at the cost of reading only the windows of the field.
    pub fn around(field: &DisplacementField, targets: &[[f64; 2]], margin: f64) -> Result<Self> {
        let (columns, rows) = tile_grid(field.width(), field.height());
        let mut needed = try_filled(columns * rows, false, "tile bounds")?;
        for &target in targets {
            if !(target[0].is_finite() && target[1].is_finite()) {
                continue;
            }
            let w = SearchWindow::new(field, target, margin);
            let tile_columns = tile_of(w.x_lo, columns)..=tile_of(w.cell_x_hi, columns);
            for ty in tile_of(w.y_lo, rows)..=tile_of(w.cell_y_hi, rows) {
                needed[ty * columns..][tile_columns.clone()].fill(true);
            }
        }
        match field.separable() {
            Some(separable) => Self::build_separable(separable, &needed),
            None => Self::build(field, &needed),
        }
    }

    /// [`Self::build`] from the field's separable form: the boxes of
    /// [`ImpulseField::displacement_bounds`] over each needed tile's corner pixels, from the
    /// factors' ranges per tile row and column (n x (tiles of a row + tiles of a column)
    /// ranges instead of a pass over the pixels). They contain the grid's boxes, so they skip
    /// a subset of the tiles that those skip; the solutions are the same.
    fn build_separable(field: &ImpulseField, needed: &[bool]) -> Result<Self> {
        let (width, height) = (field.width(), field.height());
        let (columns, rows) = tile_grid(width, height);
        debug_assert_eq!(needed.len(), columns * rows);
        let mut boxes = try_filled(columns * rows, EVERYWHERE, "tile bounds")?;
        let corners = |tile: usize, n: usize| tile * TILE..=(tile * TILE + TILE).min(n - 1);
        let (mut column_ranges, mut row_ranges) = (Vec::new(), Vec::new());
        let mut tile_columns: Vec<Option<Vec<(f64, f64)>>> = vec![None; columns];
        for ty in 0..rows {
            let flags = &needed[ty * columns..(ty + 1) * columns];
            if !flags.contains(&true) {
                continue;
            }
            let ys = corners(ty, height);
            field.row_ranges(ys.clone(), &mut row_ranges);
            for tx in (0..columns).filter(|&tx| flags[tx]) {
                let xs = corners(tx, width);
                let ranges = tile_columns[tx].get_or_insert_with(|| {
                    field.column_ranges(xs.clone(), &mut column_ranges);
                    column_ranges.clone()
                });
                let [[dx_lo, dx_hi], [dy_lo, dy_hi]] =
                    field.displacement_bounds(ranges, &row_ranges);
                // The images p + d(p) as the solver forms them (f64 sums, monotone).
                boxes[ty * columns + tx] = [
                    *xs.start() as f64 + f64::from(dx_lo),
                    *xs.end() as f64 + f64::from(dx_hi),
                    *ys.start() as f64 + f64::from(dy_lo),
                    *ys.end() as f64 + f64::from(dy_hi),
                ];
            }
        }
        Ok(TileBounds { columns, boxes })
    }

    /// The boxes of the tiles whose `needed` flag (row-major) is set, [`EVERYWHERE`] for the
    /// others; each run of needed tiles of a tile row reads its pixels once per row.
    fn build(field: &DisplacementField, needed: &[bool]) -> Result<Self> {
        let (width, height) = (field.width(), field.height());
        let (columns, rows) = tile_grid(width, height);
        debug_assert_eq!(needed.len(), columns * rows);
        let mut boxes = try_filled(columns * rows, EVERYWHERE, "tile bounds")?;
        let extent = width.max(height) as f64;
        let d = field.displacements();
        // A tile's corner pixels run from its first cell to one past its last, clipped to the
        // field (the last tile per axis reaches the last pixel).
        let last_corner = |tile: usize, n: usize| (tile * TILE + TILE).min(n - 1);
        for ty in 0..rows {
            let flags = &needed[ty * columns..(ty + 1) * columns];
            let mut first = 0;
            while let Some(start) = flags[first..].iter().position(|&f| f) {
                let first_tile = first + start;
                let end = flags[first_tile..]
                    .iter()
                    .position(|&f| !f)
                    .map_or(columns, |n| first_tile + n);
                let (x0, x1) = (first_tile * TILE, last_corner(end - 1, width));
                // Per pixel column x0..=x1, the bounds over the corner rows of this tile row.
                let mut bounds = ColumnBounds::new(x1 + 1 - x0, extent);
                for y in ty * TILE..=last_corner(ty, height) {
                    accumulate_row(&d[y * width + x0..=y * width + x1], x0, y, &mut bounds);
                }
                for tx in first_tile..end {
                    let start = tx * TILE - x0;
                    boxes[ty * columns + tx] = bounds.reduce(start, start + TILE);
                }
                first = end;
            }
        }
        Ok(TileBounds { columns, boxes })
    }

    /// A lower bound of the squared distance to `target` of the images of tile `(tx, ty)`'s
    /// corner pixels and of the points of the grid segments between them (its box grown by
    /// [`FILTER_SLACK`], which covers the rounding of a point on a segment); 0 for a tile
    /// without a computed box.
    fn squared_distance(&self, tx: usize, ty: usize, target: [f64; 2]) -> f64 {
        let b = self.boxes[ty * self.columns + tx];
        let gap = |v: f64, lo: f64, hi: f64| {
            if v < lo - FILTER_SLACK {
                lo - FILTER_SLACK - v
            } else if v > hi + FILTER_SLACK {
                v - (hi + FILTER_SLACK)
            } else {
                0.0
            }
        };
        let (dx, dy) = (gap(target[0], b[0], b[1]), gap(target[1], b[2], b[3]));
        dx * dx + dy * dy
    }

    /// Whether the target may lie in the images of tile `(tx, ty)`'s cells.
    fn may_contain(&self, tx: usize, ty: usize, target: [f64; 2]) -> bool {
        let b = self.boxes[ty * self.columns + tx];
        target[0] >= b[0] - FILTER_SLACK
            && target[0] <= b[1] + FILTER_SLACK
            && target[1] >= b[2] - FILTER_SLACK
            && target[1] <= b[3] + FILTER_SLACK
    }
}

/// Bound of the float32 rounding error of a tile bound `p + d(p)`, relative to
/// `|p + d(p)|` plus the field's extent: a pixel coordinate as f32 is off by at most 2^-24 of
/// the extent (it is exact below 2^24), and the sum by at most 2^-24 of its value.
const TILE_ROUNDING: f64 = f32::EPSILON as f64;

/// Running per-column minima and maxima of the images `p + d(p)`, in float32 (one array per
/// bound, so that the row update vectorises eight lanes wide); [`Self::reduce`] widens them by
/// the float32 rounding error, so the boxes contain the exact ones.
struct ColumnBounds {
    x_min: Vec<f32>,
    x_max: Vec<f32>,
    y_min: Vec<f32>,
    y_max: Vec<f32>,
    /// The larger of the field's width and height (px).
    extent: f64,
}

impl ColumnBounds {
    /// Bounds of `columns` columns of a field whose larger side is `extent` pixels.
    fn new(columns: usize, extent: f64) -> Self {
        let (lo, hi) = (
            vec![f32::INFINITY; columns],
            vec![f32::NEG_INFINITY; columns],
        );
        ColumnBounds {
            x_min: lo.clone(),
            x_max: hi.clone(),
            y_min: lo,
            y_max: hi,
            extent,
        }
    }

    /// `[x_min, x_max, y_min, y_max]` over its columns `start..=end` (clipped to the last),
    /// each moved outwards by its rounding error bound.
    fn reduce(&self, start: usize, end: usize) -> [f64; 4] {
        let range = start..(end + 1).min(self.x_min.len());
        let fold = |v: &[f32], init: f32, pick: fn(f32, f32) -> f32| {
            v[range.clone()].iter().fold(init, |a, &b| pick(a, b))
        };
        let widen = |v: f32, outwards: f64| {
            let v = f64::from(v);
            v + outwards * TILE_ROUNDING * (v.abs() + self.extent)
        };
        [
            widen(fold(&self.x_min, f32::INFINITY, f32::min), -1.0),
            widen(fold(&self.x_max, f32::NEG_INFINITY, f32::max), 1.0),
            widen(fold(&self.y_min, f32::INFINITY, f32::min), -1.0),
            widen(fold(&self.y_max, f32::NEG_INFINITY, f32::max), 1.0),
        ]
    }
}

/// Folds the images of the pixels `(x0 + i, y)` of `row` into `bounds` (also built for AVX2;
/// every version computes the same float32 sums and exact minima and maxima).
#[multiversion(targets("x86_64+avx2"))]
fn accumulate_row(row: &[[f32; 2]], x0: usize, y: usize, bounds: &mut ColumnBounds) {
    let yf = y as f32;
    let columns = bounds
        .x_min
        .iter_mut()
        .zip(&mut bounds.x_max)
        .zip(bounds.y_min.iter_mut().zip(&mut bounds.y_max));
    for (x, (((x_min, x_max), (y_min, y_max)), v)) in columns.zip(row).enumerate() {
        // Through i32 (columns < MAX_PIXELS < 2^31): the conversion that vectorises.
        let (px, py) = (((x0 + x) as i32) as f32 + v[0], yf + v[1]);
        // Finite values (fields are checked), so min/max are exact selections; as plain
        // min/max (not conditional stores) they vectorise without masked stores.
        *x_min = x_min.min(px);
        *x_max = x_max.max(px);
        *y_min = y_min.min(py);
        *y_max = y_max.max(py);
    }
}

/// One bilinear cell: corner images and the pixel extent.
struct Cell {
    origin: [f64; 2],
    size: [f64; 2],
    p00: [f64; 2],
    a: [f64; 2],
    b: [f64; 2],
    c: [f64; 2],
}

fn cross(u: [f64; 2], v: [f64; 2]) -> f64 {
    u[0] * v[1] - u[1] * v[0]
}

impl Cell {
    fn new(field: &DisplacementField, x0: usize, y0: usize) -> Self {
        let x1 = (x0 + 1).min(field.width() - 1);
        let y1 = (y0 + 1).min(field.height() - 1);
        let image = |x: usize, y: usize| field.source(x, y);
        let (p00, p10, p01, p11) = (image(x0, y0), image(x1, y0), image(x0, y1), image(x1, y1));
        let sub = |u: [f64; 2], v: [f64; 2]| [u[0] - v[0], u[1] - v[1]];
        Cell {
            origin: [x0 as f64, y0 as f64],
            size: [(x1 - x0) as f64, (y1 - y0) as f64],
            p00,
            a: sub(p10, p00),
            b: sub(p01, p00),
            c: [
                p11[0] - p10[0] - p01[0] + p00[0],
                p11[1] - p10[1] - p01[1] + p00[1],
            ],
        }
    }

    fn may_contain(&self, target: [f64; 2]) -> bool {
        (0..2).all(|k| {
            let corners = [
                self.p00[k],
                self.p00[k] + self.a[k],
                self.p00[k] + self.b[k],
                self.p00[k] + self.a[k] + self.b[k] + self.c[k],
            ];
            let lo = corners.iter().cloned().fold(f64::INFINITY, f64::min);
            let hi = corners.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
            target[k] >= lo - BOX_SLACK && target[k] <= hi + BOX_SLACK
        })
    }

    /// `P(s, t) - L` for local coordinates (s, t) in [0, 1]^2.
    fn offset(&self, s: f64, t: f64, target: [f64; 2]) -> [f64; 2] {
        let m =
            |k: usize| self.p00[k] + self.a[k] * s + self.b[k] * t + self.c[k] * s * t - target[k];
        [m(0), m(1)]
    }

    fn point(&self, s: f64, t: f64) -> [f64; 2] {
        [
            self.origin[0] + s * self.size[0],
            self.origin[1] + t * self.size[1],
        ]
    }

    /// Roots of `P(s, t) = L` from the quadratic `(a x c) s^2 + (a x b - q x c) s - q x b = 0`.
    fn closed_form_roots(&self, target: [f64; 2]) -> Vec<[f64; 2]> {
        let q = [target[0] - self.p00[0], target[1] - self.p00[1]];
        let qa = cross(self.a, self.c);
        let qb = cross(self.a, self.b) - cross(q, self.c);
        let qc = -cross(q, self.b);
        let scale = qa.abs().max(qb.abs()).max(qc.abs());
        if scale == 0.0 {
            return Vec::new();
        }
        let mut s_roots = Vec::with_capacity(2);
        if qa.abs() <= 1e-12 * scale {
            if qb != 0.0 {
                s_roots.push(-qc / qb);
            }
        } else {
            let disc = qb * qb - 4.0 * qa * qc;
            if disc >= 0.0 {
                let root = disc.sqrt();
                let k = -0.5 * (qb + qb.signum() * root);
                if k != 0.0 {
                    s_roots.push(k / qa);
                    s_roots.push(qc / k);
                } else {
                    s_roots.push(-qb / (2.0 * qa));
                }
            }
        }
        let mut roots = Vec::with_capacity(2);
        for s in s_roots {
            let denom = [self.b[0] + self.c[0] * s, self.b[1] + self.c[1] * s];
            let k = if denom[0].abs() >= denom[1].abs() {
                0
            } else {
                1
            };
            if denom[k] == 0.0 {
                continue;
            }
            let t = (q[k] - self.a[k] * s) / denom[k];
            let inside = |v: f64| (-1e-9..=1.0 + 1e-9).contains(&v);
            if inside(s) && inside(t) {
                roots.push([s.clamp(0.0, 1.0), t.clamp(0.0, 1.0)]);
            }
        }
        roots
    }

    /// Damped Gauss-Newton on |P(s, t) - L|^2 within the cell, from `start`.
    fn refine(&self, start: [f64; 2], target: [f64; 2]) -> ([f64; 2], f64) {
        let [mut s, mut t] = start;
        let norm2 = |r: [f64; 2]| r[0] * r[0] + r[1] * r[1];
        let mut r = self.offset(s, t, target);
        let mut f = norm2(r);
        for _ in 0..MAX_ITERATIONS {
            if f == 0.0 {
                break;
            }
            // Columns of the Jacobian (zero along a degenerate axis).
            let js = [self.a[0] + self.c[0] * t, self.a[1] + self.c[1] * t];
            let jt = [self.b[0] + self.c[0] * s, self.b[1] + self.c[1] * s];
            let (h00, h01, h11) = (norm2(js), js[0] * jt[0] + js[1] * jt[1], norm2(jt));
            let (g0, g1) = (js[0] * r[0] + js[1] * r[1], jt[0] * r[0] + jt[1] * r[1]);
            let lambda = DAMPING * (h00 + h11) + f64::MIN_POSITIVE;
            let (h00, h11) = (h00 + lambda, h11 + lambda);
            let det = h00 * h11 - h01 * h01;
            if det <= 0.0 || !det.is_finite() {
                break;
            }
            let mut ds = -(h11 * g0 - h01 * g1) / det;
            let mut dt = -(h00 * g1 - h01 * g0) / det;
            let mut improved = false;
            for _ in 0..MAX_HALVINGS {
                let (ns, nt) = ((s + ds).clamp(0.0, 1.0), (t + dt).clamp(0.0, 1.0));
                let nr = self.offset(ns, nt, target);
                let nf = norm2(nr);
                if nf < f {
                    let moved = (ns - s).abs().max((nt - t).abs());
                    (s, t, r, f) = (ns, nt, nr, nf);
                    improved = moved > STEP_TOLERANCE;
                    break;
                }
                ds *= 0.5;
                dt *= 0.5;
            }
            if !improved {
                break;
            }
        }
        ([s, t], f.sqrt())
    }
}

/// Cheap necessary condition for [`Cell::may_contain`] from the raw corner images of a row
/// of cells, each pixel's image computed once (the exact test reconstructs the corners and
/// allows only `BOX_SLACK`).
struct CellFilter<'a> {
    field: &'a DisplacementField,
    target: [f64; 2],
    x_lo: usize,
    /// Image x and y of the pixels of rows y0 and y1 of the current cell row, columns
    /// `x_lo + i` for `i in 0..=cells` (clamped to the last column, like [`Cell::new`]).
    xs: [Vec<f64>; 2],
    ys: [Vec<f64>; 2],
    /// Whether cell `x_lo + i` of the current row passes.
    passes: Vec<bool>,
}

/// Slack of [`CellFilter`]: far above the rounding of the corner reconstruction, far below
/// a pixel.
const FILTER_SLACK: f64 = 1e-6;

/// min and max of four finite values.
#[inline(always)]
fn range4(a: f64, b: f64, c: f64, d: f64) -> (f64, f64) {
    let min = |u: f64, v: f64| if u < v { u } else { v };
    let max = |u: f64, v: f64| if u > v { u } else { v };
    (min(min(a, b), min(c, d)), max(max(a, b), max(c, d)))
}

impl<'a> CellFilter<'a> {
    fn new(field: &'a DisplacementField, target: [f64; 2], x_lo: usize, cell_x_hi: usize) -> Self {
        let cells = cell_x_hi + 1 - x_lo;
        let plane = || vec![0.0; cells + 1];
        CellFilter {
            field,
            target,
            x_lo,
            xs: [plane(), plane()],
            ys: [plane(), plane()],
            passes: vec![false; cells],
        }
    }

    /// Tests the cells `first..=last` of row `y0` (pixel rows y0 and min(y0 + 1, H - 1));
    /// read the outcome with [`Self::may_contain`].
    fn advance(&mut self, y0: usize, first: usize, last: usize) {
        let (width, last_column) = (self.field.width(), self.field.width() - 1);
        let y1 = (y0 + 1).min(self.field.height() - 1);
        let d = self.field.displacements();
        let (lo, hi) = (first - self.x_lo, last - self.x_lo);
        for (k, y) in [y0, y1].into_iter().enumerate() {
            let row = &d[y * width..(y + 1) * width];
            let yf = y as f64;
            let xs = &mut self.xs[k][lo..=hi + 1];
            let ys = &mut self.ys[k][lo..=hi + 1];
            for (i, (px, py)) in xs.iter_mut().zip(ys).enumerate() {
                let x = (first + i).min(last_column);
                *px = x as f64 + row[x][0] as f64;
                *py = yf + row[x][1] as f64;
            }
        }
        let [tx, ty] = self.target;
        let (xs, ys) = (&self.xs, &self.ys);
        for (i, pass) in self.passes.iter_mut().enumerate().take(hi + 1).skip(lo) {
            let (x_min, x_max) = range4(xs[0][i], xs[0][i + 1], xs[1][i], xs[1][i + 1]);
            let (y_min, y_max) = range4(ys[0][i], ys[0][i + 1], ys[1][i], ys[1][i + 1]);
            *pass = (tx >= x_min - FILTER_SLACK)
                & (tx <= x_max + FILTER_SLACK)
                & (ty >= y_min - FILTER_SLACK)
                & (ty <= y_max + FILTER_SLACK);
        }
    }

    /// Whether the target may lie in the bounding box of cell `x0`'s corner images.
    #[inline]
    fn may_contain(&self, x0: usize) -> bool {
        self.passes[x0 - self.x_lo]
    }
}

fn squared_distance(p: [f64; 2], q: [f64; 2]) -> f64 {
    (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)
}

/// The point `p + u (q - p)`, `u` strictly inside (0, 1), of segment pq closest to `target`:
/// `(u, squared distance)`; None when the closest point is an end point (or p == q).
fn segment_closest(p: [f64; 2], q: [f64; 2], target: [f64; 2]) -> Option<(f64, f64)> {
    let dir = [q[0] - p[0], q[1] - p[1]];
    let len2 = dir[0] * dir[0] + dir[1] * dir[1];
    if len2 == 0.0 {
        return None;
    }
    let u = ((target[0] - p[0]) * dir[0] + (target[1] - p[1]) * dir[1]) / len2;
    (u > 0.0 && u < 1.0).then(|| {
        let closest = [p[0] + u * dir[0], p[1] + u * dir[1]];
        (u, squared_distance(closest, target))
    })
}

/// The [`FALLBACK_STARTS`] smallest of the offered `(squared distance, point)` pairs in the
/// order of squared distance, then y, then x (a total order: of the pairs offered, these are
/// the same whatever order they come in), kept sorted.
#[derive(Default)]
struct Starts {
    best: [(f64, [f64; 2]); FALLBACK_STARTS],
    len: usize,
}

impl Starts {
    fn offer(&mut self, r2: f64, point: [f64; 2]) {
        let order = |a: &(f64, [f64; 2]), b: &(f64, [f64; 2])| {
            a.0.total_cmp(&b.0)
                .then(a.1[1].total_cmp(&b.1[1]))
                .then(a.1[0].total_cmp(&b.1[0]))
        };
        let item = (r2, point);
        if self.len == FALLBACK_STARTS {
            let worst = &self.best[FALLBACK_STARTS - 1];
            if r2 > worst.0 || order(&item, worst).is_ge() {
                return;
            }
        } else {
            self.len += 1;
        }
        let mut i = self.len - 1;
        while i > 0 && order(&item, &self.best[i - 1]).is_lt() {
            self.best[i] = self.best[i - 1];
            i -= 1;
        }
        self.best[i] = item;
    }

    /// Whether no pair of squared distance `lower` or more can be kept any more.
    fn cannot_take(&self, lower: f64) -> bool {
        self.len == FALLBACK_STARTS && lower > self.best[FALLBACK_STARTS - 1].0
    }

    fn best(&self) -> &[(f64, [f64; 2])] {
        &self.best[..self.len]
    }
}

/// Ranking of candidate solutions: exact ones by distance to L, others by residual.
fn rank(solution: &Solution, target: [f64; 2]) -> (f64, f64) {
    let d2 = (solution.point[0] - target[0]).powi(2) + (solution.point[1] - target[1]).powi(2);
    let r = if solution.residual <= EXACT_RESIDUAL {
        0.0
    } else {
        solution.residual
    };
    (r, d2)
}

/// Replaces `best` by `candidate` when it ranks strictly better ([`rank`]): of equally ranked
/// candidates the first found (in the search's order) stays.
fn keep_better(best: &mut Option<Solution>, candidate: Solution, target: [f64; 2]) {
    let better = match best {
        None => true,
        Some(current) => rank(&candidate, target) < rank(current, target),
    };
    if better {
        *best = Some(candidate);
    }
}

/// Inclusive index range `[lo, hi]` of `centre +- reach` clipped to `0..n`.
fn window(centre: f64, reach: f64, n: usize) -> (usize, usize) {
    let last = (n - 1) as f64;
    let lo = (centre - reach).floor().clamp(0.0, last) as usize;
    let hi = (centre + reach).ceil().clamp(0.0, last) as usize;
    (lo, hi)
}

/// The pixels `x_lo..=x_hi`, `y_lo..=y_hi` within `L +- (bound + margin)` (clipped to the
/// field) that a search reads, and its last cells (a one-pixel window has the degenerate cell
/// of its pixel).
struct SearchWindow {
    x_lo: usize,
    x_hi: usize,
    y_lo: usize,
    y_hi: usize,
    cell_x_hi: usize,
    cell_y_hi: usize,
}

impl SearchWindow {
    fn new(field: &DisplacementField, target: [f64; 2], margin: f64) -> Self {
        let bound = field.bound();
        let (x_lo, x_hi) = window(target[0], bound[0] + margin, field.width());
        let (y_lo, y_hi) = window(target[1], bound[1] + margin, field.height());
        let last_cell = |lo: usize, hi: usize| if hi > lo { hi - 1 } else { lo };
        SearchWindow {
            x_lo,
            x_hi,
            y_lo,
            y_hi,
            cell_x_hi: last_cell(x_lo, x_hi),
            cell_y_hi: last_cell(y_lo, y_hi),
        }
    }
}

/// An exact preimage of `target` found by Newton's method on the bilinear map from `target`
/// itself (each step in the cell holding the current point, whose closed-form roots are tried
/// first), or None when it does not converge within [`NEWTON_STEPS`] cells. Only its distance
/// to the target is used ([`solve`]), never its bits.
fn nearby_root(field: &DisplacementField, target: [f64; 2]) -> Option<[f64; 2]> {
    let (w, h) = (field.width(), field.height());
    if w < 2 || h < 2 {
        return None;
    }
    let (x_last, y_last) = ((w - 1) as f64, (h - 1) as f64);
    let mut q = [target[0].clamp(0.0, x_last), target[1].clamp(0.0, y_last)];
    for _ in 0..NEWTON_STEPS {
        // q is finite and inside the domain: truncation is the floor.
        let (x0, y0) = ((q[0] as usize).min(w - 2), (q[1] as usize).min(h - 2));
        let cell = Cell::new(field, x0, y0);
        if cell.may_contain(target) {
            for root in cell.closed_form_roots(target) {
                let (st, residual) = cell.refine(root, target);
                if residual <= EXACT_RESIDUAL {
                    return Some(cell.point(st[0], st[1]));
                }
            }
        }
        let (s, t) = (q[0] - x0 as f64, q[1] - y0 as f64);
        let r = cell.offset(s, t, target);
        let js = [cell.a[0] + cell.c[0] * t, cell.a[1] + cell.c[1] * t];
        let jt = [cell.b[0] + cell.c[0] * s, cell.b[1] + cell.c[1] * s];
        let det = cross(js, jt);
        if det == 0.0 || !det.is_finite() {
            return None;
        }
        let step = [
            (jt[0] * r[1] - jt[1] * r[0]) / det,
            (js[1] * r[0] - js[0] * r[1]) / det,
        ];
        let next = [
            (q[0] + step[0]).clamp(0.0, x_last),
            (q[1] + step[1]).clamp(0.0, y_last),
        ];
        if !(next[0].is_finite() && next[1].is_finite()) || next == q {
            return None;
        }
        q = next;
    }
    None
}

/// Offers `cell`'s point refined from `start` to `best` ([`keep_better`]).
fn consider(cell: &Cell, start: [f64; 2], target: [f64; 2], best: &mut Option<Solution>) {
    let (st, residual) = cell.refine(start, target);
    let candidate = Solution {
        point: cell.point(st[0], st[1]),
        residual,
    };
    keep_better(best, candidate, target);
}

/// The best candidate of the cells `x_lo..=cell_x_hi` x `y_lo..=cell_y_hi` ([`rank`]; of equal
/// ones the first in the search's order): the closed-form roots of every cell whose corner
/// images may hold the target, polished, and the centre refined where a cell has none.
fn best_of_cells(
    field: &DisplacementField,
    tiles: &TileBounds,
    target: [f64; 2],
    (x_lo, cell_x_hi): (usize, usize),
    (y_lo, cell_y_hi): (usize, usize),
) -> Option<Solution> {
    let mut best: Option<Solution> = None;
    let consider = |cell: &Cell, st, best: &mut _| consider(cell, st, target, best);
    let mut candidates = CellFilter::new(field, target, x_lo, cell_x_hi);
    let (columns, rows) = (tiles.columns, tiles.boxes.len() / tiles.columns);
    for ty in tile_of(y_lo, rows)..=tile_of(cell_y_hi, rows) {
        let (first_row, last_row) = tile_span(ty, rows, y_lo, cell_y_hi);
        for tx in tile_of(x_lo, columns)..=tile_of(cell_x_hi, columns) {
            if !tiles.may_contain(tx, ty, target) {
                continue;
            }
            let (first, last) = tile_span(tx, columns, x_lo, cell_x_hi);
            for y0 in first_row..=last_row {
                candidates.advance(y0, first, last);
                for x0 in first..=last {
                    if !candidates.may_contain(x0) {
                        continue;
                    }
                    let cell = Cell::new(field, x0, y0);
                    if !cell.may_contain(target) {
                        continue;
                    }
                    let roots = cell.closed_form_roots(target);
                    if roots.is_empty() {
                        consider(&cell, [0.5, 0.5], &mut best);
                    }
                    for root in roots {
                        consider(&cell, root, &mut best);
                    }
                }
            }
        }
    }
    best
}

/// Cells `lo..=hi` of one axis of a window, narrowed to those holding a point within `reach`
/// of `centre`; None when none is left. Every cell left out lies more than `reach` away.
fn cells_within(centre: f64, reach: f64, (lo, hi): (usize, usize)) -> Option<(usize, usize)> {
    // Cell c spans [c, c + 1]: beyond reach when c + 1 < centre - reach or c > centre + reach.
    let first = (centre - reach).floor() - 1.0;
    let last = (centre + reach).floor();
    let first = if first > lo as f64 {
        first as usize
    } else {
        lo
    };
    let last = if last < hi as f64 { last as usize } else { hi };
    (last >= first && last >= lo && first <= hi).then_some((first, last))
}

/// Point of the domain minimising |p + d(p) - L|, searched within `L +- (bound + margin)`;
/// `tiles` are the field's [`TileBounds`] ([`TileBounds::around`] this target and margin, or
/// [`TileBounds::new`]). `target` must be finite.
///
/// Exact preimages rank by their distance to L, so once [`nearby_root`] has found one at
/// distance r, only the cells within `r +` [`NEAR_SLACK`] of L can hold a better one: those
/// are searched first, and their best is the answer of the whole window when it is exact (it
/// then lies within that reach, as the first root's cell is among them; every other cell lies
/// farther away and ranks strictly worse; the order among the cells searched is the whole
/// search's). Otherwise the whole window is searched.
pub fn solve(
    field: &DisplacementField,
    tiles: &TileBounds,
    target: [f64; 2],
    margin: f64,
) -> Solution {
    solve_within(field, tiles, target, margin, true)
}

/// [`solve`], with (`near`) or without the search of the cells near a first root.
fn solve_within(
    field: &DisplacementField,
    tiles: &TileBounds,
    target: [f64; 2],
    margin: f64,
    near: bool,
) -> Solution {
    let SearchWindow {
        x_lo,
        x_hi,
        y_lo,
        y_hi,
        cell_x_hi,
        cell_y_hi,
    } = SearchWindow::new(field, target, margin);
    if let Some(root) = near.then(|| nearby_root(field, target)).flatten() {
        let reach = squared_distance(root, target).sqrt() + NEAR_SLACK;
        let xs = cells_within(target[0], reach, (x_lo, cell_x_hi));
        let ys = cells_within(target[1], reach, (y_lo, cell_y_hi));
        if let (Some(xs), Some(ys)) = (xs, ys) {
            // The first root's cell is among these and gives the same candidate here (the
            // same cell arithmetic), so an exact best lies within the reach.
            if let Some(found) = best_of_cells(field, tiles, target, xs, ys) {
                if found.residual <= EXACT_RESIDUAL {
                    return found;
                }
            }
        }
    }
    let mut best = best_of_cells(field, tiles, target, (x_lo, cell_x_hi), (y_lo, cell_y_hi));
    let consider = |cell: &Cell, st, best: &mut _| consider(cell, st, target, best);
    if let Some(found) = best {
        if found.residual <= EXACT_RESIDUAL {
            return found;
        }
    }
    // No exact root: the minimum lies inside a cell (a stationary point) or on a grid
    // segment, where the map is linear. Rank the pixels and the closest points of the grid
    // segments of the window, and refine the cells around the best of them.
    // The pixels are taken a tile at a time, nearest tile first (by the distance of its box
    // of images to L), and the tiles that cannot hold a better start than the worst kept one
    // are skipped: the starts are those of a scan of the whole window, in any order.
    let (columns, rows) = (tiles.columns, tiles.boxes.len() / tiles.columns);
    let mut order: Vec<(f64, usize, usize)> = Vec::new();
    for ty in tile_of(y_lo, rows)..=tile_of(y_hi, rows) {
        for tx in tile_of(x_lo, columns)..=tile_of(x_hi, columns) {
            order.push((tiles.squared_distance(tx, ty, target), tx, ty));
        }
    }
    order.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.2.cmp(&b.2)).then(a.1.cmp(&b.1)));
    let mut starts = Starts::default();
    for (lower, tx, ty) in order {
        if starts.cannot_take(lower) {
            break;
        }
        let ((first_row, last_row), (first, last)) = (
            tile_span(ty, rows, y_lo, y_hi),
            tile_span(tx, columns, x_lo, x_hi),
        );
        for y in first_row..=last_row {
            for x in first..=last {
                let p = field.source(x, y);
                starts.offer(squared_distance(p, target), [x as f64, y as f64]);
                for (nx, ny) in [(x + 1, y), (x, y + 1)] {
                    if nx > x_hi || ny > y_hi {
                        continue;
                    }
                    if let Some((u, r2)) = segment_closest(p, field.source(nx, ny), target) {
                        let point = [
                            x as f64 + u * (nx - x) as f64,
                            y as f64 + u * (ny - y) as f64,
                        ];
                        starts.offer(r2, point);
                    }
                }
            }
        }
    }
    for &(r2, point) in starts.best() {
        keep_better(
            &mut best,
            Solution {
                point,
                residual: r2.sqrt(),
            },
            target,
        );
        // The (up to four) cells holding the point, refined from it.
        let (fx, fy) = (point[0] as usize, point[1] as usize);
        for x0 in [fx.saturating_sub(1), fx] {
            for y0 in [fy.saturating_sub(1), fy] {
                if x0 + 1 >= field.width().max(2) || y0 + 1 >= field.height().max(2) {
                    continue;
                }
                let cell = Cell::new(field, x0, y0);
                let local = |k: usize, origin: usize| {
                    let offset = point[k] - origin as f64;
                    (0.0..=1.0)
                        .contains(&offset)
                        .then_some(offset.min(cell.size[k]))
                };
                if let (Some(s), Some(t)) = (local(0, x0), local(1, y0)) {
                    consider(&cell, [s, t], &mut best);
                }
            }
        }
    }
    best.unwrap_or(Solution {
        point: [x_lo as f64, y_lo as f64],
        residual: f64::INFINITY,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::parallel::Executor;
    use crate::rng::{sample_impulses, PortableRng};

    /// The unit cell at the origin with corner image (2, 3) and terms a, b, c.
    fn unit_cell(a: [f64; 2], b: [f64; 2], c: [f64; 2]) -> Cell {
        Cell {
            origin: [0.0, 0.0],
            size: [1.0, 1.0],
            p00: [2.0, 3.0],
            a,
            b,
            c,
        }
    }

    /// Whether `roots` hold the cell point (s, t) to 1e-12.
    fn holds_root(roots: &[[f64; 2]], s: f64, t: f64) -> bool {
        roots
            .iter()
            .any(|r| (r[0] - s).abs() < 1e-12 && (r[1] - t).abs() < 1e-12)
    }

    fn forward(field: &DisplacementField, p: [f64; 2]) -> [f64; 2] {
        // Bilinear P(p) = p + d(p).
        let (x0, y0) = (p[0].floor() as usize, p[1].floor() as usize);
        let cell = Cell::new(field, x0.min(field.width() - 2), y0.min(field.height() - 2));
        let s = p[0] - cell.origin[0];
        let t = p[1] - cell.origin[1];
        cell.offset(s, t, [0.0, 0.0])
    }

    #[test]
    fn candidates_rank_exact_ones_by_distance_and_ties_keep_the_first() {
        let target = [5.0, 5.0];
        let at = |x: f64, residual: f64| Solution {
            point: [x, 5.0],
            residual,
        };
        let mut best = None;
        let mut offer = |candidate: Solution| {
            keep_better(&mut best, candidate, target);
            best.expect("a candidate").point[0]
        };
        assert_eq!(offer(at(6.0, 0.0)), 6.0);
        // As near and as exact: the first stays.
        assert_eq!(offer(at(4.0, 0.0)), 6.0);
        // Exact ones by distance only: farther loses, nearer wins with a larger exact residual.
        assert_eq!(offer(at(7.0, 0.0)), 6.0);
        assert_eq!(offer(at(5.5, EXACT_RESIDUAL)), 5.5);
        // An inexact one loses to any exact one, even at the target itself.
        assert_eq!(offer(at(5.0, 2.0 * EXACT_RESIDUAL)), 5.5);
    }

    #[test]
    fn tile_boxes_contain_the_exact_corner_image_boxes() {
        // Small and large coordinates (f32 sums round there), wide and tall grids.
        for (seed, (h, w, scale)) in [(40, 37, 3.0f32), (3, 70_001, 9000.0), (33, 2, 0.5)]
            .into_iter()
            .enumerate()
        {
            let mut rng = PortableRng::new(seed as u64);
            let mut shift = || ((rng.next_f64() - 0.5) * 2.0) as f32 * scale;
            let dx: Vec<f32> = (0..h * w).map(|_| shift()).collect();
            let dy: Vec<f32> = (0..h * w).map(|_| shift()).collect();
            let field = DisplacementField::from_arrays(h, w, &dx, &dy).unwrap();
            let tiles = TileBounds::new(&field).unwrap();
            let tile_rows = tiles.boxes.len() / tiles.columns;
            for (i, b) in tiles.boxes.iter().enumerate() {
                let (tx, ty) = (i % tiles.columns, i / tiles.columns);
                // Corner pixels of the tile's cells; the last tile also holds the last pixel.
                let end = |t: usize, count: usize, n: usize| {
                    if t + 1 == count {
                        n - 1
                    } else {
                        (t * TILE + TILE).min(n - 1)
                    }
                };
                for y in ty * TILE..=end(ty, tile_rows, h) {
                    for x in tx * TILE..=end(tx, tiles.columns, w) {
                        let [px, py] = field.source(x, y);
                        let inside = b[0] <= px && px <= b[1] && b[2] <= py && py <= b[3];
                        assert!(
                            inside,
                            "pixel ({x}, {y}) maps to ({px}, {py}) outside {b:?}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn searching_near_a_first_root_gives_the_whole_windows_solution() {
        // Smooth fields, folding ones (several preimages per target, where the nearest must
        // win), tiny and one-pixel-wide ones; targets inside, at the edges and outside. The
        // near search must return exactly what the whole window's search returns, and take
        // the near path for most targets of a smooth field (or it saves nothing).
        let mut rng = PortableRng::new(21);
        let mut near_taken = 0usize;
        for (seed, (h, w, n, alpha, sigma)) in [
            (224usize, 224usize, 3usize, 500.0, 40.0),
            (60, 80, 6, 400.0, 8.0),
            (40, 37, 8, 900.0, 5.0),
            (50, 50, 12, 2000.0, 6.0),
            (9, 12, 3, 60.0, 2.0),
            (2, 30, 2, 40.0, 3.0),
            (1, 50, 3, 40.0, 4.0),
            (30, 1, 3, 40.0, 4.0),
        ]
        .into_iter()
        .enumerate()
        {
            for repeat in 0..10u64 {
                let imp = sample_impulses(h, w, n, alpha, seed as u64 * 100 + repeat).unwrap();
                let field =
                    DisplacementField::from_impulses(h, w, &imp, alpha, sigma, &Executor::Serial)
                        .unwrap();
                let tiles = TileBounds::new(&field).unwrap();
                for _ in 0..40 {
                    let target = [
                        rng.next_f64() * (w as f64 + 6.0) - 3.0,
                        rng.next_f64() * (h as f64 + 6.0) - 3.0,
                    ];
                    let whole = solve_within(&field, &tiles, target, 2.0, false);
                    assert_eq!(
                        solve(&field, &tiles, target, 2.0),
                        whole,
                        "{h} x {w} seed {seed}/{repeat}: {target:?}"
                    );
                    if seed == 0 && nearby_root(&field, target).is_some() {
                        near_taken += 1;
                    }
                }
            }
        }
        assert!(
            near_taken >= 250,
            "near path taken for {near_taken} of 400 targets"
        );
    }

    #[test]
    fn fallback_starts_are_the_smallest_pairs_in_order_whatever_the_offering_order() {
        let mut rng = PortableRng::new(2);
        for count in [0usize, 1, 5, 8, 9, 40, 300] {
            // Few distinct distances, so ties are broken by y and x.
            let pairs: Vec<(f64, [f64; 2])> = (0..count)
                .map(|_| {
                    let r2 = (rng.next_f64() * 6.0).floor();
                    (r2, [(rng.next_f64() * 5.0).floor(), rng.next_f64()])
                })
                .collect();
            let mut sorted = pairs.clone();
            sorted.sort_by(|a, b| {
                a.0.total_cmp(&b.0)
                    .then(a.1[1].total_cmp(&b.1[1]))
                    .then(a.1[0].total_cmp(&b.1[0]))
            });
            sorted.truncate(FALLBACK_STARTS);
            for reverse in [false, true] {
                let mut starts = Starts::default();
                let order: Vec<_> = if reverse {
                    pairs.iter().rev().collect()
                } else {
                    pairs.iter().collect()
                };
                for &(r2, point) in order {
                    starts.offer(r2, point);
                }
                assert_eq!(starts.best(), &sorted[..], "{count} pairs");
            }
        }
    }

    #[test]
    fn nearby_roots_are_preimages() {
        let imp = sample_impulses(120, 100, 3, 500.0, 4).unwrap();
        let field =
            DisplacementField::from_impulses(120, 100, &imp, 500.0, 30.0, &Executor::Serial)
                .unwrap();
        let mut rng = PortableRng::new(3);
        let mut found = 0;
        for _ in 0..200 {
            let target = [rng.next_f64() * 99.0, rng.next_f64() * 119.0];
            if let Some(p) = nearby_root(&field, target) {
                let image = forward(&field, p);
                assert!(
                    squared_distance(image, target).sqrt() <= 1e-6,
                    "{target:?}: {p:?}"
                );
                found += 1;
            }
        }
        assert!(found >= 150, "{found} of 200");
    }

    #[test]
    fn tile_pruning_does_not_change_the_solution() {
        // The exact search and the fallback's ranking of the window (tiles nearest first,
        // stopped at the first tile that cannot hold a better start) skip tiles by their
        // boxes; with no box computed nothing is skipped.
        let mut rng = PortableRng::new(5);
        let mut fallbacks = 0;
        for seed in 0..20u64 {
            let (h, w) = (
                20 + (seed as usize * 7) % 50,
                17 + (seed as usize * 11) % 60,
            );
            let imp = sample_impulses(h, w, 4, 90.0, seed).unwrap();
            let field =
                DisplacementField::from_impulses(h, w, &imp, 90.0, 6.0, &Executor::Serial).unwrap();
            let tiles = TileBounds::new(&field).unwrap();
            let everything = TileBounds {
                columns: tiles.columns,
                boxes: vec![EVERYWHERE; tiles.boxes.len()],
            };
            for _ in 0..40 {
                // Targets inside and outside the frame (whose search ends in the fallback).
                let target = [
                    rng.next_f64() * (w as f64 + 30.0) - 15.0,
                    rng.next_f64() * (h as f64 + 30.0) - 15.0,
                ];
                let pruned = solve(&field, &tiles, target, 2.0);
                let full = solve(&field, &everything, target, 2.0);
                assert_eq!(pruned, full, "seed {seed} target {target:?}");
                fallbacks += usize::from(full.residual > EXACT_RESIDUAL);
            }
        }
        assert!(fallbacks >= 200, "{fallbacks} of 800 searches fell back");
    }

    /// The same grid without its separable form (as a field from arrays).
    fn grid_only(field: &DisplacementField) -> DisplacementField {
        let (h, w) = (field.height(), field.width());
        DisplacementField::from_arrays(h, w, &field.plane(0).unwrap(), &field.plane(1).unwrap())
            .unwrap()
    }

    /// The corner pixels of tile `(tx, ty)`'s cells, as `TileBounds` covers them.
    fn tile_pixels(tiles: &TileBounds, i: usize, h: usize, w: usize) -> Vec<(usize, usize)> {
        let (tx, ty) = (i % tiles.columns, i / tiles.columns);
        let rows = tiles.boxes.len() / tiles.columns;
        let end = |t: usize, count: usize, n: usize| {
            if t + 1 == count {
                n - 1
            } else {
                (t * TILE + TILE).min(n - 1)
            }
        };
        let xs = tx * TILE..=end(tx, tiles.columns, w);
        (ty * TILE..=end(ty, rows, h))
            .flat_map(|y| xs.clone().map(move |x| (x, y)))
            .collect()
    }

    #[test]
    fn separable_tile_boxes_hold_every_corner_image_and_stay_near_the_grid_boxes() {
        // The separable boxes (interval arithmetic on the factors) of fields of impulses:
        // the paper's, a rough one, impulses far outside, huge values (large sums, where
        // float32 rounds by whole units), one-pixel rows and columns. Every tile's corner
        // images must lie in its box (a box that misses one skips a tile holding a root);
        // and the boxes must stay close to the grid's own (no test above fails on boxes that
        // are merely the whole plane). Kills: a dropped term, the products of the wrong
        // range ends, rows and columns swapped, a sign lost.
        for (seed, (h, w, n, alpha, sigma, scale)) in [
            (224usize, 224usize, 3usize, 500.0, 40.0, 1.0f64),
            (130, 150, 8, 300.0, 10.0, 1.0),
            (40, 37, 5, 50.0, 3.0, -1.0),
            (20, 300, 2, 2.0e6, 30.0, 1.0),
            (1, 70, 3, 20.0, 4.0, 1.0),
            (50, 1, 3, 20.0, 4.0, 1.0),
        ]
        .into_iter()
        .enumerate()
        {
            let mut imp = sample_impulses(h, w, n, alpha, seed as u64).unwrap();
            for (p, v) in imp.points.iter_mut().zip(&mut imp.values) {
                if scale < 0.0 {
                    // Impulses far outside the frame.
                    *p = [p[0] * 3.0 - w as f64, p[1] * 3.0 - h as f64];
                }
                *v = [v[0] * scale.abs(), -v[1] * scale.abs()];
            }
            let field =
                DisplacementField::from_impulses(h, w, &imp, alpha, sigma, &Executor::Serial)
                    .unwrap();
            let separable = field
                .separable()
                .expect("a field of impulses keeps its form");
            let grid = TileBounds::new(&grid_only(&field)).unwrap();
            let all = vec![true; grid.boxes.len()];
            let tiles = TileBounds::build_separable(separable, &all).unwrap();
            assert_eq!(tiles.columns, grid.columns);
            let mut excess = 0.0f64;
            for (i, (b, g)) in tiles.boxes.iter().zip(&grid.boxes).enumerate() {
                for (x, y) in tile_pixels(&tiles, i, h, w) {
                    let [px, py] = field.source(x, y);
                    assert!(
                        b[0] <= px && px <= b[1] && b[2] <= py && py <= b[3],
                        "{h} x {w}: pixel ({x}, {y}) maps to ({px}, {py}) outside {b:?}"
                    );
                }
                let side =
                    |k: usize, v: f64| (v - g[k]) * if k.is_multiple_of(2) { -1.0 } else { 1.0 };
                excess += (0..4).map(|k| side(k, b[k])).fold(0.0, f64::max);
            }
            let mean = excess / tiles.boxes.len() as f64;
            let reach = separable.displacement_bounds(
                &vec![(0.0, 1.0); n],
                &vec![(0.0, alpha / (2.0 * std::f64::consts::PI * sigma * sigma)); n],
            );
            let spread =
                f64::from(reach[0][1] - reach[0][0]).max(f64::from(reach[1][1] - reach[1][0]));
            // Each side of a box is past the grid's by at most the terms' variation over the
            // tile: a small fraction of the field's whole range.
            assert!(
                mean <= 0.25 * spread + 1e-3,
                "{h} x {w}: mean excess {mean} of {spread}"
            );
        }
    }

    #[test]
    fn tiles_around_targets_are_those_of_every_tile_and_solve_alike() {
        // Fields smaller and larger than the windows, targets inside, near the edges, outside
        // and NaN: for a grid without a separable form the computed boxes are bit-identical
        // to `new`'s; for a field of impulses they are the separable ones; the tiles a window
        // meets are all computed, and the solutions are identical to those of `new`'s boxes.
        let mut rng = PortableRng::new(8);
        for (seed, (h, w, alpha, sigma)) in [
            (5usize, 160usize, 60.0, 8.0),
            (90, 7, 40.0, 6.0),
            (130, 150, 500.0, 40.0),
            (1, 40, 20.0, 5.0),
            (35, 1, 20.0, 5.0),
        ]
        .into_iter()
        .enumerate()
        {
            let imp = sample_impulses(h, w, 3, alpha, seed as u64).unwrap();
            let impulses =
                DisplacementField::from_impulses(h, w, &imp, alpha, sigma, &Executor::Serial)
                    .unwrap();
            let grid = grid_only(&impulses);
            let every = TileBounds::new(&grid).unwrap();
            let separable = TileBounds::build_separable(
                impulses.separable().unwrap(),
                &vec![true; every.boxes.len()],
            )
            .unwrap();
            for (field, reference) in [(&grid, &every), (&impulses, &separable)] {
                for count in [0, 1, 3, 8] {
                    let mut targets: Vec<[f64; 2]> = (0..count)
                        .map(|_| {
                            [
                                rng.next_f64() * (w as f64 + 20.0) - 10.0,
                                rng.next_f64() * (h as f64 + 20.0) - 10.0,
                            ]
                        })
                        .collect();
                    targets.push([f64::NAN, 3.0]);
                    let margin = 2.0;
                    let around = TileBounds::around(field, &targets, margin).unwrap();
                    assert_eq!(around.columns, every.columns);
                    let computed = |i: usize| around.boxes[i] != EVERYWHERE;
                    for (i, (a, e)) in around.boxes.iter().zip(&reference.boxes).enumerate() {
                        if computed(i) {
                            assert_eq!(a, e, "{h} x {w}: tile {i}");
                        }
                    }
                    let rows = every.boxes.len() / every.columns;
                    for &target in targets.iter().filter(|t| t[0].is_finite()) {
                        let win = SearchWindow::new(field, target, margin);
                        for ty in tile_of(win.y_lo, rows)..=tile_of(win.cell_y_hi, rows) {
                            for tx in tile_of(win.x_lo, every.columns)
                                ..=tile_of(win.cell_x_hi, every.columns)
                            {
                                assert!(computed(ty * every.columns + tx), "{h} x {w}: {target:?}");
                            }
                        }
                        assert_eq!(
                            solve(field, &around, target, margin),
                            solve(field, &every, target, margin),
                            "{h} x {w}: {target:?}"
                        );
                    }
                    if count == 0 {
                        assert!((0..around.boxes.len()).all(|i| !computed(i)));
                    }
                }
            }
        }
    }

    #[test]
    fn residual_is_tiny_on_random_smooth_fields() {
        let mut rng = PortableRng::new(11);
        for seed in 0..20u64 {
            let (h, w) = (120, 90);
            let imp = sample_impulses(h, w, 3, 150.0, seed).unwrap();
            let field =
                DisplacementField::from_impulses(h, w, &imp, 150.0, 25.0, &Executor::Serial)
                    .unwrap();
            for _ in 0..10 {
                let p = [
                    rng.next_f64() * (w - 1) as f64,
                    rng.next_f64() * (h - 1) as f64,
                ];
                let target = forward(&field, p);
                let sol = solve(&field, &TileBounds::new(&field).unwrap(), target, 2.0);
                assert!(
                    sol.residual <= 1e-3,
                    "seed {seed}: residual {}",
                    sol.residual
                );
                let back = forward(&field, sol.point);
                let err = ((back[0] - target[0]).powi(2) + (back[1] - target[1]).powi(2)).sqrt();
                assert!(err <= 1e-3, "seed {seed}: forward error {err}");
            }
        }
    }

    #[test]
    fn without_a_root_the_fallback_comes_within_a_fortieth_pixel_of_the_true_minimum() {
        // Random 7 x 8 fields of large displacements (folds; most targets in and around the
        // frame have no exact preimage) against the least |P(p) - L| over every cell sampled
        // at 1/60 px. The fallback refines the best few pixels and segment points to local
        // minima: here 8 of its 227 cases end above the sampled minimum, at most 0.014 px.
        // Returning the main search's inexact best (skipping the fallback) ends 2.3 px above
        // it, refining no cell 0.05 px.
        let mut rng = PortableRng::new(3);
        let (h, w) = (7usize, 8usize);
        let mut fallbacks = 0;
        for case in 0..400 {
            let mut shift = || ((rng.next_f64() - 0.5) * 5.0) as f32;
            let (dx, dy): (Vec<f32>, Vec<f32>) = (0..h * w).map(|_| (shift(), shift())).unzip();
            let field = DisplacementField::from_arrays(h, w, &dx, &dy).unwrap();
            let target = [rng.next_f64() * 12.0 - 2.0, rng.next_f64() * 11.0 - 2.0];
            let sol = solve(&field, &TileBounds::new(&field).unwrap(), target, 2.0);
            if sol.residual <= EXACT_RESIDUAL {
                continue;
            }
            fallbacks += 1;
            // Cells nearest first by their corner box (which holds the cell's image, so its
            // distance bounds the cell's residuals from below); the rest are skipped.
            let mut cells: Vec<(f64, usize, usize)> = Vec::new();
            for y0 in 0..h - 1 {
                for x0 in 0..w - 1 {
                    let corners =
                        [(0, 0), (1, 0), (0, 1), (1, 1)].map(|(i, j)| field.source(x0 + i, y0 + j));
                    let gap = |k: usize| {
                        let v = corners.map(|c| c[k]);
                        let (lo, hi) = range4(v[0], v[1], v[2], v[3]);
                        (lo - target[k]).max(target[k] - hi).max(0.0)
                    };
                    cells.push((gap(0).hypot(gap(1)), x0, y0));
                }
            }
            cells.sort_by(|a, b| a.0.total_cmp(&b.0));
            let n = 60;
            let mut least = f64::INFINITY;
            for (bound, x0, y0) in cells {
                if bound >= least {
                    break;
                }
                for i in 0..=n {
                    for j in 0..=n {
                        let p = [
                            x0 as f64 + i as f64 / n as f64,
                            y0 as f64 + j as f64 / n as f64,
                        ];
                        least = least.min(squared_distance(forward(&field, p), target).sqrt());
                    }
                }
            }
            assert!(
                sol.residual <= least + 0.025,
                "case {case}: residual {} vs the sampled minimum {least}",
                sol.residual
            );
        }
        assert_eq!(fallbacks, 227);
    }

    #[test]
    fn zero_field_gives_the_target_and_outside_is_far() {
        let field = DisplacementField::from_arrays(10, 12, &[0.0; 120], &[0.0; 120]).unwrap();
        let sol = solve(&field, &TileBounds::new(&field).unwrap(), [3.25, 7.5], 2.0);
        assert!((sol.point[0] - 3.25).abs() < 1e-9 && (sol.point[1] - 7.5).abs() < 1e-9);
        let sol = solve(&field, &TileBounds::new(&field).unwrap(), [-5.0, 4.0], 2.0);
        assert!((sol.residual - 5.0).abs() < 1e-9);
        assert!(sol.point[0] == 0.0 && (sol.point[1] - 4.0).abs() < 1e-9);
    }

    #[test]
    fn refine_solves_a_sheared_affine_cell_to_rounding() {
        // An affine cell (c = 0) with a strongly sheared Jacobian: Gauss-Newton with the
        // exact 2x2 inverse lands on the root in one step; a wrong determinant only creeps.
        let cell = Cell {
            origin: [0.0, 0.0],
            size: [1.0, 1.0],
            p00: [0.0, 0.0],
            a: [1.0, 0.9],
            b: [0.9, 1.0],
            c: [0.0, 0.0],
        };
        let (s, t) = (0.3, 0.6);
        let target = [s * 1.0 + t * 0.9, s * 0.9 + t * 1.0];
        let ([rs, rt], residual) = cell.refine([1.0, 0.0], target);
        assert!(residual < 1e-12, "residual {residual}");
        assert!((rs - s).abs() < 1e-9 && (rt - t).abs() < 1e-9, "{rs} {rt}");
    }

    #[test]
    fn closed_form_roots_of_affine_and_bilinear_cells_are_exact() {
        // The quadratic's linear case (c = 0) and a true bilinear cell (c != 0): each root
        // found maps back onto the target, and the known preimage is among them.
        let affine = [[1.0, 0.2], [0.3, 1.0], [0.0, 0.0]];
        let bilinear = [[1.0, 0.2], [0.3, 1.0], [0.4, -0.3]];
        for [a, b, c] in [affine, bilinear] {
            let cell = unit_cell(a, b, c);
            let (s, t) = (0.35, 0.7);
            let target = cell.offset(s, t, [0.0, 0.0]);
            let roots = cell.closed_form_roots(target);
            assert!(holds_root(&roots, s, t), "{roots:?}");
            for [rs, rt] in roots {
                let r = cell.offset(rs, rt, target);
                assert!(r[0].abs().max(r[1].abs()) < 1e-12, "{r:?}");
            }
            // Gauss-Newton from the far corner reaches the same point.
            let ([rs, rt], residual) = cell.refine([1.0, 0.0], target);
            assert!(residual < 1e-12 && (rs - s).abs() < 1e-9 && (rt - t).abs() < 1e-9);
        }
    }

    #[test]
    fn uniform_shift_is_inverted() {
        let (h, w) = (20, 30);
        let field = DisplacementField::uniform(h, w, 2.5, -1.25);
        let sol = solve(&field, &TileBounds::new(&field).unwrap(), [10.0, 10.0], 2.0);
        assert!((sol.point[0] - 7.5).abs() < 1e-9 && (sol.point[1] - 11.25).abs() < 1e-9);
    }

    #[test]
    fn fold_returns_the_exact_preimage_nearest_to_the_landmark() {
        // A 1-D fold along x: P(x) = x + 25 sin(x / 6) is not monotone, so L = 30 has
        // several preimages; the solver must return the one nearest to L.
        let (h, w) = (3, 61);
        let dx: Vec<f32> = (0..h * w)
            .map(|i| (25.0 * ((i % w) as f64 / 6.0).sin()) as f32)
            .collect();
        let field = DisplacementField::from_arrays(h, w, &dx, &vec![0.0; h * w]).unwrap();
        let target = [30.0, 1.0];
        // Crossings of the piecewise-linear P(x) - 30 on row 1, in closed form per cell.
        let p = |x: usize| x as f64 + dx[w + x] as f64 - target[0];
        let crossings: Vec<f64> = (0..w - 1)
            .filter(|&x| p(x) == 0.0 || (p(x) < 0.0) != (p(x + 1) < 0.0))
            .map(|x| x as f64 + p(x) / (p(x) - p(x + 1)))
            .collect();
        assert!(crossings.len() >= 3, "{crossings:?}");
        let nearest = crossings
            .iter()
            .copied()
            .min_by(|a, b| (a - 30.0).abs().total_cmp(&(b - 30.0).abs()))
            .unwrap();
        assert!((nearest - crossings[0]).abs() > 1.0);
        let sol = solve(&field, &TileBounds::new(&field).unwrap(), target, 2.0);
        assert!(sol.residual < 1e-6, "residual {}", sol.residual);
        assert!(
            (sol.point[0] - nearest).abs() < 1e-3,
            "{:?} vs {nearest}",
            sol.point
        );
        assert!((sol.point[1] - 1.0).abs() < 1e-9);
    }

    #[test]
    fn a_root_in_a_stretched_cell_beats_closer_decoys() {
        // dx depends on x only, dy = 0: column 20 maps to x = 15 and column 21 to x = 26, so
        // cell 20 (stretched 11x) holds the only preimage (20.5, 10.5) of L, and its grid
        // points map >= 0.5 px from L; columns 30..=37 all map to x = 20.6, so the vertical
        // segments between rows 10 and 11 pass 0.1 px from L without any cell covering it.
        // Only the tile and cell filters lead to the root: a local search from the closest
        // grid points (the fallback) stops at a residual of 0.1.
        let (h, w) = (20, 50);
        let column_dx = |x: usize| match x {
            20 => -5.0,
            21 => 5.0,
            30..=37 => 20.6 - x as f32,
            _ => 0.0,
        };
        let dx: Vec<f32> = (0..h * w).map(|i| column_dx(i % w)).collect();
        let field = DisplacementField::from_arrays(h, w, &dx, &vec![0.0; h * w]).unwrap();
        let target = [20.5, 10.5];
        let sol = solve(&field, &TileBounds::new(&field).unwrap(), target, 2.0);
        assert!(
            sol.residual < 1e-9,
            "residual {} at {:?}",
            sol.residual,
            sol.point
        );
        assert!(
            (sol.point[0] - 20.5).abs() < 1e-9 && (sol.point[1] - 10.5).abs() < 1e-9,
            "{:?}",
            sol.point
        );
    }

    #[test]
    fn solve_finds_the_nearest_root_of_a_search_over_every_cell() {
        // Rough random fields (folds everywhere): wherever some cell holds an exact root, solve
        // returns an exact root as near to L as the nearest root of an unfiltered search (the
        // closed-form roots of every cell, polished). The tile and cell filters only prune.
        let mut with_roots = 0;
        for seed in 0..150u64 {
            let mut rng = PortableRng::new(seed);
            let (h, w) = (6 + (seed % 5) as usize, 7 + (seed % 7) as usize);
            let scale = [0.5f64, 1.5, 3.0][(seed % 3) as usize];
            let mut shift = || ((rng.next_f64() - 0.5) * 2.0 * scale) as f32;
            let dx: Vec<f32> = (0..h * w).map(|_| shift()).collect();
            let dy: Vec<f32> = (0..h * w).map(|_| shift()).collect();
            let field = DisplacementField::from_arrays(h, w, &dx, &dy).unwrap();
            let tiles = TileBounds::new(&field).unwrap();
            for _ in 0..10 {
                let target = [
                    rng.next_f64() * (w - 1) as f64,
                    rng.next_f64() * (h - 1) as f64,
                ];
                let mut nearest = f64::INFINITY;
                for y0 in 0..h - 1 {
                    for x0 in 0..w - 1 {
                        let cell = Cell::new(&field, x0, y0);
                        for root in cell.closed_form_roots(target) {
                            let (st, residual) = cell.refine(root, target);
                            if residual <= EXACT_RESIDUAL {
                                nearest =
                                    nearest.min(squared_distance(cell.point(st[0], st[1]), target));
                            }
                        }
                    }
                }
                if nearest.is_infinite() {
                    continue;
                }
                with_roots += 1;
                let sol = solve(&field, &tiles, target, 1.0);
                let d2 = squared_distance(sol.point, target);
                assert!(
                    sol.residual <= EXACT_RESIDUAL && d2 <= nearest + 1e-9,
                    "seed {seed}, L {target:?}: {sol:?} at d2 {d2}, nearest root at d2 {nearest}"
                );
            }
        }
        assert!(with_roots > 500, "{with_roots} targets with roots");
    }

    #[test]
    fn minimum_on_a_frame_edge_segment_is_found() {
        // No preimage; the closest source lies between pixels of the edge x = 2 with residual
        // ~0.941 (the reference oracle's value; found by hypothesis).
        let alpha = 11.209982432795858;
        let imp = sample_impulses(38, 3, 2, alpha, 57579640157).unwrap();
        let field =
            DisplacementField::from_impulses(38, 3, &imp, alpha, 2.0, &Executor::Serial).unwrap();
        let sol = solve(&field, &TileBounds::new(&field).unwrap(), [0.75, 20.5], 2.0);
        assert!(sol.residual < 0.9412, "residual {}", sol.residual);
        assert_eq!(sol.point[0], 2.0);
    }

    #[test]
    fn one_pixel_windows_on_the_far_edges_are_searched() {
        // H - 1 and W - 1 multiples of TILE: the degenerate last cells open no new tile.
        let (h, w) = (TILE * 7 + 1, TILE * 10 + 2);
        let field = DisplacementField::uniform(h, w, 0.0, 0.0);
        let tiles = TileBounds::new(&field).unwrap();
        for target in [
            [3.0, (h - 1) as f64],
            [(w - 1) as f64, 5.0],
            [(w - 1) as f64, (h - 1) as f64],
        ] {
            let sol = solve(&field, &tiles, target, 0.0);
            assert_eq!(sol.point, target);
            assert!(sol.residual < 1e-12);
        }
    }

    #[test]
    fn single_row_and_column_images_work() {
        let field = DisplacementField::from_arrays(1, 5, &[1.0; 5], &[0.0; 5]).unwrap();
        let sol = solve(&field, &TileBounds::new(&field).unwrap(), [3.5, 0.0], 2.0);
        assert!((sol.point[0] - 2.5).abs() < 1e-9 && sol.residual < 1e-9);
        let field = DisplacementField::from_arrays(1, 1, &[0.0], &[0.0]).unwrap();
        let sol = solve(&field, &TileBounds::new(&field).unwrap(), [0.5, 0.0], 2.0);
        assert_eq!(sol.point, [0.0, 0.0]);
        assert!((sol.residual - 0.5).abs() < 1e-12);
    }

    #[test]
    fn off_grid_targets_report_their_true_distance_from_the_edge_segments() {
        // Zero field, targets 3 px beyond the right and bottom edges, half-way between two
        // pixels: no root, and the nearest image point is the middle of an edge segment. Kills
        // segment_closest's `p[0] + u * dir[0]` -> `+` (a vertical segment's closest point moved
        // by u, claiming residual 2.5 instead of 3: a landmark wrongly within max_residual).
        let field = DisplacementField::uniform(20, 20, 0.0, 0.0);
        let tiles = TileBounds::new(&field).unwrap();
        for (target, point) in [([22.0, 10.5], [19.0, 10.5]), ([10.5, 22.0], [10.5, 19.0])] {
            let sol = solve(&field, &tiles, target, 2.0);
            assert!((sol.residual - 3.0).abs() < 1e-12, "{target:?}: {sol:?}");
            let error = (sol.point[0] - point[0]).abs() + (sol.point[1] - point[1]).abs();
            assert!(error < 1e-9, "{target:?}: {sol:?}");
        }
    }

    #[test]
    fn tiles_count_cells_so_the_last_pixel_opens_no_tile() {
        // A side of n pixels has n - 1 cells (one degenerate cell for n = 1): TILE cells per
        // tile, and the last pixel's degenerate cell belongs to the last tile.
        for (n, tiles) in [
            (1, 1),
            (2, 1),
            (TILE, 1),
            (TILE + 1, 1),
            (TILE + 2, 2),
            (2 * TILE + 1, 2),
            (2 * TILE + 2, 3),
        ] {
            assert_eq!(tile_grid(n, 3), (tiles, 1), "width {n}");
            assert_eq!(tile_grid(3, n), (1, tiles), "height {n}");
        }
    }

    #[test]
    fn refine_reaches_the_root_of_unfolded_bilinear_cells_from_every_corner() {
        // Random bilinear cells (c != 0) whose Jacobian keeps its sign over the cell, a root
        // inside, Gauss-Newton from each corner: the exact Jacobian converges quadratically,
        // so 40 iterations reach the root to rounding. A wrong Jacobian term or line search
        // still descends but stalls or creeps (residuals 1e-9 to 0.4 after 40 iterations).
        let mut rng = PortableRng::new(7);
        let mut uniform = |lo: f64, hi: f64| lo + (hi - lo) * rng.next_f64();
        let mut cells = 0;
        while cells < 300 {
            let scale = [0.3, 1.0, 2.0][(uniform(0.0, 3.0) as usize).min(2)];
            let a = [
                1.0 + uniform(-0.25, 0.25) * scale,
                uniform(-0.5, 0.5) * scale,
            ];
            let b = [
                uniform(-0.5, 0.5) * scale,
                1.0 + uniform(-0.25, 0.25) * scale,
            ];
            let c = [uniform(-1.0, 1.0) * scale, uniform(-1.0, 1.0) * scale];
            let (s, t) = (uniform(0.05, 0.95), uniform(0.05, 0.95));
            let jacobian = |s: f64, t: f64| {
                (a[0] + c[0] * t) * (b[1] + c[1] * s) - (a[1] + c[1] * t) * (b[0] + c[0] * s)
            };
            let corners = [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]];
            if corners.iter().any(|&[u, v]| jacobian(u, v) <= 0.05) {
                continue;
            }
            cells += 1;
            let cell = Cell {
                origin: [0.0, 0.0],
                size: [1.0, 1.0],
                p00: [0.0, 0.0],
                a,
                b,
                c,
            };
            let target = cell.offset(s, t, [0.0, 0.0]);
            for start in corners {
                let ([rs, rt], residual) = cell.refine(start, target);
                assert!(
                    residual < 1e-12 && (rs - s).abs() < 1e-9 && (rt - t).abs() < 1e-9,
                    "a {a:?} b {b:?} c {c:?} root ({s}, {t}) from {start:?}: ({rs}, {rt}), {residual}"
                );
            }
        }
    }

    #[test]
    fn refine_solves_steep_cells_as_well_as_flat_ones() {
        // The damping is relative to the Jacobian's scale: the same bilinear cell stretched
        // from 1e-6 to 1e8 px per cell converges to the same parameters (a damping growing
        // with the square of that scale stalls at 1e6 px and stops half a cell away at 1e7;
        // one shrinking with it stops 0.65 away at 1e-6).
        for scale in [1e-6, 1e-3, 1.0, 1e3, 1e6, 1e7, 1e8] {
            let cell = Cell {
                origin: [0.0, 0.0],
                size: [1.0, 1.0],
                p00: [2.0 * scale, 3.0 * scale],
                a: [1.0 * scale, 0.2 * scale],
                b: [0.3 * scale, 1.0 * scale],
                c: [0.4 * scale, -0.3 * scale],
            };
            let (s, t) = (0.35, 0.7);
            let target = cell.offset(s, t, [0.0, 0.0]);
            let ([rs, rt], residual) = cell.refine([1.0, 0.0], target);
            assert!(
                residual <= 1e-12 * scale.max(1.0)
                    && (rs - s).abs() < 1e-9
                    && (rt - t).abs() < 1e-9,
                "scale {scale}: ({rs}, {rt}), residual {residual}"
            );
        }
    }

    #[test]
    fn tile_boxes_are_the_corner_image_boxes_up_to_float32_rounding() {
        // Containment alone passes for boxes that are too large (reading other rows or
        // columns, or widened by more than the rounding): each side must be the extreme of
        // the tile's own corner images, moved out by at most the float32 rounding bound.
        for (seed, (h, w, scale)) in [(40, 37, 3.0f32), (3, 70_001, 9000.0), (33, 2, 0.5)]
            .into_iter()
            .enumerate()
        {
            let mut rng = PortableRng::new(seed as u64 + 100);
            let mut shift = || ((rng.next_f64() - 0.5) * 2.0) as f32 * scale;
            let dx: Vec<f32> = (0..h * w).map(|_| shift()).collect();
            let dy: Vec<f32> = (0..h * w).map(|_| shift()).collect();
            let field = DisplacementField::from_arrays(h, w, &dx, &dy).unwrap();
            let tiles = TileBounds::new(&field).unwrap();
            let extent = h.max(w) as f64;
            for (i, b) in tiles.boxes.iter().enumerate() {
                let mut exact = [
                    f64::INFINITY,
                    f64::NEG_INFINITY,
                    f64::INFINITY,
                    f64::NEG_INFINITY,
                ];
                for (x, y) in tile_pixels(&tiles, i, h, w) {
                    let [px, py] = field.source(x, y);
                    exact = [
                        exact[0].min(px),
                        exact[1].max(px),
                        exact[2].min(py),
                        exact[3].max(py),
                    ];
                }
                for (k, (&side, &e)) in b.iter().zip(&exact).enumerate() {
                    let outwards = if k.is_multiple_of(2) {
                        e - side
                    } else {
                        side - e
                    };
                    let limit = 3.0 * f64::from(f32::EPSILON) * (e.abs() + extent);
                    assert!(
                        (0.0..=limit).contains(&outwards),
                        "{h} x {w}, tile {i}: side {k} of {b:?} is {outwards} outside {exact:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn a_tile_is_skipped_exactly_when_the_target_is_beyond_a_side_of_its_box() {
        // The solutions do not show a filter that skips too little (the cells are tested
        // again), so the predicate itself: inside or within the slack of every side it keeps
        // the tile, beyond any one side (the other coordinate inside) it skips it.
        let tiles = TileBounds {
            columns: 2,
            boxes: vec![EVERYWHERE, [0.0, 10.0, 20.0, 30.0]],
        };
        let slack = 0.5 * FILTER_SLACK;
        let beyond = 2.0 * FILTER_SLACK;
        for (target, kept) in [
            ([5.0, 25.0], true),
            ([-slack, 20.0 - slack], true),
            ([10.0 + slack, 30.0 + slack], true),
            ([-beyond, 25.0], false),
            ([10.0 + beyond, 25.0], false),
            ([5.0, 20.0 - beyond], false),
            ([5.0, 30.0 + beyond], false),
        ] {
            assert_eq!(tiles.may_contain(1, 0, target), kept, "{target:?}");
            assert!(tiles.may_contain(0, 0, target), "{target:?}");
        }
    }

    #[test]
    fn closed_form_roots_reach_the_edges_and_corners_of_the_cell() {
        // Targets on the images of the corners, edge midpoints and centre of axis-aligned
        // cells (b + c s with a zero component: t must come from the other, larger one) and
        // a sheared bilinear one: the closed form alone finds each (s, t), including s or t
        // exactly 0 or 1 (the acceptance interval reaches 1e-9 beyond both ends).
        let cells = [
            [[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]],
            [[1.0, 0.0], [0.0, 1.0], [0.5, 0.0]],
            [[1.0, 0.0], [0.0, 1.0], [0.0, -0.4]],
            [[1.0, 0.2], [0.3, 1.0], [0.4, -0.3]],
        ];
        // Each also transposed (x and y swapped), so that t comes from either equation.
        let swap = |[x, y]: [f64; 2]| [y, x];
        let transposed = cells.map(|cell| cell.map(swap));
        for [a, b, c] in cells.into_iter().chain(transposed) {
            let cell = unit_cell(a, b, c);
            for s in [0.0, 0.5, 1.0] {
                for t in [0.0, 0.5, 1.0] {
                    let target = cell.offset(s, t, [0.0, 0.0]);
                    let roots = cell.closed_form_roots(target);
                    assert!(
                        holds_root(&roots, s, t),
                        "a {a:?} b {b:?} c {c:?} ({s}, {t}): {roots:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn the_fallback_finds_the_middle_of_a_stretched_edge_segment() {
        // Column 20 maps to x = 15 and column 21 to x = 26 (dy = 0), the target lies 0.3 px
        // above the frame: no root, and the nearest image point is the middle of the edge
        // segment (20, 0)-(21, 0), whose end points map 5.5 px away. The eight best pixels lie
        // elsewhere (about 1.5-2.8 px), so only ranking the segment's own closest point finds
        // it; refining the cells around the best pixels stops at 1.5 px. Then with column 21
        // the last one (the segment ends on the search window's last column), and the same
        // transposed (a vertical segment, the target left of the frame).
        let stretch = |i: usize| match i {
            20 => -5.0,
            21 => 5.0,
            _ => 0.0,
        };
        for (vertical, n) in [(false, 40), (false, 22), (true, 40), (true, 22)] {
            let (h, w) = if vertical { (n, 20) } else { (20, n) };
            let (mut dx, mut dy) = (vec![0.0f32; h * w], vec![0.0f32; h * w]);
            for y in 0..h {
                for x in 0..w {
                    if vertical {
                        dy[y * w + x] = stretch(y);
                    } else {
                        dx[y * w + x] = stretch(x);
                    }
                }
            }
            let (target, point) = if vertical {
                ([-0.3, 20.5], [0.0, 20.5])
            } else {
                ([20.5, -0.3], [20.5, 0.0])
            };
            let field = DisplacementField::from_arrays(h, w, &dx, &dy).unwrap();
            let sol = solve(&field, &TileBounds::new(&field).unwrap(), target, 2.0);
            assert!((sol.residual - 0.3).abs() < 1e-9, "{target:?}: {sol:?}");
            let error = (sol.point[0] - point[0]).abs() + (sol.point[1] - point[1]).abs();
            assert!(error < 1e-9, "{target:?}: {sol:?}");
        }
    }

    #[test]
    fn a_cell_is_searched_exactly_when_the_target_is_in_its_corner_box() {
        // Corner images (2, 3), (3, 3.2), (2.3, 4), (3.7, 3.9): the box [2, 3.7] x [3, 4].
        // The cell filter before it lets through more (its slack is larger), so only the
        // predicate shows a test that is too wide or built from the wrong corners.
        let cell = unit_cell([1.0, 0.2], [0.3, 1.0], [0.4, -0.3]);
        let (x_mid, y_mid) = (2.85, 3.5);
        let sides = [(2.0, -1.0), (3.7, 1.0), (3.0, -1.0), (4.0, 1.0)];
        for (k, (v, o)) in sides.into_iter().enumerate() {
            let at = |offset: f64| {
                let u = v + o * offset;
                if k < 2 {
                    [u, y_mid]
                } else {
                    [x_mid, u]
                }
            };
            assert!(cell.may_contain(at(0.0)), "side {k} itself");
            assert!(cell.may_contain(at(-0.1)), "side {k}, inside");
            assert!(
                cell.may_contain(at(0.5 * BOX_SLACK)),
                "side {k}, in the slack"
            );
            assert!(!cell.may_contain(at(2.0 * BOX_SLACK)), "side {k}, beyond");
        }
    }

    #[test]
    fn the_cell_filter_passes_exactly_the_cells_whose_corner_box_holds_the_target() {
        // Cells the filter passes wrongly are tested again by Cell::may_contain, so the
        // solutions do not show a filter that passes too much: compare the filter itself with
        // the corner boxes (within FILTER_SLACK) of every cell, for windows and column ranges
        // starting anywhere (the last column's degenerate cell and the last row included),
        // and targets on, just inside and just beyond the corner images.
        let mut rng = PortableRng::new(3);
        for (h, w) in [(6, 9), (5, 4), (1, 7), (8, 1)] {
            let mut shift = || ((rng.next_f64() - 0.5) * 4.0) as f32;
            let dx: Vec<f32> = (0..h * w).map(|_| shift()).collect();
            let dy: Vec<f32> = (0..h * w).map(|_| shift()).collect();
            let field = DisplacementField::from_arrays(h, w, &dx, &dy).unwrap();
            let mut targets = Vec::new();
            for i in 0..h * w {
                let [px, py] = field.source(i % w, i / w);
                for (ox, oy) in [
                    (-2.0, 0.5),
                    (-0.5, -2.0),
                    (0.0, 0.0),
                    (0.5, 2.0),
                    (2.0, -0.5),
                ] {
                    targets.push([px + ox * FILTER_SLACK, py + oy * FILTER_SLACK]);
                }
            }
            for _ in 0..30 {
                targets.push([
                    rng.next_f64() * (w + 2) as f64 - 1.0,
                    rng.next_f64() * (h + 2) as f64 - 1.0,
                ]);
            }
            for (n, &target) in targets.iter().enumerate() {
                let x_lo = n % w;
                let cell_x_hi = x_lo + (n / w) % (w - x_lo);
                let mut filter = CellFilter::new(&field, target, x_lo, cell_x_hi);
                for y0 in 0..h {
                    let first = x_lo + (n + y0) % (cell_x_hi + 1 - x_lo);
                    filter.advance(y0, first, cell_x_hi);
                    let y1 = (y0 + 1).min(h - 1);
                    for x0 in first..=cell_x_hi {
                        let x1 = (x0 + 1).min(w - 1);
                        let corners = [(x0, y0), (x1, y0), (x0, y1), (x1, y1)]
                            .map(|(x, y)| field.source(x, y));
                        let lo =
                            |k: usize| corners.iter().map(|c| c[k]).fold(f64::INFINITY, f64::min);
                        let hi = |k: usize| {
                            corners
                                .iter()
                                .map(|c| c[k])
                                .fold(f64::NEG_INFINITY, f64::max)
                        };
                        let inside = (0..2).all(|k| {
                            target[k] >= lo(k) - FILTER_SLACK && target[k] <= hi(k) + FILTER_SLACK
                        });
                        assert_eq!(
                            filter.may_contain(x0),
                            inside,
                            "{h} x {w}, cell ({x0}, {y0}) of {x_lo}..={cell_x_hi} from {first}, {target:?}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn closed_form_roots_are_exact_for_tiny_steep_and_nearly_affine_cells() {
        // The bilinear cell above scaled to 1e-4 and 1e4 px, with its bilinear term shrunk
        // to 1e-6 and 1e-10 of the others: the affine shortcut is judged relative to the
        // quadratic's scale (an absolute one takes a tiny cell's bilinear quadratic for a
        // linear one: 0.03 off), and the stable root formula stays exact where the
        // quadratic term is small (the cancelling one loses 1e-11 to 1e-6).
        for scale in [1e-4, 1.0, 1e4] {
            for bilinear in [1.0, 1e-6, 1e-10] {
                let cell = Cell {
                    origin: [0.0, 0.0],
                    size: [1.0, 1.0],
                    p00: [2.0 * scale, 3.0 * scale],
                    a: [scale, 0.2 * scale],
                    b: [0.3 * scale, scale],
                    c: [0.4 * scale * bilinear, -0.3 * scale * bilinear],
                };
                let (s, t) = (0.35, 0.7);
                let roots = cell.closed_form_roots(cell.offset(s, t, [0.0, 0.0]));
                assert!(
                    holds_root(&roots, s, t),
                    "scale {scale}, bilinear {bilinear}: {roots:?}"
                );
            }
        }
    }

    #[test]
    fn closed_form_roots_of_a_cell_folding_over_the_target_are_both_preimages() {
        // a chosen so that (0.2, 0.3) and (0.8, 0.6) map to the same point: the quadratic
        // has both roots inside the cell, and both are returned (solve ranks them).
        let (b, c) = ([0.3, 1.0], [1.0, -2.0]);
        let ([s1, t1], [s2, t2]) = ([0.2, 0.3], [0.8, 0.6]);
        let a = [0, 1].map(|k| (b[k] * (t1 - t2) + c[k] * (s1 * t1 - s2 * t2)) / (s2 - s1));
        let cell = unit_cell(a, b, c);
        let roots = cell.closed_form_roots(cell.offset(s1, t1, [0.0, 0.0]));
        for (s, t) in [(s1, t1), (s2, t2)] {
            assert!(holds_root(&roots, s, t), "({s}, {t}) not in {roots:?}");
        }
    }

    #[test]
    fn closed_form_roots_find_the_double_root_of_a_tangent_target() {
        // a x c = -2, a x b = q x c and q x b = 0: the quadratic -2 s^2 = 0 has the double
        // root s = 0 (k = 0, the branch -qb / (2 qa)), the preimage (0, 0.5).
        let cell = unit_cell([1.0, 0.0], [0.0, 1.0], [-2.0, -2.0]);
        let roots = cell.closed_form_roots([2.0, 3.5]);
        assert!(holds_root(&roots, 0.0, 0.5), "{roots:?}");
    }

    #[test]
    fn refine_finds_the_least_squares_point_of_a_cell_collapsed_to_a_segment() {
        // a = b, c = 0: the cell maps onto a segment (the Jacobian is singular everywhere) and
        // the target lies 0.2 px beside it, above s + t = 0.6. Only the damping makes the
        // Gauss-Newton system solvable; from every start the residual must reach 0.2.
        let a = [1.0, 0.5];
        let cell = Cell {
            origin: [0.0, 0.0],
            size: [1.0, 1.0],
            p00: [2.0, 3.0],
            a,
            b: a,
            c: [0.0, 0.0],
        };
        let norm = a[0].hypot(a[1]);
        let normal = [-a[1] / norm, a[0] / norm];
        let target = [0, 1].map(|k| cell.p00[k] + 0.6 * a[k] + 0.2 * normal[k]);
        for start in [[0.0, 0.0], [1.0, 1.0], [1.0, 0.0], [0.0, 0.5]] {
            let ([s, t], residual) = cell.refine(start, target);
            assert!(
                (residual - 0.2).abs() < 1e-12 && (s + t - 0.6).abs() < 1e-6,
                "from {start:?}: ({s}, {t}), residual {residual}"
            );
        }
    }
}
