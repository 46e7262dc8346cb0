//! Minimum snap through waypoints for given segment durations.
//!
//! Each segment is a degree-7 polynomial per axis, written internally in normalised time
//! `s = τ/T ∈ [0, 1]` for conditioning. The cost is `Σ ∫ |d⁴p/dτ⁴|² dτ` over x, y, z (and, on
//! its own, yaw).
//!
//! - [`closed_form`]: the optimum's necessary conditions make one square linear system per
//!   axis: positions at both ends of every segment, continuity of derivatives 1..6 at every
//!   interior knot, and at each end of the trajectory, per derivative r ∈ {1, 2, 3}, either
//!   its given value or — if free — the natural condition `d^(7−r)p = 0` (from integrating
//!   `δ∫(p⁗)²` by parts). x, y, z share the matrix (one LU for three right-hand sides).
//! - [`qp`]: the same cost as a clarabel QP with continuity up to snap only, so the solver is
//!   free where the closed form imposes C⁵, C⁶ and natural ends; with no inequality it must
//!   land on the closed form (a test checks). Inequalities are linear in the Bernstein
//!   coefficients of each segment, so they hold on the whole segment (convex hull), which is
//!   conservative but never violated between samples.

use crate::PlanError;
use crate::poly::{FALLING, N_AXES, N_COEFF, Trajectory};
use nalgebra::{DMatrix, DVector};

/// A waypoint: a position the trajectory passes through at a knot, and optionally a yaw.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Waypoint {
    /// Position, world ENU `[m]`.
    pub position: [f64; 3],
    /// Yaw, ENU (0 = east, CCW positive) `[rad]`; `None` keeps the previous waypoint's.
    pub yaw: Option<f64>,
}

impl Waypoint {
    /// A waypoint at `position` keeping the yaw.
    pub fn at(position: [f64; 3]) -> Waypoint {
        Waypoint {
            position,
            yaw: None,
        }
    }
}

/// The derivatives at one end of the trajectory; `None` = free (chosen by the optimiser).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Boundary {
    /// Velocity, world ENU `[m/s]`.
    pub velocity: Option<[f64; 3]>,
    /// Acceleration, world ENU `[m/s^2]`.
    pub acceleration: Option<[f64; 3]>,
    /// Jerk, world ENU `[m/s^3]`.
    pub jerk: Option<[f64; 3]>,
    /// Yaw rate `[rad/s]`.
    pub yaw_rate: Option<f64>,
    /// Yaw acceleration `[rad/s^2]`.
    pub yaw_acceleration: Option<f64>,
}

impl Boundary {
    /// At rest: zero velocity, acceleration, jerk, yaw rate and yaw acceleration.
    pub fn rest() -> Boundary {
        Boundary {
            velocity: Some([0.0; 3]),
            acceleration: Some([0.0; 3]),
            jerk: Some([0.0; 3]),
            yaw_rate: Some(0.0),
            yaw_acceleration: Some(0.0),
        }
    }

    /// Everything free.
    pub fn free() -> Boundary {
        Boundary {
            velocity: None,
            acceleration: None,
            jerk: None,
            yaw_rate: None,
            yaw_acceleration: None,
        }
    }

    /// Derivatives 1..=3 of position axis `ax`.
    fn axis(&self, ax: usize) -> [Option<f64>; 3] {
        [
            self.velocity.map(|v| v[ax]),
            self.acceleration.map(|v| v[ax]),
            self.jerk.map(|v| v[ax]),
        ]
    }

    /// Derivatives 1..=3 of yaw; yaw jerk is zero where the position's jerk is given and free
    /// where it is free (so that yaw usually shares the position axes' matrix).
    fn yaw(&self) -> [Option<f64>; 3] {
        [self.yaw_rate, self.yaw_acceleration, self.jerk.map(|_| 0.0)]
    }
}

/// An axis-aligned box a segment must stay inside (world ENU `[m]`).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Corridor {
    /// Segment index.
    pub segment: usize,
    /// Lower corner `[m]`.
    pub min: [f64; 3],
    /// Upper corner `[m]`.
    pub max: [f64; 3],
}

