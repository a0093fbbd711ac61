//! Points and boxes through a chain (SPEC §3.1).
//!
//! Points go forward stage by stage: an affine stage maps them exactly, an elastic stage by
//! the inverse of its backward map (`landmarks::recover_landmarks`: exact sub-pixel preimage,
//! or the paper's search). The visibility rules of SPEC §1.2 apply at every stage: a point
//! becomes invisible when it is NaN, when an elastic stage finds no preimage within
//! `max_residual`, or when it leaves that stage's frame `[0, W-1] x [0, H-1]`; its
//! coordinates are still carried on.
//!
//! A box's image is the axis-aligned hull of the output pixel centres `p` whose source `S(p)`
//! lies in the (closed) box: the whole warped region, folds and parts pushed out of the frame
//! included, exact at pixel-centre resolution and inside the frame by construction. The
//! pixels are searched in the window the box's forward image can reach (affine stages map
//! its corners, elastic ones widen it by their field's bound), a row run at a time, and the
//! search stops at the hull's extreme pixels (`box_hull`): the same hull as a full scan.

use crate::error::{Error, Result};
use crate::landmarks::{recover_landmarks, Method};
use crate::parallel::Executor;
use crate::remap::{SourceMap, SHORT_RUN};

use super::{apply_affine, Chain, Stage};

/// Pixels added around a box's forward window (covers the rounding of its bounds).
const WINDOW_MARGIN: f64 = 1.0;
/// Estimated single-thread time (ns) per output pixel tested for a box.
const NS_PER_TESTED_PIXEL: f64 = 5.0;

/// Output pixels evaluated together while a box's window is searched (small, as a search
/// stops at its first hit; a short run's buffer is cheap to set up).
const SCAN_RUN: usize = SHORT_RUN;

/// Whether source `s` lies in the closed box `b` (x1, y1, x2, y2).
#[inline]
fn in_box(s: [f64; 2], b: &[f64; 4]) -> bool {
    s[0] >= b[0] && s[0] <= b[2] && s[1] >= b[1] && s[1] <= b[3]
}

/// The first (`from_left`) or last pixel `x` of `xs` (inclusive bounds, `lo <= hi`) on row `y`
/// whose source `S(x, y)` lies in the closed box `b`, evaluating the sources a run at a time.
fn first_hit<M: SourceMap>(
    map: &M,
    b: &[f64; 4],
    y: usize,
    (lo, hi): (usize, usize),
    from_left: bool,
) -> Option<usize> {
    let runs = (hi - lo) / SCAN_RUN + 1;
    for k in 0..runs {
        let (start, n) = if from_left {
            let start = lo + k * SCAN_RUN;
            (start, SCAN_RUN.min(hi + 1 - start))
        } else {
            let end = hi - k * SCAN_RUN;
            let n = SCAN_RUN.min(end + 1 - lo);
            (end + 1 - n, n)
        };
        let hit = map.with_coordinates(start, y, n, |coordinates| {
            if from_left {
                (0..n).find(|&i| in_box(coordinates.at(i), b))
            } else {
                (0..n).rev().find(|&i| in_box(coordinates.at(i), b))
            }
        });
        if let Some(i) = hit {
            return Some(start + i);
        }
    }
    None
}

/// The convex region of output points that can hold a pixel whose source lies in a box (its
/// vertices in order, either orientation): the box's corners through the affine stages,
/// grown at each elastic stage by its field's bound (the Minkowski sum with the bound's
/// rectangle: the hull of the vertices moved to its four corners).
struct Reach {
    vertices: Vec<[f64; 2]>,
    /// Every vertex is a corner of the vertices' bounding box: the region is that box, so
    /// each row's range is the window's (no edges to clip).
    rectangle: bool,
    /// The bounding box of the vertices, `[x, y]` minima and maxima.
    lo: [f64; 2],
    hi: [f64; 2],
}

