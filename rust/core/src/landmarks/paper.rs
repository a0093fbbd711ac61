//! The paper's recovery: candidate sets per axis, their intersection, else a kd-tree match.

use std::collections::HashSet;

use kiddo::{ImmutableKdTree, SquaredEuclidean};

use crate::error::{try_collect, try_with_capacity, Error, Result};
use crate::field::DisplacementField;

/// Extra reach (pixels) of the line pruning, far above any rounding of the keys.
const PRUNING_SLACK: f64 = 1.0;

/// Indices of the `n` entries with the smallest key, ties broken by lower index (partial
/// selection, no full sort). `n` must be in `1..=ranked.len()`.
fn smallest(mut ranked: Vec<(u64, u32)>, n: usize) -> Vec<u32> {
    if n < ranked.len() {
        ranked.select_nth_unstable(n - 1);
        ranked.truncate(n);
    }
    ranked.into_iter().map(|(_, i)| i).collect()
}

/// The `n` pixels with the smallest `|c + d - t|` along `axis` (0: x, columns; 1: y, rows).
///
/// Every pixel of line `c` (a column for x) has a key within `|c - t| +- bound`. The
/// `ceil(n / line_len)` lines nearest to `t` hold `n` pixels with keys `<= upper`, so lines with
/// `|c - t| > upper + bound` cannot contribute and are skipped.
fn axis_candidates(
    field: &DisplacementField,
    target: f64,
    axis: usize,
    n: usize,
) -> Result<Vec<u32>> {
    let (w, h) = (field.width(), field.height());
    let (lines, line_len) = if axis == 0 { (w, h) } else { (h, w) };
    let d = field.displacements();
    let bound = field.bound()[axis];
    let needed_lines = n.div_ceil(line_len).min(lines);
    let mut distances = try_collect((0..lines).map(|c| (c as f64 - target).abs()), "lines")?;
    let (_, kth, _) = distances.select_nth_unstable_by(needed_lines - 1, f64::total_cmp);
    let reach = *kth + 2.0 * bound + PRUNING_SLACK;
    let last = (lines - 1) as f64;
    let (lo, hi) = (
        (target - reach).ceil().clamp(0.0, last) as usize,
        (target + reach).floor().clamp(0.0, last) as usize,
    );
    // The range always holds the nearest lines; fall back to all of them if rounding says not.
    let (lo, hi) = if lo <= hi && hi + 1 - lo >= needed_lines {
        (lo, hi)
    } else {
        (0, lines - 1)
    };
    let key = |c: usize, v: [f32; 2]| (c as f64 + v[axis] as f64 - target).abs().to_bits();
    let mut ranked = try_with_capacity((hi + 1 - lo) * line_len, "paper candidates")?;
    if axis == 0 {
        for y in 0..h {
            for x in lo..=hi {
                let i = y * w + x;
                ranked.push((key(x, d[i]), i as u32));
            }
        }
    } else {
        for y in lo..=hi {
            for x in 0..w {
                let i = y * w + x;
                ranked.push((key(y, d[i]), i as u32));
            }
        }
    }
    Ok(smallest(ranked, n))
}

/// The smallest squared distance from `p` to `points` (infinity for none), by a direct scan:
/// the kd-tree's answer, for when the tree cannot be built.
fn nearest_by_scan(points: &[[f64; 2]], p: [f64; 2]) -> f64 {
    points
        .iter()
        .map(|q| (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2))
        .fold(f64::INFINITY, f64::min)
}