/// A vertical keep-out column (an obstacle robot's pole), infinite in z.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Column {
    /// Centre, world ENU x, y `[m]`.
    pub centre: [f64; 2],
    /// Radius `[m]`.
    pub radius: f64,
}

/// Inequality constraints (all optional; none = closed form).
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Constraints {
    /// Altitude floor and ceiling, world ENU z `[m]`.
    pub altitude: Option<[f64; 2]>,
    /// Per-segment boxes.
    pub corridors: Vec<Corridor>,
    /// Keep-out columns.
    pub keep_out: Vec<Column>,
    /// Extra clearance around every column `[m]`.
    pub keep_out_margin: f64,
    /// Per-axis speed limit |vx|, |vy|, |vz| `[m/s]`.
    pub max_velocity: Option<[f64; 3]>,
    /// Sub-intervals per segment on which the convex-hull bounds are imposed (0 = 4): more
    /// is less conservative and a bigger QP.
    pub hull_pieces: usize,
}

fn c_pieces(c: &Constraints) -> usize {
    if c.hull_pieces == 0 { 4 } else { c.hull_pieces }
}

impl Constraints {
    /// True when there is no inequality (the closed form applies).
    pub fn is_empty(&self) -> bool {
        self.altitude.is_none()
            && self.corridors.is_empty()
            && self.keep_out.is_empty()
            && self.max_velocity.is_none()
    }
}

/// A planning problem: waypoints, end conditions, constraints.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Problem {
    /// At least two; the first is the start.
    pub waypoints: Vec<Waypoint>,
    /// Conditions at the start.
    pub start: Boundary,
    /// Conditions at the end.
    pub end: Boundary,
    /// Inequality constraints.
    pub constraints: Constraints,
}

impl Problem {
    /// Rest to rest through `points`, no constraints, yaw held at 0.
    pub fn rest_to_rest(points: &[[f64; 3]]) -> Problem {
        Problem {
            waypoints: points.iter().map(|&p| Waypoint::at(p)).collect(),
            start: Boundary::rest(),
            end: Boundary::rest(),
            constraints: Constraints::default(),
        }
    }

    /// Number of segments.
    pub fn segments(&self) -> usize {
        self.waypoints.len().saturating_sub(1)
    }

    /// The straight-line length of every segment `[m]`.
    pub fn segment_lengths(&self) -> Vec<f64> {
        self.waypoints
            .windows(2)
            .map(|w| dist3(w[0].position, w[1].position))
            .collect()
    }