impl Reach {
    /// The x-range `(lo, hi)` of the pixels of row `y` that lie within [`WINDOW_MARGIN`] of
    /// the region in both axes (the region grown by that square), clipped to `x_lo..=x_hi`
    /// (the columns of [`Chain::window`], whose rows a rectangle spans whole); None when there
    /// are none.
    fn row(&self, y: usize, (x_lo, x_hi): (usize, usize)) -> Option<(usize, usize)> {
        if self.rectangle {
            return Some((x_lo, x_hi));
        }
        let (band_lo, band_hi) = (y as f64 - WINDOW_MARGIN, y as f64 + WINDOW_MARGIN);
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        let n = self.vertices.len();
        for (k, p) in self.vertices.iter().enumerate() {
            let q = self.vertices[(k + 1) % n];
            // The part of edge pq within the band, as parameters t0..=t1 along it.
            let (t0, t1) = if p[1] == q[1] {
                if !(band_lo..=band_hi).contains(&p[1]) {
                    continue;
                }
                (0.0, 1.0)
            } else {
                let inv = 1.0 / (q[1] - p[1]);
                let (a, b) = ((band_lo - p[1]) * inv, (band_hi - p[1]) * inv);
                (a.min(b).max(0.0), a.max(b).min(1.0))
            };
            if t0 > t1 {
                continue;
            }
            for t in [t0, t1] {
                let x = p[0] + t * (q[0] - p[0]);
                lo = lo.min(x);
                hi = hi.max(x);
            }
        }
        let first = (lo - WINDOW_MARGIN).ceil().max(x_lo as f64);
        let last = (hi + WINDOW_MARGIN).floor().min(x_hi as f64);
        (first <= last).then_some((first as usize, last as usize))
    }
}

