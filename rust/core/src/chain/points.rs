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

/// The first (`from_left`) or last pixel `x` of `xs` (inclusive bounds, `lo <= hi`) on row `y`
/// whose source `S(x, y)` lies in the closed box `b`, evaluating the sources a run at a time.
fn first_hit<M: SourceMap>(
    map: &M,
    b: &[f64; 4],
    y: usize,
    (lo, hi): (usize, usize),
    from_left: bool,
) -> Option<usize> {
    let inside = |s: [f64; 2]| s[0] >= b[0] && s[0] <= b[2] && s[1] >= b[1] && s[1] <= b[3];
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
                (0..n).find(|&i| inside(coordinates.at(i)))
            } else {
                (0..n).rev().find(|&i| inside(coordinates.at(i)))
            }
        });
        if let Some(i) = hit {
            return Some(start + i);
        }
    }
    None
}

/// The hull `[x1, y1, x2, y2]` of the pixels of `window` (`[x_lo, x_hi, y_lo, y_hi]`,
/// inclusive) whose source lies in box `b`, or None. Exactly the hull of a scan of every
/// pixel, but the scan stops early: the top and bottom rows with a hit are searched from
/// each end to their extreme hits, and the rows between only beyond the columns found so far.
fn box_hull<M: SourceMap>(map: &M, b: &[f64; 4], window: [usize; 4]) -> Option<[f64; 4]> {
    let [x_lo, x_hi, y_lo, y_hi] = window;
    let hit = |y: usize, xs: (usize, usize), from_left: bool| first_hit(map, b, y, xs, from_left);
    let (top, mut left) = (y_lo..=y_hi).find_map(|y| Some((y, hit(y, (x_lo, x_hi), true)?)))?;
    let mut right = hit(top, (left, x_hi), false).expect("the row has a hit at `left`");
    let (bottom, last) = (top..=y_hi)
        .rev()
        .find_map(|y| Some((y, hit(y, (x_lo, x_hi), false)?)))
        .expect("row `top` has a hit");
    right = right.max(last);
    left = left.min(hit(bottom, (x_lo, last), true).expect("the row has a hit at `last`"));
    for y in top + 1..bottom {
        if left > x_lo {
            if let Some(x) = hit(y, (x_lo, left - 1), true) {
                left = x;
            }
        }
        if right < x_hi {
            if let Some(x) = hit(y, (right + 1, x_hi), false) {
                right = x;
            }
        }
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
        let windows: Vec<Option<[usize; 4]>> = boxes.iter().map(|b| self.window(b)).collect();
        let tested: usize = windows
            .iter()
            .flatten()
            .map(|w| (w[1] - w[0] + 1) * (w[3] - w[2] + 1))
            .sum();
        let items: Vec<([f64; 4], Option<[usize; 4]>)> =
            boxes.iter().copied().zip(windows).collect();
        Ok(executor.map(
            &items,
            tested as f64 * NS_PER_TESTED_PIXEL,
            |(b, window)| box_hull(&map, b, (*window)?),
        ))
    }

    /// Output pixel window `[x_lo, x_hi, y_lo, y_hi]` (inclusive) that can hold pixels whose
    /// source lies in box `b`, or None when it misses the frame.
    fn window(&self, b: &[f64; 4]) -> Option<[usize; 4]> {
        let mut lo = [b[0], b[1]];
        let mut hi = [b[2], b[3]];
        for stage in self.stages() {
            match stage {
                Stage::Affine(a) => {
                    let corners = [
                        [lo[0], lo[1]],
                        [hi[0], lo[1]],
                        [lo[0], hi[1]],
                        [hi[0], hi[1]],
                    ];
                    let images = corners.map(|c| apply_affine(&a.forward, c));
                    for k in 0..2 {
                        lo[k] = images.iter().map(|q| q[k]).fold(f64::INFINITY, f64::min);
                        hi[k] = images
                            .iter()
                            .map(|q| q[k])
                            .fold(f64::NEG_INFINITY, f64::max);
                    }
                }
                Stage::Elastic(field) => {
                    let bound = field.bound();
                    for k in 0..2 {
                        lo[k] -= bound[k];
                        hi[k] += bound[k];
                    }
                }
            }
        }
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
                assert_eq!(box_hull(&map, &b, window), expected, "{b:?}");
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
}