    /// The yaw at every waypoint, unwrapped so that consecutive yaws differ by at most π.
    pub fn yaws(&self) -> Vec<f64> {
        let mut out = Vec::with_capacity(self.waypoints.len());
        let mut prev = self.waypoints.first().and_then(|w| w.yaw).unwrap_or(0.0);
        for w in &self.waypoints {
            let y = match w.yaw {
                Some(y) => {
                    let d = (y - prev + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                        - std::f64::consts::PI;
                    prev + d
                }
                None => prev,
            };
            out.push(y);
            prev = y;
        }
        out
    }

    /// Checks the problem before any solve: counts, finiteness, duplicates and whether the
    /// waypoints satisfy the constraints at all.
    pub fn validate(&self) -> Result<(), PlanError> {
        let n = self.waypoints.len();
        if n < 2 {
            return Err(PlanError::TooFewWaypoints(n));
        }
        let nonfinite = |what: String| PlanError::NonFinite { what };
        for (i, w) in self.waypoints.iter().enumerate() {
            if w.position.iter().any(|x| !x.is_finite()) {
                return Err(nonfinite(format!("waypoint {i}'s position")));
            }
            if w.yaw.is_some_and(|y| !y.is_finite()) {
                return Err(nonfinite(format!("waypoint {i}'s yaw")));
            }
        }
        for (name, b) in [("start", &self.start), ("end", &self.end)] {
            let vecs = [b.velocity, b.acceleration, b.jerk];
            let scalars = [b.yaw_rate, b.yaw_acceleration];
            if vecs.iter().flatten().flatten().any(|x| !x.is_finite())
                || scalars.iter().flatten().any(|x| !x.is_finite())
            {
                return Err(nonfinite(format!("the {name} state")));
            }
        }
        for i in 0..n - 1 {
            if dist3(self.waypoints[i].position, self.waypoints[i + 1].position) < 1e-3 {
                return Err(PlanError::DuplicateWaypoint { index: i });
            }
        }
        let c = &self.constraints;
        if let Some([floor, ceiling]) = c.altitude {
            if !floor.is_finite() || !ceiling.is_finite() || floor > ceiling {
                return Err(nonfinite("the altitude limits (floor <= ceiling)".into()));
            }
            for (i, w) in self.waypoints.iter().enumerate() {
                let z = w.position[2];
                if z < floor || z > ceiling {
                    return Err(PlanError::WaypointOutsideAltitude {
                        index: i,
                        z,
                        floor,
                        ceiling,
                    });
                }
            }
        }
        for k in &c.corridors {
            if k.segment + 1 >= n {
                return Err(PlanError::Infeasible(format!(
                    "a corridor names segment {} of {}",
                    k.segment,
                    n - 1
                )));
            }
            let inside = |p: [f64; 3]| (0..3).all(|a| p[a] >= k.min[a] && p[a] <= k.max[a]);
            if !inside(self.waypoints[k.segment].position)
                || !inside(self.waypoints[k.segment + 1].position)
            {
                return Err(PlanError::CorridorExcludesWaypoint { segment: k.segment });
            }
        }
        if let Some(v) = c.max_velocity
            && v.iter().any(|x| !(x.is_finite() && *x > 0.0))
        {
            return Err(nonfinite("max_velocity (each > 0)".into()));
        }
        if !(c.keep_out_margin.is_finite() && c.keep_out_margin >= 0.0) {
            return Err(nonfinite("keep_out_margin (>= 0)".into()));
        }
        for (ci, col) in c.keep_out.iter().enumerate() {
            if col.centre.iter().any(|x| !x.is_finite()) || !(col.radius.is_finite()) {
                return Err(nonfinite(format!("keep-out column {ci}")));
            }
            let r = col.radius + c.keep_out_margin;
            for (i, w) in self.waypoints.iter().enumerate() {
                let d = ((w.position[0] - col.centre[0]).powi(2)
                    + (w.position[1] - col.centre[1]).powi(2))
                .sqrt();
                if d <= r {
                    return Err(PlanError::WaypointInKeepOut {
                        index: i,
                        column: ci,
                    });
                }
            }
            for s in 0..n - 1 {
                let (_, d) = separating_plane(
                    self.waypoints[s].position,
                    self.waypoints[s + 1].position,
                    col.centre,
                );
                if d <= r {
                    return Err(PlanError::SegmentCrossesKeepOut {
                        segment: s,
                        column: ci,
                    });
                }
            }
        }
        Ok(())
    }
}

fn dist3(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// The unit normal (x, y) from a column's centre towards the closest point of the segment
/// `a → b` (horizontal projection), and that distance `[m]`.
fn separating_plane(a: [f64; 3], b: [f64; 3], c: [f64; 2]) -> ([f64; 2], f64) {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let l2 = dx * dx + dy * dy;
    let u = if l2 > 0.0 {
        (((c[0] - a[0]) * dx + (c[1] - a[1]) * dy) / l2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let p = [a[0] + u * dx - c[0], a[1] + u * dy - c[1]];
    let d = (p[0] * p[0] + p[1] * p[1]).sqrt();
    if d > 0.0 {
        ([p[0] / d, p[1] / d], d)
    } else {
        ([1.0, 0.0], 0.0)
    }
}

fn check_durations(problem: &Problem, durations: &[f64]) -> Result<(), PlanError> {
    problem.validate()?;
    if durations.len() != problem.segments() {
        return Err(PlanError::Infeasible(format!(
            "{} durations for {} segments",
            durations.len(),
            problem.segments()
        )));
    }
    for (i, &d) in durations.iter().enumerate() {
        if !(d.is_finite() && d > 0.0) {
            return Err(PlanError::BadDuration {
                segment: i,
                value: d,
            });
        }
    }
    Ok(())
}

/// Row `d^r/ds^r [1, s, …, s^7]` at `s` (0 or 1).
fn basis_row(r: usize, at_end: bool) -> [f64; N_COEFF] {
    let mut row = [0.0; N_COEFF];
    for k in r..N_COEFF {
        row[k] = FALLING[r][k] * if at_end { 1.0 } else { (k == r) as u8 as f64 };
    }
    row
}

/// The closed-form system's matrix for `durations` and a free/fixed pattern per end.
fn system(durations: &[f64], start: [bool; 3], end: [bool; 3]) -> DMatrix<f64> {
    let m = durations.len();
    let n = N_COEFF * m;
    let mut a = DMatrix::zeros(n, n);
    let mut row = 0;
    let put = |a: &mut DMatrix<f64>, row: usize, seg: usize, vals: [f64; N_COEFF], f: f64| {
        for k in 0..N_COEFF {
            a[(row, N_COEFF * seg + k)] += vals[k] * f;
        }
    };
    for i in 0..m {
        put(&mut a, row, i, basis_row(0, false), 1.0);
        put(&mut a, row + 1, i, basis_row(0, true), 1.0);
        row += 2;
    }
    for j in 1..m {
        let ratio = durations[j] / durations[j - 1];
        for r in 1..=6 {
            put(&mut a, row, j - 1, basis_row(r, true), ratio.powi(r as i32));
            put(&mut a, row, j, basis_row(r, false), -1.0);
            row += 1;
        }
    }
    for r in 1..=3 {
        let d = if start[r - 1] { r } else { 7 - r };
        put(&mut a, row, 0, basis_row(d, false), 1.0);
        row += 1;
    }
    for r in 1..=3 {
        let d = if end[r - 1] { r } else { 7 - r };
        put(&mut a, row, m - 1, basis_row(d, true), 1.0);
        row += 1;
    }
    debug_assert_eq!(row, n);
    a
}

/// The right-hand side for one axis (same row order as [`system`]).
fn rhs(durations: &[f64], w: &[f64], start: [Option<f64>; 3], end: [Option<f64>; 3]) -> Vec<f64> {
    let m = durations.len();
    let mut b = vec![0.0; N_COEFF * m];
    for i in 0..m {
        b[2 * i] = w[i];
        b[2 * i + 1] = w[i + 1];
    }
    let base = 2 * m + 6 * (m - 1);
    for r in 1..=3 {
        b[base + r - 1] = start[r - 1].map_or(0.0, |v| v * durations[0].powi(r as i32));
        b[base + 2 + r] = end[r - 1].map_or(0.0, |v| v * durations[m - 1].powi(r as i32));
    }
    b
}

/// Normalised-time coefficients → coefficients in τ `[s]`.
fn to_tau(a: &[f64], durations: &[f64], seg: usize) -> [f64; N_COEFF] {
    let mut c = [0.0; N_COEFF];
    let t = durations[seg];
    let mut tk = 1.0;
    for k in 0..N_COEFF {
        c[k] = a[N_COEFF * seg + k] / tk;
        tk *= t;
    }
    c
}

/// The minimum-snap trajectory for `durations` `[s]`, ignoring `problem.constraints`
/// (see [`solve`]).
pub fn closed_form(problem: &Problem, durations: &[f64]) -> Result<Trajectory, PlanError> {
    ClosedForm::new(problem, durations)?.solve(problem, 1.0)
}

type Lu = nalgebra::linalg::LU<f64, nalgebra::Dyn, nalgebra::Dyn>;

/// The closed form's factorised system for one set of durations. The matrix depends only on
/// the ratios of consecutive durations, so every uniform scaling `σ·T` of them reuses it
/// (only the right-hand side changes): the minimum-time search's scale phase costs one
/// factorisation.
pub struct ClosedForm {
    durations: Vec<f64>,
    lu_pos: Lu,
    lu_yaw: Option<Lu>,
}

impl ClosedForm {
    /// Factorises the system for `problem`'s end-state pattern and `durations` `[s]`.
    pub fn new(problem: &Problem, durations: &[f64]) -> Result<ClosedForm, PlanError> {
        check_durations(problem, durations)?;
        let pos_start = problem.start.axis(0).map(|o| o.is_some());
        let pos_end = problem.end.axis(0).map(|o| o.is_some());
        let lu_pos = system(durations, pos_start, pos_end).lu();
        let yaw_start = problem.start.yaw().map(|o| o.is_some());
        let yaw_end = problem.end.yaw().map(|o| o.is_some());
        let lu_yaw = if (yaw_start, yaw_end) == (pos_start, pos_end) {
            None
        } else {
            Some(system(durations, yaw_start, yaw_end).lu())
        };
        Ok(ClosedForm {
            durations: durations.to_vec(),
            lu_pos,
            lu_yaw,
        })
    }

    /// The minimum-snap trajectory for durations `sigma · T` (`problem` must be the one
    /// given to [`ClosedForm::new`]).
    pub fn solve(&self, problem: &Problem, sigma: f64) -> Result<Trajectory, PlanError> {
        if !(sigma.is_finite() && sigma > 0.0) {
            return Err(PlanError::BadDuration {
                segment: 0,
                value: sigma,
            });
        }
        let durations: Vec<f64> = self.durations.iter().map(|d| d * sigma).collect();
        let m = durations.len();
        let mut coeffs = vec![[[0.0; N_COEFF]; N_AXES]; m];
        let yaws = problem.yaws();
        let mut w = Vec::with_capacity(m + 1);
        for ax in 0..N_AXES {
            w.clear();
            let (s, e, lu) = if ax < 3 {
                w.extend(problem.waypoints.iter().map(|p| p.position[ax]));
                (problem.start.axis(ax), problem.end.axis(ax), &self.lu_pos)
            } else {
                w.extend_from_slice(&yaws);
                (
                    problem.start.yaw(),
                    problem.end.yaw(),
                    self.lu_yaw.as_ref().unwrap_or(&self.lu_pos),
                )
            };
            let b = DVector::from_vec(rhs(&durations, &w, s, e));
            let x = lu
                .solve(&b)
                .ok_or_else(|| PlanError::Solver("the minimum-snap system is singular".into()))?;
            for (i, c) in coeffs.iter_mut().enumerate() {
                c[ax] = to_tau(x.as_slice(), &durations, i);
            }
        }
        Ok(Trajectory { durations, coeffs })
    }
}

/// `∫₀¹ p⁗(s)² ds = aᵀ Q a` for normalised coefficients.
fn snap_gram() -> [[f64; N_COEFF]; N_COEFF] {
    let mut q = [[0.0; N_COEFF]; N_COEFF];
    for k in 4..N_COEFF {
        for l in 4..N_COEFF {
            q[k][l] = FALLING[4][k] * FALLING[4][l] / (k + l - 7) as f64;
        }
    }
    q
}

/// `Σ ∫ |snap|² dτ` over x, y, z of a trajectory `[m² s⁻⁷]`.
pub fn snap_cost(tr: &Trajectory) -> f64 {
    let q = snap_gram();
    let mut j = 0.0;
    for (i, &t) in tr.durations.iter().enumerate() {
        for ax in 0..3 {
            let c = &tr.coeffs[i][ax];
            // In τ: ∫₀ᵀ (Σ F4_k c_k τ^(k−4))² dτ = Σ_kl F4_k F4_l c_k c_l T^(k+l−7)/(k+l−7).
            for k in 4..N_COEFF {
                for l in 4..N_COEFF {
                    j += q[k][l] * c[k] * c[l] * t.powi((k + l - 7) as i32);
                }
            }
        }
    }
    j
}

fn binom(n: usize, k: usize) -> f64 {
    (0..k).fold(1.0, |acc, i| acc * (n - i) as f64 / (i + 1) as f64)
}

/// Bernstein coefficients on `[s0, s1] ⊂ [0, 1]` of a degree-7 polynomial in normalised time,
/// as rows over its power coefficients: re-parametrise `s = s0 + (s1 − s0) u`, then
/// `b_j = Σ_{k≤j} C(j,k)/C(7,k) ã_k`. By the convex-hull property the polynomial lies between
/// the smallest and largest `b_j` on that interval.
fn bernstein_on(s0: f64, s1: f64) -> [[f64; N_COEFF]; N_COEFF] {
    let h = s1 - s0;
    // ã_j = Σ_k a_k C(k, j) s0^(k−j) h^j.
    let mut shift = [[0.0; N_COEFF]; N_COEFF];
    for (j, row) in shift.iter_mut().enumerate() {
        for (k, x) in row.iter_mut().enumerate().skip(j) {
            *x = binom(k, j) * s0.powi((k - j) as i32) * h.powi(j as i32);
        }
    }
    let mut b = [[0.0; N_COEFF]; N_COEFF];
    for (j, bj) in b.iter_mut().enumerate() {
        for i in 0..=j {
            let w = binom(j, i) / binom(7, i);
            for (k, x) in bj.iter_mut().enumerate() {
                *x += w * shift[i][k];
            }
        }
    }
    b
}

/// Hull rows of every sub-interval of `[0, 1]` split in `pieces`.
fn hull_rows(pieces: usize) -> Vec<[f64; N_COEFF]> {
    let k = pieces.max(1);
    (0..k)
        .flat_map(|i| bernstein_on(i as f64 / k as f64, (i + 1) as f64 / k as f64))
        .collect()
}

/// Rows over power coefficients of the derivative `d/ds` (degree 6 written as degree 7).
fn times_derivative(rows: &[[f64; N_COEFF]]) -> Vec<[f64; N_COEFF]> {
    rows.iter()
        .map(|r| {
            let mut o = [0.0; N_COEFF];
            // (p')_j = (j+1) a_{j+1}: row·p' = Σ_j r_j (j+1) a_{j+1}.
            for j in 0..N_COEFF - 1 {
                o[j + 1] = r[j] * (j + 1) as f64;
            }
            o
        })
        .collect()
}

/// The minimum-snap trajectory for `durations` with `problem.constraints` as a clarabel QP.
/// x, y, z are one QP (keep-out half-planes couple x and y); yaw, unconstrained, is the closed
/// form.
pub fn qp(problem: &Problem, durations: &[f64]) -> Result<Trajectory, PlanError> {
    use clarabel::algebra::CscMatrix;
    use clarabel::solver::{
        DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus,
        SupportedConeT, ZeroConeT,
    };
    check_durations(problem, durations)?;
    let m = durations.len();
    let nv = 3 * N_COEFF * m;
    let var = |ax: usize, seg: usize, k: usize| (seg * 3 + ax) * N_COEFF + k;
    // Cost, upper triangle, scaled so the largest block is O(1).
    let q = snap_gram();
    let tmin = durations.iter().cloned().fold(f64::INFINITY, f64::min);
    let (mut pi, mut pj, mut pv) = (vec![], vec![], vec![]);
    for (seg, &t) in durations.iter().enumerate() {
        let w = 2.0 * (tmin / t).powi(7);
        for ax in 0..3 {
            for k in 4..N_COEFF {
                for l in k..N_COEFF {
                    pi.push(var(ax, seg, k));
                    pj.push(var(ax, seg, l));
                    pv.push(w * q[k][l]);
                }
            }
        }
    }
    let p = CscMatrix::new_from_triplets(nv, nv, pi, pj, pv);
    let qlin = vec![0.0; nv];
    // Constraint rows: equalities first, then inequalities (A x ≤ b).
    let mut rows: Vec<Vec<(usize, f64)>> = Vec::new();
    let mut b: Vec<f64> = Vec::new();
    for ax in 0..3 {
        let s = problem.start.axis(ax);
        let e = problem.end.axis(ax);
        for seg in 0..m {
            for (end, wi) in [(false, seg), (true, seg + 1)] {
                let r = basis_row(0, end);
                rows.push((0..N_COEFF).map(|k| (var(ax, seg, k), r[k])).collect());
                b.push(problem.waypoints[wi].position[ax]);
            }
        }
        for j in 1..m {
            let ratio = durations[j] / durations[j - 1];
            for r in 1..=4 {
                let a1 = basis_row(r, true);
                let a0 = basis_row(r, false);
                let mut row: Vec<(usize, f64)> = (0..N_COEFF)
                    .map(|k| (var(ax, j - 1, k), a1[k] * ratio.powi(r as i32)))
                    .collect();
                row.extend((0..N_COEFF).map(|k| (var(ax, j, k), -a0[k])));
                rows.push(row);
                b.push(0.0);
            }
        }
        for r in 1..=3 {
            if let Some(v) = s[r - 1] {
                let a0 = basis_row(r, false);
                rows.push((0..N_COEFF).map(|k| (var(ax, 0, k), a0[k])).collect());
                b.push(v * durations[0].powi(r as i32));
            }
            if let Some(v) = e[r - 1] {
                let a1 = basis_row(r, true);
                rows.push((0..N_COEFF).map(|k| (var(ax, m - 1, k), a1[k])).collect());
                b.push(v * durations[m - 1].powi(r as i32));
            }
        }
    }
    let n_eq = rows.len();
    let bern = hull_rows(c_pieces(&problem.constraints));
    let c = &problem.constraints;
    let bound = |rows: &mut Vec<Vec<(usize, f64)>>,
                 b: &mut Vec<f64>,
                 ax: usize,
                 seg: usize,
                 lo: f64,
                 hi: f64| {
        for bj in &bern {
            let row: Vec<(usize, f64)> = (0..N_COEFF).map(|k| (var(ax, seg, k), bj[k])).collect();
            rows.push(row.iter().map(|&(i, v)| (i, -v)).collect());
            b.push(-lo);
            rows.push(row);
            b.push(hi);
        }
    };
    if let Some([floor, ceiling]) = c.altitude {
        for seg in 0..m {
            bound(&mut rows, &mut b, 2, seg, floor, ceiling);
        }
    }
    for k in &c.corridors {
        for ax in 0..3 {
            bound(&mut rows, &mut b, ax, k.segment, k.min[ax], k.max[ax]);
        }
    }
    for col in &c.keep_out {
        for seg in 0..m {
            let (n, _) = separating_plane(
                problem.waypoints[seg].position,
                problem.waypoints[seg + 1].position,
                col.centre,
            );
            let d = n[0] * col.centre[0] + n[1] * col.centre[1] + col.radius + c.keep_out_margin;
            // n·B_j(x, y) ≥ d  ⇔  −n·B_j ≤ −d.
            for bj in &bern {
                let mut row = Vec::with_capacity(2 * N_COEFF);
                for k in 0..N_COEFF {
                    row.push((var(0, seg, k), -n[0] * bj[k]));
                    row.push((var(1, seg, k), -n[1] * bj[k]));
                }
                rows.push(row);
                b.push(-d);
            }
        }
    }
    if let Some(vmax) = c.max_velocity {
        // Velocity = (dp/ds) / T: hull rows of the derivative.
        let dbern = times_derivative(&bern);
        for (seg, &t) in durations.iter().enumerate() {
            for (ax, &vm) in vmax.iter().enumerate() {
                for dj in &dbern {
                    let row: Vec<(usize, f64)> =
                        (0..N_COEFF).map(|k| (var(ax, seg, k), dj[k] / t)).collect();
                    rows.push(row.iter().map(|&(i, v)| (i, -v)).collect());
                    b.push(vm);
                    rows.push(row);
                    b.push(vm);
                }
            }
        }
    }
    let n_ineq = rows.len() - n_eq;
    let (mut ai, mut aj, mut av) = (vec![], vec![], vec![]);
    for (r, row) in rows.iter().enumerate() {
        for &(j, v) in row {
            if v != 0.0 {
                ai.push(r);
                aj.push(j);
                av.push(v);
            }
        }
    }
    let a = CscMatrix::new_from_triplets(rows.len(), nv, ai, aj, av);
    let mut cones: Vec<SupportedConeT<f64>> = vec![ZeroConeT(n_eq)];
    if n_ineq > 0 {
        cones.push(NonnegativeConeT(n_ineq));
    }
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .build()
        .map_err(|e| PlanError::Solver(e.to_string()))?;
    let mut solver = DefaultSolver::new(&p, &qlin, &a, &b, &cones, settings)
        .map_err(|e| PlanError::Solver(format!("{e:?}")))?;
    solver.solve();
    match solver.solution.status {
        SolverStatus::Solved | SolverStatus::AlmostSolved => {}
        SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => {
            return Err(PlanError::Infeasible(
                "no snap-continuous trajectory with these durations satisfies the altitude, corridor, keep-out and speed constraints together".into(),
            ));
        }
        s => return Err(PlanError::Solver(format!("clarabel ended with {s:?}"))),
    }
    let x = &solver.solution.x;
    // Yaw by the closed form (it has no inequality).
    let yaw_tr = closed_form(problem, durations)?;
    let mut coeffs = vec![[[0.0; N_COEFF]; N_AXES]; m];
    for (seg, cs) in coeffs.iter_mut().enumerate() {
        for (ax, c) in cs.iter_mut().enumerate().take(3) {
            let a: Vec<f64> = (0..N_COEFF).map(|k| x[var(ax, seg, k)]).collect();
            let t = durations[seg];
            let mut tk = 1.0;
            for k in 0..N_COEFF {
                c[k] = a[k] / tk;
                tk *= t;
            }
        }
        cs[3] = yaw_tr.coeffs[seg][3];
    }
    Ok(Trajectory {
        durations: durations.to_vec(),
        coeffs,
    })
}

/// The minimum-snap trajectory for `durations`: the closed form when there is no inequality
/// constraint, the QP otherwise.
pub fn solve(problem: &Problem, durations: &[f64]) -> Result<Trajectory, PlanError> {
    if problem.constraints.is_empty() {
        closed_form(problem, durations)
    } else {
        qp(problem, durations)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bernstein_hulls_bound_the_polynomial_and_touch_it_at_the_ends() {
        let a = [0.3, -1.2, 4.0, 2.0, -7.0, 3.0, 1.5, -0.8];
        let p = |s: f64| (0..8).map(|k| a[k] * s.powi(k as i32)).sum::<f64>();
        for (s0, s1) in [(0.0, 1.0), (0.25, 0.5), (0.75, 1.0)] {
            let b = bernstein_on(s0, s1);
            let coef: Vec<f64> = b
                .iter()
                .map(|r| (0..8).map(|k| r[k] * a[k]).sum())
                .collect();
            assert!((coef[0] - p(s0)).abs() < 1e-12 && (coef[7] - p(s1)).abs() < 1e-12);
            let lo = coef.iter().cloned().fold(f64::INFINITY, f64::min);
            let hi = coef.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
            for i in 0..=200 {
                let s = s0 + (s1 - s0) * i as f64 / 200.0;
                assert!(p(s) >= lo - 1e-12 && p(s) <= hi + 1e-12);
            }
        }
        // The derivative rows give the derivative's hull: its end coefficients are p'.
        let d = times_derivative(&[bernstein_on(0.0, 1.0)[0], bernstein_on(0.0, 1.0)[7]]);
        let dp1: f64 = (1..8).map(|k| k as f64 * a[k]).sum();
        let v0: f64 = (0..8).map(|k| d[0][k] * a[k]).sum();
        let v1: f64 = (0..8).map(|k| d[1][k] * a[k]).sum();
        assert!((v0 - a[1]).abs() < 1e-12 && (v1 - dp1).abs() < 1e-12);
    }
}
