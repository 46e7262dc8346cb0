//! Global nearest-neighbour association: the optimal assignment of detections to tracks
//! (Kuhn–Munkres, O(n³)) under a gate, with "unassigned" allowed on both sides.

use nalgebra::{DMatrix, DVector};

/// The minimum-cost assignment of rows to columns of a rectangular `cost` matrix (every row
/// gets a distinct column when rows ≤ columns; otherwise every column a distinct row).
/// Returns, per row, its column or `None`. Costs must be finite.
pub fn hungarian(cost: &DMatrix<f64>) -> Vec<Option<usize>> {
    let (rows, cols) = cost.shape();
    if rows == 0 || cols == 0 {
        return vec![None; rows];
    }
    // Work on a square matrix (pad with zeros), e-maxx's potentials formulation, 1-based.
    let n = rows.max(cols);
    let a = |i: usize, j: usize| -> f64 {
        if i < rows && j < cols {
            cost[(i, j)]
        } else {
            0.0
        }
    };
    let mut u = vec![0.0; n + 1];
    let mut v = vec![0.0; n + 1];
    let mut p = vec![0usize; n + 1]; // p[j]: row matched to column j (1-based, 0 = none)
    let mut way = vec![0usize; n + 1];
    for i in 1..=n {
        p[0] = i;
        let mut j0 = 0usize;
        let mut minv = vec![f64::INFINITY; n + 1];
        let mut used = vec![false; n + 1];
        loop {
            used[j0] = true;
            let i0 = p[j0];
            let mut delta = f64::INFINITY;
            let mut j1 = 0usize;
            for j in 1..=n {
                if !used[j] {
                    let cur = a(i0 - 1, j - 1) - u[i0] - v[j];
                    if cur < minv[j] {
                        minv[j] = cur;
                        way[j] = j0;
                    }
                    if minv[j] < delta {
                        delta = minv[j];
                        j1 = j;
                    }
                }
            }
            for j in 0..=n {
                if used[j] {
                    u[p[j]] += delta;
                    v[j] -= delta;
                } else {
                    minv[j] -= delta;
                }
            }
            j0 = j1;
            if p[j0] == 0 {
                break;
            }
        }
        loop {
            let j1 = way[j0];
            p[j0] = p[j1];
            j0 = j1;
            if j0 == 0 {
                break;
            }
        }
    }
    let mut out = vec![None; rows];
    for (j, &i) in p.iter().enumerate().skip(1) {
        if (1..=rows).contains(&i) && j <= cols {
            out[i - 1] = Some(j - 1);
        }
    }
    out
}

/// A track's predicted measurement for association.
#[derive(Debug, Clone, PartialEq)]
pub struct Predicted {
    /// Predicted measurement mean.
    pub z: DVector<f64>,
    /// Its innovation covariance `S` (measurement noise included).
    pub s: DMatrix<f64>,
}

/// Squared Mahalanobis distance `(z − ẑ)ᵀ S⁻¹ (z − ẑ)`, `None` when `S` is not positive
/// definite.
pub fn mahalanobis2(p: &Predicted, z: &DVector<f64>) -> Option<f64> {
    let c = p.s.clone().cholesky()?;
    let d = z - &p.z;
    let y = c.solve(&d);
    Some(d.dot(&y))
}

/// Global nearest neighbour: assigns detections to tracks minimising the summed negative
/// log-likelihood `d² + ln det S` over the pairs inside the gate `d² ≤ gate` (a χ² quantile),
/// each track and each detection used at most once; a pair outside the gate is never made.
/// Returns, per track, the detection it takes.
pub fn gnn(tracks: &[Predicted], detections: &[DVector<f64>], gate: f64) -> Vec<Option<usize>> {
    let (nt, nd) = (tracks.len(), detections.len());
    let mut cost = DMatrix::from_element(nt, nd, f64::INFINITY);
    let mut miss = vec![0.0; nt];
    for (i, t) in tracks.iter().enumerate() {
        let ln_det =
            t.s.clone()
                .cholesky()
                .map(|c| 2.0 * c.l().diagonal().iter().map(|x| x.ln()).sum::<f64>())
                .unwrap_or(0.0);
        for (j, z) in detections.iter().enumerate() {
            if let Some(d2) = mahalanobis2(t, z)
                && d2 <= gate
            {
                cost[(i, j)] = d2 + ln_det;
            }
        }
        miss[i] = gate + ln_det;
    }
    gnn_costs(&cost, &miss)
}