/// The integer pixel chosen by the paper's algorithm for landmark `target` with
/// `n_candidates` candidates per axis (clipped to the pixel count; must be >= 1).
pub fn recover(
    field: &DisplacementField,
    target: [f64; 2],
    n_candidates: usize,
) -> Result<[f64; 2]> {
    let w = field.width();
    let n = n_candidates.clamp(1, w * field.height());
    let x_set = axis_candidates(field, target[0], 0, n)?;
    let y_set = axis_candidates(field, target[1], 1, n)?;
    let pixel = |i: u32| [(i as usize % w) as f64, (i as usize / w) as f64];

    let mut x_members: HashSet<u32> = HashSet::new();
    x_members
        .try_reserve(x_set.len())
        .map_err(|_| Error::Allocation {
            what: "paper candidate set",
            bytes: x_set.len().saturating_mul(std::mem::size_of::<u32>()),
        })?;
    x_members.extend(x_set.iter().copied());
    let residual2 = |i: u32| {
        let (x, y) = (i as usize % w, i as usize / w);
        let s = field.source(x, y);
        (s[0] - target[0]).powi(2) + (s[1] - target[1]).powi(2)
    };
    let common = y_set
        .iter()
        .copied()
        .filter(|i| x_members.contains(i))
        .map(|i| (residual2(i), i))
        .min_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    if let Some((_, i)) = common {
        return Ok(pixel(i));
    }
    let y_points = try_collect(y_set.iter().map(|&i| pixel(i)), "paper candidates")?;
    let nearest: Box<dyn Fn([f64; 2]) -> f64> =
        match ImmutableKdTree::<f64, 2>::new_from_slice(&y_points) {
            Ok(tree) => Box::new(move |p| {
                tree.query(&p)
                    .nearest_one::<SquaredEuclidean<f64>>()
                    .execute()
                    .distance
            }),
            // Not expected for distinct finite points; a direct scan gives the same answer.
            Err(_) => Box::new(|p| nearest_by_scan(&y_points, p)),
        };
    x_set
        .iter()
        .map(|&i| (nearest(pixel(i)), i))
        .min_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)))
        .map_or(Ok([0.0, 0.0]), |(_, i)| Ok(pixel(i)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_scan_fallback_gives_the_kd_tree_distance() {
        // Distinct pixels, as the Y candidates are; queries inside, beside and far from them.
        let mut rng = crate::rng::PortableRng::new(11);
        let mut pixel = |n: f64| [(rng.next_f64() * n).floor(), (rng.next_f64() * n).floor()];
        let mut points: Vec<[f64; 2]> = (0..300).map(|_| pixel(40.0)).collect();
        points.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
        points.dedup();
        let tree = ImmutableKdTree::<f64, 2>::new_from_slice(&points).unwrap();
        for _ in 0..200 {
            let [x, y] = pixel(60.0);
            let p = [x - 10.0, y - 10.0];
            let expected = tree
                .query(&p)
                .nearest_one::<SquaredEuclidean<f64>>()
                .execute()
                .distance;
            assert_eq!(nearest_by_scan(&points, p), expected, "query {p:?}");
        }
        assert_eq!(nearest_by_scan(&[], [1.0, 2.0]), f64::INFINITY);
    }

    #[test]
    fn selection_breaks_ties_by_index() {
        let keys = [3.0f64, 1.0, 1.0, 0.5, 1.0, 2.0];
        let ranked = || -> Vec<(u64, u32)> {
            keys.iter()
                .enumerate()
                .map(|(i, k)| (k.to_bits(), i as u32))
                .collect()
        };
        let mut got = smallest(ranked(), 3);
        got.sort();
        assert_eq!(got, vec![1, 2, 3]);
        assert_eq!(smallest(ranked(), 6).len(), 6);
    }

    /// The unpruned definition: all pixels ranked by (key, index).
    fn brute_force(field: &DisplacementField, target: f64, axis: usize, n: usize) -> Vec<u32> {
        let w = field.width();
        let mut ranked: Vec<(u64, u32)> = field
            .displacements()
            .iter()
            .enumerate()
            .map(|(i, v)| {
                let c = if axis == 0 { i % w } else { i / w } as f64;
                ((c + v[axis] as f64 - target).abs().to_bits(), i as u32)
            })
            .collect();
        ranked.sort();
        ranked.truncate(n);
        ranked.into_iter().map(|(_, i)| i).collect()
    }

    #[test]
    fn pruned_selection_equals_brute_force() {
        let imp = crate::rng::sample_impulses(70, 90, 4, 200.0, 3).unwrap();
        let field = DisplacementField::from_impulses(
            70,
            90,
            &imp,
            200.0,
            12.0,
            &crate::parallel::Executor::Serial,
        )
        .unwrap();
        for (target, n) in [
            (10.3, 1),
            (45.0, 200),
            (-30.0, 77),
            (200.0, 5000),
            (0.0, 6300),
        ] {
            for axis in 0..2 {
                let mut got = axis_candidates(&field, target, axis, n).unwrap();
                let mut want = brute_force(&field, target, axis, n);
                got.sort();
                want.sort();
                assert_eq!(got, want, "target {target}, axis {axis}, n {n}");
            }
        }
    }

    #[test]
    fn finds_the_planted_pixel() {
        // Zero field except one pixel that pulls exactly from the landmark.
        let (h, w) = (40, 50);
        let mut dx = vec![0.0f32; h * w];
        let mut dy = vec![0.0f32; h * w];
        let planted = (12usize, 30usize);
        let target = [20.0, 5.0];
        dx[planted.1 * w + planted.0] = (target[0] - planted.0 as f64) as f32;
        dy[planted.1 * w + planted.0] = (target[1] - planted.1 as f64) as f32;
        let field = DisplacementField::from_arrays(h, w, &dx, &dy).unwrap();
        // With n = 1 only the exact pixels qualify on each axis: (20, 5) on both.
        assert_eq!(recover(&field, target, 200).unwrap(), [20.0, 5.0]);
        // Move the natural preimage away: shift everything except the planted pixel.
        let mut dx = vec![100.0f32; h * w];
        let mut dy = vec![100.0f32; h * w];
        dx[planted.1 * w + planted.0] = (target[0] - planted.0 as f64) as f32;
        dy[planted.1 * w + planted.0] = (target[1] - planted.1 as f64) as f32;
        let field = DisplacementField::from_arrays(h, w, &dx, &dy).unwrap();
        assert_eq!(recover(&field, target, 5).unwrap(), [12.0, 30.0]);
    }

    #[test]
    fn kd_tree_branch_returns_the_closest_pair() {
        // Everything is shifted by +50 except planted pixels: A = (4, 20) and B = (5, 20) map
        // exactly to x = 10, C = (9, 3) maps exactly to y = 10; X and Y are disjoint.
        let (h, w) = (30, 30);
        let mut dx = vec![50.0f32; h * w];
        let mut dy = vec![50.0f32; h * w];
        dx[20 * w + 4] = 6.0;
        dx[20 * w + 5] = 5.0;
        dy[3 * w + 9] = 7.0;
        let field = DisplacementField::from_arrays(h, w, &dx, &dy).unwrap();
        // n = 1: X = {A} (tie with B, lower index), Y = {C}.
        assert_eq!(recover(&field, [10.0, 10.0], 1).unwrap(), [4.0, 20.0]);
        // n = 2: X = {A, B}, Y = {C, (0, 0)}; |B - C|^2 = 305 < |A - C|^2 = 314.
        assert_eq!(recover(&field, [10.0, 10.0], 2).unwrap(), [5.0, 20.0]);
    }

    #[test]
    fn pruning_keeps_far_lines_that_displacements_bring_close() {
        // 100 x 50 (columns x rows), zero except column 64 pulled 5 px towards x = 50: its 50
        // pixels have key 9, and with the 950 pixels of keys 0-9 in columns 41-59 they are the
        // 1000 nearest, so column 64 (14 lines away; the pruning keeps 10 + 2 * 5 + 1) must be
        // scanned. Kills `(c - target).abs()` -> `(c / target).abs()` in axis_candidates (the
        // range then shrinks to columns 39-61). A one-column field (a range of one line) kills
        // the candidate capacity's `hi + 1 - lo` -> `hi - 1 - lo` (an underflow).
        let (h, w) = (50, 100);
        let mut dx = vec![0.0f32; h * w];
        for y in 0..h {
            dx[y * w + 64] = -5.0;
        }
        let field = DisplacementField::from_arrays(h, w, &dx, &vec![0.0; h * w]).unwrap();
        let line = DisplacementField::from_arrays(30, 1, &[0.5; 30], &[0.0; 30]).unwrap();
        for (field, target, axis, n) in [
            (&field, 50.0, 0, 1000),
            (&line, 0.2, 0, 10),
            (&line, 7.0, 1, 4),
        ] {
            let mut got = axis_candidates(field, target, axis, n).unwrap();
            let mut want = brute_force(field, target, axis, n);
            got.sort();
            want.sort();
            assert_eq!(got, want, "target {target}, axis {axis}, n {n}");
        }
    }
}