/// The convex hull of `points` (Andrew's monotone chain; collinear points dropped), in
/// counter-clockwise order (y up).
fn convex_hull(mut points: Vec<[f64; 2]>) -> Vec<[f64; 2]> {
    points.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    points.dedup();
    if points.len() < 3 {
        return points;
    }
    let turn = |o: [f64; 2], a: [f64; 2], b: [f64; 2]| {
        (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
    };
    let mut hull: Vec<[f64; 2]> = Vec::with_capacity(2 * points.len());
    for pass in [
        &points[..],
        &points.iter().rev().copied().collect::<Vec<_>>()[..],
    ] {
        let start = hull.len();
        for &p in pass {
            while hull.len() >= start + 2
                && turn(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0.0
            {
                hull.pop();
            }
            hull.push(p);
        }
        hull.pop();
    }
    hull
}

/// The hull `[x1, y1, x2, y2]` of the pixels of `window` (`[x_lo, x_hi, y_lo, y_hi]`,
/// inclusive) whose source lies in box `b`, or None. Exactly the hull of a scan of every
/// pixel, but the scan stops early: the top and bottom rows with a hit are searched from
/// each end to their extreme hits, and the rows between only beyond the columns found so far;
/// every row only where `reach` allows (no pixel outside it has its source in `b`).
fn box_hull<M: SourceMap>(
    map: &M,
    b: &[f64; 4],
    window: [usize; 4],
    reach: &Reach,
) -> Option<[f64; 4]> {
    let [x_lo, x_hi, y_lo, y_hi] = window;
    let hit = |y: usize, xs: (usize, usize), from_left: bool| first_hit(map, b, y, xs, from_left);
    let row = |y: usize| reach.row(y, (x_lo, x_hi));
    let first_row_hit = |y: usize, from_left: bool| {
        let xs = row(y)?;
        Some((y, xs, hit(y, xs, from_left)?))
    };
    let (top, (_, top_hi), mut left) = (y_lo..=y_hi).find_map(|y| first_row_hit(y, true))?;
    let mut right = hit(top, (left, top_hi), false).expect("the row has a hit at `left`");
    let (bottom, (bottom_lo, _), last) = (top..=y_hi)
        .rev()
        .find_map(|y| first_row_hit(y, false))
        .expect("row `top` has a hit");
    right = right.max(last);
    left = left.min(hit(bottom, (bottom_lo, last), true).expect("the row has a hit at `last`"));
    // Only the pixels of the rows between beyond the columns found so far can widen the hull:
    // they are searched a column at a time from the window's edges inwards, so the search
    // stops at the extreme column (a row at a time would read every row's margin).
    let rows: Vec<Option<(usize, usize)>> = (top + 1..bottom).map(row).collect();
    let column_hit = |x: usize| {
        rows.iter().enumerate().any(|(k, range)| {
            range.is_some_and(|(lo, hi)| lo <= x && x <= hi)
                && in_box(map.source(x, top + 1 + k), b)
        })
    };
    if let Some(x) = (x_lo..left).find(|&x| column_hit(x)) {
        left = x;
    }
    if let Some(x) = (right + 1..=x_hi).rev().find(|&x| column_hit(x)) {
        right = x;
    }
    Some([left as f64, top as f64, right as f64, bottom as f64])
}

fn inside_frame(p: [f64; 2], shape: (usize, usize)) -> bool {
    let (h, w) = shape;
    (0.0..=(w - 1) as f64).contains(&p[0]) && (0.0..=(h - 1) as f64).contains(&p[1])
}

impl Chain {
    /// Output positions and visibility of input `points` (`visible[k] == false` keeps point
    /// k invisible), see the module documentation.
    pub fn apply_points(
        &self,
        points: &[[f64; 2]],
        visible: &[bool],
        method: Method,
        max_residual: f64,
        executor: &Executor,
    ) -> Result<Vec<([f64; 2], bool)>> {
        if visible.len() != points.len() {
            return Err(Error::invalid(
                "visible",
                format!(
                    "has {} entries but points has {}",
                    visible.len(),
                    points.len()
                ),
            ));
        }
        if !max_residual.is_finite() || max_residual <= 0.0 {
            return Err(Error::invalid(
                "max_residual",
                format!("must be finite and > 0, got {max_residual}"),
            ));
        }
        let mut state: Vec<([f64; 2], bool)> = points
            .iter()
            .zip(visible)
            .map(|(&p, &v)| (p, v && p[0].is_finite() && p[1].is_finite()))
            .collect();
        let mut shape = self.input_shape();
        for stage in self.stages() {
            shape = stage.shape();
            match stage {
                Stage::Affine(a) => {
                    for (p, v) in &mut state {
                        *p = apply_affine(&a.forward, *p);
                        *v &= inside_frame(*p, shape);
                    }
                }
                Stage::Elastic(field) => {
                    let targets: Vec<[f64; 2]> = state.iter().map(|s| s.0).collect();
                    let flags: Vec<bool> = state.iter().map(|s| s.1).collect();
                    let recovered =
                        recover_landmarks(field, &targets, &flags, method, max_residual, executor)?;
                    for (s, r) in state.iter_mut().zip(recovered) {
                        *s = (r.point, r.visible);
                    }
                }
            }
        }
        for (p, v) in &mut state {
            *v &= inside_frame(*p, shape);
        }
        Ok(state)
    }

    /// The image of each box `[x1, y1, x2, y2]` (finite, `x1 <= x2`, `y1 <= y2`): the hull
    /// of the output pixel centres whose source lies in it, or None when there is none.
    pub fn apply_boxes(
        &self,
        boxes: &[[f64; 4]],
        executor: &Executor,
    ) -> Result<Vec<Option<[f64; 4]>>> {
        if let Some(bad) = boxes
            .iter()
            .find(|b| !b.iter().all(|v| v.is_finite()) || b[0] > b[2] || b[1] > b[3])
        {
            return Err(Error::invalid(
                "boxes",
                format!(
                    "each box must be finite (x1, y1, x2, y2) with x1 <= x2, y1 <= y2, got {bad:?}"
                ),
            ));
        }
        let map = self.composed();
        let searches: Vec<Option<([usize; 4], Reach)>> = boxes
            .iter()
            .map(|b| {
                let reach = self.reach(b);
                Some((self.window(&reach)?, reach))
            })
            .collect();
        let tested: usize = searches
            .iter()
            .flatten()
            .map(|(w, _)| (w[1] - w[0] + 1) * (w[3] - w[2] + 1))
            .sum();
        let items: Vec<_> = boxes.iter().zip(&searches).collect();
        Ok(executor.map(
            &items,
            tested as f64 * NS_PER_TESTED_PIXEL,
            |(b, search)| {
                let (window, reach) = search.as_ref()?;
                box_hull(&map, b, *window, reach)
            },
        ))
    }

    /// The [`Reach`] of box `b`.
    fn reach(&self, b: &[f64; 4]) -> Reach {
        let mut vertices = vec![[b[0], b[1]], [b[2], b[1]], [b[2], b[3]], [b[0], b[3]]];
        for stage in self.stages() {
            match stage {
                Stage::Affine(a) => {
                    for v in &mut vertices {
                        *v = apply_affine(&a.forward, *v);
                    }
                }
                Stage::Elastic(field) => {
                    let [bx, by] = field.bound();
                    let moved = vertices
                        .iter()
                        .flat_map(|v| {
                            [[-bx, -by], [bx, -by], [bx, by], [-bx, by]]
                                .map(|s| [v[0] + s[0], v[1] + s[1]])
                        })
                        .collect();
                    vertices = convex_hull(moved);
                }
            }
        }
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for v in &vertices {
            for k in 0..2 {
                lo[k] = lo[k].min(v[k]);
                hi[k] = hi[k].max(v[k]);
            }
        }
        let corner = |v: &[f64; 2]| (0..2).all(|k| v[k] == lo[k] || v[k] == hi[k]);
        let rectangle = vertices.iter().all(corner);
        Reach {
            vertices,
            rectangle,
            lo,
            hi,
        }
    }

    /// Output pixel window `[x_lo, x_hi, y_lo, y_hi]` (inclusive) around `reach` (grown by
    /// [`WINDOW_MARGIN`]), or None when it misses the frame.
    fn window(&self, reach: &Reach) -> Option<[usize; 4]> {
        let (lo, hi) = (reach.lo, reach.hi);
        let (h, w) = self.shape();
        let sides = [w, h];
        let mut window = [0usize; 4];
        for k in 0..2 {
            let last = (sides[k] - 1) as f64;
            let first = (lo[k] - WINDOW_MARGIN).ceil().max(0.0);
            let end = (hi[k] + WINDOW_MARGIN).floor().min(last);
            if first.is_nan() || end.is_nan() || first > end {
                return None;
            }
            window[2 * k] = first as usize;
            window[2 * k + 1] = end as usize;
        }
        Some(window)
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use super::*;
    use crate::field::DisplacementField;

    #[test]
    fn points_follow_affine_stages_and_leave_the_frame() {
        let e = &Executor::Serial;
        let chain = Chain::new(100, 200)
            .unwrap()
            .crop(50.0, 10.0, 100, 80)
            .unwrap()
            .resize(40, 50)
            .unwrap();
        let points = [[60.0, 20.0], [10.0, 20.0], [f64::NAN, 3.0], [149.0, 89.0]];
        let out = chain
            .apply_points(&points, &[true, true, true, false], Method::Exact, 1.0, e)
            .unwrap();
        // crop then x' = (x + 0.5) / 2 - 0.5.
        assert_eq!(out[0], ([4.75, 4.75], true));
        assert!(!out[1].1 && out[1].0[0] < 0.0);
        assert!(!out[2].1 && out[2].0[0].is_nan());
        assert!(!out[3].1);
    }

    #[test]
    fn invisibility_is_never_undone_by_a_later_stage() {
        // SPEC §1.2: a point given invisible stays so, and one that leaves any stage's frame
        // stays invisible even where later stages bring it back inside. Kills `*v &=` -> `|=`
        // for affine stages in apply_points (both came back visible).
        let e = &Executor::Serial;
        let chain = Chain::new(100, 100)
            .unwrap()
            .crop(50.0, 0.0, 50, 100)
            .unwrap()
            .affine([1.0, 0.0, 60.0, 0.0, 1.0, 0.0], Some((100, 100)))
            .unwrap();
        // (10, 5) leaves the crop (x = -40) and lands at (20, 5); (70, 5) is given invisible
        // and stays inside (20, 5) -> (80, 5); (70, 6) is the visible control.
        let points = [[10.0, 5.0], [70.0, 5.0], [70.0, 6.0]];
        let out = chain
            .apply_points(&points, &[true, false, true], Method::Exact, 1.0, e)
            .unwrap();
        assert_eq!(
            out,
            [
                ([20.0, 5.0], false),
                ([80.0, 5.0], false),
                ([80.0, 6.0], true)
            ]
        );
    }

    #[test]
    fn point_arguments_are_checked_by_name() {
        // Kills `!max_residual.is_finite() || max_residual <= 0.0` -> `&&` in apply_points
        // (infinite and NaN residuals were accepted, as were negative ones).
        let e = &Executor::Serial;
        let chain = Chain::new(10, 10).unwrap();
        let blamed = |visible: &[bool], max_residual: f64| match chain.apply_points(
            &[[1.0, 2.0]],
            visible,
            Method::Exact,
            max_residual,
            e,
        ) {
            Err(Error::InvalidArgument { argument, .. }) => argument,
            other => panic!("expected an argument error, got {other:?}"),
        };
        for bad in [0.0, -0.0, -1.0, f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            assert_eq!(blamed(&[true], bad), "max_residual", "{bad}");
        }
        assert_eq!(blamed(&[true, true], 1.0), "visible");
        let ok = chain.apply_points(&[[1.0, 2.0]], &[true], Method::Exact, 1e-300, e);
        assert_eq!(ok.unwrap(), [([1.0, 2.0], true)]);
    }

    #[test]
    fn the_frame_ends_at_the_last_pixel_centre() {
        // A 100 x 80 crop: x' = x - 50, y' = y - 10; the frame is [0, 99] x [0, 79].
        let e = &Executor::Serial;
        let chain = Chain::new(100, 200)
            .unwrap()
            .crop(50.0, 10.0, 100, 80)
            .unwrap();
        let points = [[149.0, 89.0], [149.5, 50.0], [100.0, 89.5], [50.0, 10.0]];
        let out = chain
            .apply_points(&points, &[true; 4], Method::Exact, 1.0, e)
            .unwrap();
        let flags: Vec<bool> = out.iter().map(|o| o.1).collect();
        assert_eq!(flags, [true, false, false, true]);
        assert_eq!(out[1].0, [99.5, 40.0]);
    }

    #[test]
    fn points_invert_elastic_stages() {
        let e = &Executor::Serial;
        let field = Arc::new(DisplacementField::uniform(30, 40, 2.5, -1.0));
        let chain = Chain::new(30, 40).unwrap().elastic(field).unwrap();
        let out = chain
            .apply_points(
                &[[10.0, 10.0], [1.0, 5.0]],
                &[true, true],
                Method::Exact,
                1.0,
                e,
            )
            .unwrap();
        assert!(out[0].1 && (out[0].0[0] - 7.5).abs() < 1e-9 && (out[0].0[1] - 11.0).abs() < 1e-9);
        assert!(!out[1].1);
    }

    /// The hull of a scan of every pixel of the window (the definition `box_hull` shortens).
    fn scanned_hull<M: SourceMap>(map: &M, b: &[f64; 4], window: [usize; 4]) -> Option<[f64; 4]> {
        let [x_lo, x_hi, y_lo, y_hi] = window;
        let mut hull: Option<[f64; 4]> = None;
        for y in y_lo..=y_hi {
            for x in x_lo..=x_hi {
                let s = map.source(x, y);
                if s[0] >= b[0] && s[0] <= b[2] && s[1] >= b[1] && s[1] <= b[3] {
                    let (xf, yf) = (x as f64, y as f64);
                    hull = Some(hull.map_or([xf, yf, xf, yf], |h| {
                        [h[0].min(xf), h[1].min(yf), h[2].max(xf), h[3].max(yf)]
                    }));
                }
            }
        }
        hull
    }

    #[test]
    fn early_exit_hull_equals_the_full_scan() {
        let e = &Executor::Serial;
        let mut rng = crate::rng::PortableRng::new(41);
        let imp = crate::rng::sample_impulses(90, 150, 4, 400.0, 6).unwrap();
        let field = DisplacementField::from_impulses(90, 150, &imp, 400.0, 12.0, e).unwrap();
        let chains = [
            Chain::new(120, 160)
                .unwrap()
                .rotate(37.0, None, true)
                .unwrap()
                .crop(20.5, 10.0, 150, 90)
                .unwrap(),
            Chain::new(120, 160)
                .unwrap()
                .rotate(-75.0, Some([30.0, 40.0]), false)
                .unwrap()
                .crop(5.0, 15.0, 150, 90)
                .unwrap()
                .elastic(Arc::new(field))
                .unwrap()
                .resize(70, 300)
                .unwrap(),
        ];
        for chain in &chains {
            let map = chain.composed();
            let (h, w) = chain.shape();
            for _ in 0..60 {
                let (x, y) = (rng.next_f64() * 200.0 - 20.0, rng.next_f64() * 160.0 - 20.0);
                let b = [x, y, x + rng.next_f64() * 120.0, y + rng.next_f64() * 90.0];
                let window = [0, w - 1, 0, h - 1];
                let expected = scanned_hull(&map, &b, window);
                assert_eq!(
                    box_hull(&map, &b, window, &chain.reach(&b)),
                    expected,
                    "{b:?}"
                );
                let found = chain.apply_boxes(&[b], e).unwrap()[0];
                assert_eq!(found, expected, "{b:?}");
            }
        }
    }

    #[test]
    fn boxes_through_fields_of_small_displacements_are_the_full_scans_hull() {
        // Fields with |d| <= 1 (zero included): the window widens by the bound, never shrinks.
        // Kills `lo[k] -= bound[k]` -> `/=` in Chain::window (boxes were cut or lost).
        let e = &Executor::Serial;
        for (dx, dy) in [(0.0, 0.0), (0.25, -0.5), (-1.0, 0.75)] {
            let field = Arc::new(DisplacementField::uniform(30, 40, dx, dy));
            let chain = Chain::new(30, 40).unwrap().elastic(field).unwrap();
            let map = chain.composed();
            for b in [
                [10.0, 5.0, 20.0, 15.0],
                [0.0, 0.0, 3.5, 2.0],
                [30.2, 20.0, 39.0, 29.0],
            ] {
                let expected = scanned_hull(&map, &b, [0, 39, 0, 29]);
                assert!(expected.is_some());
                assert_eq!(chain.apply_boxes(&[b], e).unwrap()[0], expected, "{b:?}");
            }
        }
    }

    #[test]
    fn box_images_are_the_hull_of_the_pixels_inside() {
        let e = &Executor::Serial;
        let chain = Chain::new(100, 100)
            .unwrap()
            .rotate(90.0, None, false)
            .unwrap();
        let out = chain
            .apply_boxes(&[[10.0, 20.0, 30.0, 25.5], [200.0, 0.0, 300.0, 5.0]], e)
            .unwrap();
        // Quarter turn CCW about (49.5, 49.5): (x, y) -> (y, 99 - x).
        assert_eq!(out[0], Some([20.0, 69.0, 25.0, 89.0]));
        assert_eq!(out[1], None);
        assert!(chain.apply_boxes(&[[5.0, 0.0, 4.0, 1.0]], e).is_err());
        assert!(chain.apply_boxes(&[[0.0, 0.0, f64::NAN, 1.0]], e).is_err());
    }

    #[test]
    fn a_box_around_a_pixels_own_source_holds_that_pixel() {
        // Degenerate boxes at S(q) for every output pixel q of resizes by awkward ratios and
        // a rotation: the forward image of such a box can round to just below q, which the
        // window's margin must absorb. Kills `hi + WINDOW_MARGIN` -> `hi * WINDOW_MARGIN` in
        // Chain::window (pixels whose forward image rounds down were dropped from their box).
        let e = &Executor::Serial;
        let mut dropped = 0;
        for (h, w, oh, ow, angle) in [
            (7, 10, 3, 3, 0.0),
            (10, 7, 21, 17, 0.0),
            (9, 11, 13, 5, 0.0),
            (15, 13, 15, 13, 30.0),
            (31, 29, 11, 23, 0.0),
        ] {
            let chain = Chain::new(h, w)
                .unwrap()
                .resize(oh, ow)
                .unwrap()
                .rotate(angle, None, false)
                .unwrap();
            let sources = chain.source_map(e).unwrap();
            let boxes: Vec<[f64; 4]> = sources.iter().map(|s| [s[0], s[1], s[0], s[1]]).collect();
            let hulls = chain.apply_boxes(&boxes, e).unwrap();
            for (i, hull) in hulls.iter().enumerate() {
                let q = [(i % ow) as f64, (i / ow) as f64];
                let holds = hull.is_some_and(|b| {
                    (b[0]..=b[2]).contains(&q[0]) && (b[1]..=b[3]).contains(&q[1])
                });
                dropped += usize::from(!holds);
            }
        }
        assert_eq!(dropped, 0);
    }

    /// Chains of every kind of stage (rotations before, between and after elastic ones,
    /// crops, resizes) on a 90 x 120 input.
    fn mixed_chains() -> Vec<Chain> {
        let e = &Executor::Serial;
        let field = |h: usize, w: usize, alpha: f64, seed: u64| {
            let imp = crate::rng::sample_impulses(h, w, 3, alpha, seed).unwrap();
            Arc::new(DisplacementField::from_impulses(h, w, &imp, alpha, 9.0, e).unwrap())
        };
        let base = || Chain::new(90, 120).unwrap();
        vec![
            base()
                .rotate(33.0, None, true)
                .unwrap()
                .crop(10.5, 4.0, 100, 80)
                .unwrap(),
            base()
                .elastic(field(90, 120, 60.0, 1))
                .unwrap()
                .rotate(-60.0, None, false)
                .unwrap(),
            base()
                .rotate(120.0, Some([20.0, 70.0]), true)
                .unwrap()
                .resize(50, 70)
                .unwrap()
                .elastic(field(50, 70, 50.0, 2))
                .unwrap()
                .rotate(15.0, None, false)
                .unwrap(),
            base()
                .resize(40, 300)
                .unwrap()
                .elastic(field(40, 300, 70.0, 3))
                .unwrap(),
        ]
    }

    #[test]
    fn reach_rows_hold_every_pixel_whose_source_lies_in_the_box() {
        // Every output pixel whose source is in the box lies in its reach's row range (the
        // early-exit hull searches only there), and the ranges are not much wider than the
        // region: kills a reach that loses a stage, an edge or the margin (pixels missed) and
        // one that spans the whole window (as slow as before: the work it saves is tested).
        let mut rng = crate::rng::PortableRng::new(77);
        for chain in mixed_chains() {
            let map = chain.composed();
            let (h, w) = chain.shape();
            let mut boxes = vec![[60.0, 45.0, 60.0, 45.0], [-50.0, -50.0, 500.0, 500.0]];
            boxes.extend((0..40).map(|_| {
                let (x, y) = (rng.next_f64() * 140.0 - 10.0, rng.next_f64() * 110.0 - 10.0);
                [x, y, x + rng.next_f64() * 60.0, y + rng.next_f64() * 50.0]
            }));
            let (mut spanned, mut inside) = (0usize, 0usize);
            for b in &boxes {
                let reach = chain.reach(b);
                let window = chain.window(&reach);
                for y in 0..h {
                    // As box_hull asks: rows of the window, clipped to its columns.
                    let span = window
                        .filter(|win| (win[2]..=win[3]).contains(&y))
                        .and_then(|win| reach.row(y, (win[0], win[1])));
                    spanned += span.map_or(0, |(lo, hi)| hi + 1 - lo);
                    for x in 0..w {
                        let s = map.source(x, y);
                        if s[0] >= b[0] && s[0] <= b[2] && s[1] >= b[1] && s[1] <= b[3] {
                            inside += 1;
                            assert!(
                                span.is_some_and(|(lo, hi)| (lo..=hi).contains(&x)),
                                "{b:?}: pixel ({x}, {y}) outside the row range {span:?}"
                            );
                        }
                    }
                }
            }
            assert!(inside > 0);
            // The elastic bounds and the margins widen the region by a few pixels per row (the
            // whole windows would span 6-13 times the pixels inside).
            assert!(spanned <= 3 * inside, "{spanned} vs {inside}");
        }
    }

    #[test]
    fn the_reach_of_a_rotated_box_is_the_rotated_box_grown_by_the_bounds() {
        // A 40 x 20 box rotated by 45 and by 30 degrees, the second then shifted by a uniform
        // field (bound (3, 2): the reach is the rotated rectangle plus that rectangle, an
        // octagon with horizontal and vertical edges). Each row range must be that of the
        // region (sampled densely here) grown by the 1 px margin: not narrower (pixels
        // missed) and at most a pixel wider (the window alone spans the bounding box).
        let b = [30.0, 40.0, 70.0, 60.0];
        for (angle, shift) in [(45.0f64, None), (30.0, Some([3.0f32, -2.0f32]))] {
            let mut chain = Chain::new(100, 100)
                .unwrap()
                .rotate(angle, None, false)
                .unwrap();
            if let Some([sx, sy]) = shift {
                let field = DisplacementField::uniform(100, 100, sx, sy);
                chain = chain.elastic(Arc::new(field)).unwrap();
            }
            let reach = chain.reach(&b);
            let c = [49.5, 49.5];
            let (sin, cos) = (angle.to_radians().sin(), angle.to_radians().cos());
            // The rotation moves (x, y) to c + R (p - c), counter-clockwise on screen (y down).
            let corners =
                [[30.0, 40.0], [70.0, 40.0], [70.0, 60.0], [30.0, 60.0]].map(|p: [f64; 2]| {
                    let (dx, dy) = (p[0] - c[0], p[1] - c[1]);
                    [c[0] + cos * dx + sin * dy, c[1] - sin * dx + cos * dy]
                });
            let [bx, by] = shift.map_or([0.0; 2], |[sx, sy]| [sx.abs() as f64, sy.abs() as f64]);
            let offsets = [[-bx, -by], [bx, -by], [bx, by], [-bx, by]];
            // The boundary of the region: the rectangle's edges moved to each offset, and the
            // offsets' rectangle around each corner.
            let sample = |p: [f64; 2], q: [f64; 2]| {
                (0..=2000).map(move |step| {
                    let t = step as f64 / 2000.0;
                    [p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])]
                })
            };
            let mut boundary = Vec::new();
            for k in 0..4 {
                let (p, q) = (corners[k], corners[(k + 1) % 4]);
                for o in offsets {
                    boundary.extend(sample(
                        [p[0] + o[0], p[1] + o[1]],
                        [q[0] + o[0], q[1] + o[1]],
                    ));
                }
                for m in 0..4 {
                    let (u, v) = (offsets[m], offsets[(m + 1) % 4]);
                    boundary.extend(sample(
                        [p[0] + u[0], p[1] + u[1]],
                        [p[0] + v[0], p[1] + v[1]],
                    ));
                }
            }
            for y in 0..100 {
                let mut range: Option<(f64, f64)> = None;
                for v in boundary.iter().filter(|v| (v[1] - y as f64).abs() <= 1.0) {
                    range = Some(range.map_or((v[0], v[0]), |(a, b)| (a.min(v[0]), b.max(v[0]))));
                }
                let expected =
                    range.map(|(a, b)| ((a - 1.0).ceil().max(0.0), (b + 1.0).floor().min(99.0)));
                let got = reach.row(y, (0, 99)).map(|(a, b)| (a as f64, b as f64));
                match (expected, got) {
                    (None, None) => {}
                    (Some(e), Some(g)) => {
                        // The samples miss the exact ends by at most 0.03 px.
                        assert!(
                            (e.0 - g.0).abs() <= 1.0 && (e.1 - g.1).abs() <= 1.0,
                            "{angle}: row {y}: {e:?} {g:?}"
                        );
                        assert!(
                            g.0 <= e.0 && g.1 >= e.1,
                            "{angle}: row {y}: {g:?} narrower than {e:?}"
                        );
                    }
                    other => panic!("{angle}: row {y}: {other:?}"),
                }
            }
        }
    }

    #[test]
    fn convex_hulls_keep_the_corners_only() {
        let square = vec![
            [0.0, 0.0],
            [2.0, 0.0],
            [2.0, 2.0],
            [0.0, 2.0],
            [1.0, 1.0],
            [1.0, 0.0],
            [2.0, 2.0],
        ];
        let mut hull = convex_hull(square);
        hull.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
        assert_eq!(hull, vec![[0.0, 0.0], [0.0, 2.0], [2.0, 0.0], [2.0, 2.0]]);
        assert_eq!(convex_hull(vec![[3.0, 4.0], [3.0, 4.0]]), vec![[3.0, 4.0]]);
        let line = convex_hull(vec![[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]);
        assert_eq!(line, vec![[0.0, 0.0], [2.0, 2.0]]);
    }
}