/// Global nearest neighbour on precomputed costs: `cost[(track, detection)]` (infinite or NaN
/// outside the gate) and each track's cost of taking nothing, `miss` (any pair cheaper than
/// its track's miss cost beats leaving the track empty; conflicts resolve globally).
/// Returns, per track, the detection it takes.
pub fn gnn_costs(cost: &DMatrix<f64>, miss: &[f64]) -> Vec<Option<usize>> {
    let (nt, nd) = cost.shape();
    if nt == 0 || nd == 0 {
        return vec![None; nt];
    }
    // Columns: the detections, then one "miss" column per track.
    let big = 1e9;
    let mut full = DMatrix::from_element(nt, nd + nt, big);
    for i in 0..nt {
        for j in 0..nd {
            let c = cost[(i, j)];
            if c.is_finite() {
                full[(i, j)] = c;
            }
        }
        full[(i, nd + i)] = if miss[i].is_finite() {
            miss[i]
        } else {
            big / 2.0
        };
    }
    hungarian(&full)
        .into_iter()
        .enumerate()
        .map(|(i, c)| c.filter(|&j| j < nd && full[(i, j)] < big))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn brute(cost: &DMatrix<f64>) -> f64 {
        // rows ≤ cols: minimum over injective maps rows → cols.
        fn rec(c: &DMatrix<f64>, r: usize, used: &mut Vec<bool>) -> f64 {
            if r == c.nrows() {
                return 0.0;
            }
            let mut best = f64::INFINITY;
            for j in 0..c.ncols() {
                if !used[j] {
                    used[j] = true;
                    best = best.min(c[(r, j)] + rec(c, r + 1, used));
                    used[j] = false;
                }
            }
            best
        }
        rec(cost, 0, &mut vec![false; cost.ncols()])
    }

    #[test]
    fn hungarian_is_optimal_against_brute_force() {
        let mut z = 0x2545_f491_4f6c_dd1du64;
        let mut next = || {
            z ^= z << 13;
            z ^= z >> 7;
            z ^= z << 17;
            (z >> 11) as f64 / (1u64 << 53) as f64
        };
        for trial in 0..300 {
            let rows = 1 + trial % 6;
            let cols = rows + (trial / 6) % 3;
            let cost = DMatrix::from_fn(rows, cols, |_, _| (next() * 100.0).round());
            let a = hungarian(&cost);
            let mut seen = vec![false; cols];
            let mut total = 0.0;
            for (i, j) in a.iter().enumerate() {
                let j = j.expect("every row assigned when rows ≤ cols");
                assert!(!std::mem::replace(&mut seen[j], true), "column used twice");
                total += cost[(i, j)];
            }
            assert_eq!(total, brute(&cost), "trial {trial}: {cost}");
        }
    }

    #[test]
    fn more_rows_than_columns_leaves_the_dearest_rows_out() {
        let cost = DMatrix::from_row_slice(3, 1, &[5.0, 1.0, 3.0]);
        assert_eq!(hungarian(&cost), vec![None, Some(0), None]);
    }

    #[test]
    fn gnn_respects_the_gate_and_finds_the_global_optimum() {
        let p = |x: f64, y: f64| Predicted {
            z: DVector::from_vec(vec![x, y]),
            s: DMatrix::identity(2, 2) * 0.01,
        };
        let d = |x: f64, y: f64| DVector::from_vec(vec![x, y]);
        // Greedy would give track 0 the detection at 0.05 and leave track 1 with nothing in
        // its gate; the global optimum crosses.
        let tracks = [p(0.0, 0.0), p(0.1, 0.0)];
        let dets = [d(0.05, 0.0), d(-0.12, 0.0), d(5.0, 5.0)];
        let a = gnn(&tracks, &dets, 9.21);
        assert_eq!(a, vec![Some(1), Some(0)]);
        // A detection outside every gate is never assigned.
        let a = gnn(&tracks[..1], &dets[2..], 9.21);
        assert_eq!(a, vec![None]);
        assert_eq!(gnn(&tracks, &[], 9.21), vec![None, None]);
    }
}
