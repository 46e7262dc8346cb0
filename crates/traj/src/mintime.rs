//! Minimum time: segment durations as short as the motors allow, verified before returning.
//!
//! The forces a segment asks for above or below hover grow as its duration shrinks
//! (acceleration ∝ T⁻², the torques from snap ∝ T⁻⁴). With `e_i` the segment's worst motor
//! excursion from hover as a fraction of the room to the limit (`e ≤ 1` is within limits):
//!
//! 1. **Allocation.** The relative durations: a few steps of gradient descent on the snap cost
//!    at a fixed total (Richter, Bry & Roy), on log-durations with a numerical gradient. (A
//!    first attempt balanced every segment to its own limit, `T_i ← T_i e_i^(1/3)`; segments
//!    are coupled through their knots and it diverged, 12.2 s instead of 5.5 s on the
//!    five-waypoint case.)
//! 2. **Scale.** One factor `σ` on all durations, found by regula falsi (Illinois) on
//!    `ln e(ln σ)`, so that the worst excursion (16 samples per segment, the largest refined
//!    by a five-point search around it) is just inside the limits. The closed form's matrix
//!    depends only on duration ratios, so the whole phase uses one factorisation.
//! 3. **Verify.** Every motor force at every `verify_step` (1 ms by default) and at each
//!    segment's end, four instants per call as SIMD lanes of the same flatness code
//!    (`Model::motor_forces_x4`). If any is outside `[f_min, f_max]` the durations grow by
//!    0.5 % and the check runs again; a trajectory is only returned once it passes, otherwise
//!    the result is a [`PlanError`].
//!
//! On the five-waypoint case the result (5.38 s) is 1.9 % slower than a coordinate search
//! over the allocation with the true objective (5.28 s), at a fraction of the cost.
//!
//! The coarse samples only steer the search; the dense check decides.

use crate::flat::Model;
use crate::minsnap::{self, Problem};
use crate::poly::{ForceEval, Trajectory};
use crate::{GRAVITY, PlanError};
use nalgebra::SimdValue;

/// Tuning of the minimum-time search.
#[derive(Debug, Clone, PartialEq)]
pub struct MinTimeOptions {
    /// Spacing of the final dense check of the motor forces `[s]`.
    pub verify_step: f64,
    /// Samples per segment that steer the search.
    pub coarse_samples: usize,
    /// Most iterations of the allocation descent (4 gave the shortest total over 60 random
    /// problems; more converge on the snap optimum, which is not the time optimum).
    pub max_iterations: usize,
    /// Motor force limits used instead of the vehicle's `[N]` (e.g. to keep control
    /// authority in reserve); each must lie within the vehicle's own limits.
    pub force_limits: Option<[f64; 2]>,
    /// Largest horizontal specific thrust the plan may ask for, `|p̈_xy + k ṗ_xy|` (the
    /// horizontal acceleration with the drag it overcomes; `≈ g tan(tilt)` near hover)
    /// `[m/s²]`; `None` = only the motors limit it. Set it at or under the autopilot's
    /// `MPC_ACC_HOR_MAX`, which otherwise clamps the plan's feed-forward (and tracks it
    /// 0.38 m RMS on the square at 14 N instead of 0.05 m), and to keep the attitude changes
    /// slow enough for the camera-based estimator.
    pub max_horizontal_accel: Option<f64>,
    /// Durations to start from `[s]` (the paper's style: a 10 s allocation); `None` = from
    /// distances and the thrust-limited acceleration.
    pub initial_durations: Option<Vec<f64>>,
}

impl Default for MinTimeOptions {
    fn default() -> Self {
        MinTimeOptions {
            verify_step: 1e-3,
            coarse_samples: 16,
            max_iterations: 4,
            force_limits: None,
            max_horizontal_accel: None,
            initial_durations: None,
        }
    }
}

/// The result of a minimum-time plan.
#[derive(Debug, Clone, PartialEq)]
pub struct MinTimeReport {
    /// The verified trajectory.
    pub trajectory: Trajectory,
    /// Its duration `[s]`.
    pub total_time: f64,
    /// Minimum-snap solves done.
    pub solves: usize,
    /// Largest motor force on the dense check `[N]`.
    pub peak_motor_force: f64,
    /// Smallest motor force on the dense check `[N]`.
    pub min_motor_force: f64,
    /// Instants the dense check evaluated.
    pub verified_samples: usize,
    /// The limits the trajectory was verified against `[N]`.
    pub force_limits: [f64; 2],
    /// Largest horizontal specific thrust on the dense check `[m/s²]`.
    pub peak_horizontal_accel: f64,
}

/// The dense check's findings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Verification {
    /// Largest motor force `[N]`.
    pub peak: f64,
    /// Smallest motor force `[N]`.
    pub min: f64,
    /// Instants evaluated.
    pub samples: usize,
    /// Largest horizontal specific thrust `|t_xy|` `[m/s²]`.
    pub peak_horizontal: f64,
    /// Time of the worst violation `[s]`, if any.
    pub violation_at: Option<f64>,
}

/// Checks every motor force at spacing `step` `[s]` (and at every segment end) against
/// `limits` `[N]`. Free fall (no defined attitude) counts as a violation.
pub fn verify(model: &Model, tr: &Trajectory, limits: [f64; 2], step: f64) -> Verification {
    verify_with(model, tr, limits, None, step)
}

/// [`verify`], and the horizontal specific thrust against `max_horizontal` `[m/s²]` where
/// given (an excess counts as a violation like a motor force's).
pub fn verify_with(
    model: &Model,
    tr: &Trajectory,
    limits: [f64; 2],
    max_horizontal: Option<f64>,
    step: f64,
) -> Verification {
    let mut v = Verification {
        peak: f64::NEG_INFINITY,
        min: f64::INFINITY,
        samples: 0,
        peak_horizontal: 0.0,
        violation_at: None,
    };
    // A horizontal excess in [m/s²] is weighed as the force excess it takes per motor.
    let per_accel = model.vehicle.mass / 4.0;
    let mut worst = 0.0;
    let mut t0 = 0.0;
    for (i, &d) in tr.durations.iter().enumerate() {
        let seg = ForceEval::new(&tr.coeffs[i], model.drag_per_mass());
        let n = (d / step).ceil().max(1.0) as usize;
        // Four instants per call (SIMD lanes); the last group repeats the segment's end.
        let mut k = 0;
        while k <= n {
            let taus: [f64; 4] = std::array::from_fn(|l| ((k + l).min(n) as f64 * step).min(d));
            let (t, yr, sc) = seg.at_x4(taus);
            let hor = horizontal_x4(&t);
            let forces = model.motor_forces_x4(t, yr, sc);
            for (l, f) in forces.iter().enumerate() {
                if k + l > n {
                    break;
                }
                v.samples += 1;
                let horizontal = hor[l];
                v.peak_horizontal = v.peak_horizontal.max(horizontal);
                if let Some(a) = max_horizontal {
                    let over = (horizontal - a) * per_accel;
                    if over > worst {
                        worst = over;
                        v.violation_at = Some(t0 + taus[l]);
                    }
                }
                match f {
                    Some(f) => {
                        for &x in f {
                            v.peak = v.peak.max(x);
                            v.min = v.min.min(x);
                            let over = (x - limits[1]).max(limits[0] - x);
                            if over > worst {
                                worst = over;
                                v.violation_at = Some(t0 + taus[l]);
                            }
                        }
                    }
                    None => {
                        v.min = v.min.min(0.0);
                        if f64::INFINITY > worst {
                            worst = f64::INFINITY;
                            v.violation_at = Some(t0 + taus[l]);
                        }
                    }
                }
            }
            k += 4;
        }
        t0 += d;
    }
    v
}

/// The horizontal specific thrust `|t_xy|` of four lanes of `ForceEval::at_x4`'s `t` `[m/s²]`.
fn horizontal_x4(t: &[nalgebra::Vector3<simba::simd::WideF64x4>; 3]) -> [f64; 4] {
    std::array::from_fn(|l| t[0].x.extract(l).hypot(t[0].y.extract(l)))
}

/// Worst motor excursion from hover per segment, as a fraction of the room to the limit
/// (≤ 1 is within limits): the largest of `n` samples, refined around it (the peak usually
/// falls between samples).
/// With `max_horizontal` `[m/s²]`, the horizontal specific thrust as a fraction of it counts
/// too.
fn excursions(
    model: &Model,
    tr: &Trajectory,
    limits: [f64; 2],
    max_horizontal: Option<f64>,
    n: usize,
    out: &mut Vec<f64>,
) {
    let h = model.hover_motor_force();
    let (up, down) = (limits[1] - h, h - limits[0]);
    out.clear();
    for (i, &d) in tr.durations.iter().enumerate() {
        let seg = ForceEval::new(&tr.coeffs[i], model.drag_per_mass());
        let excursion = |f: &Option<[f64; 4]>, hor: f64| {
            let e = match f {
                Some(f) => f
                    .iter()
                    .fold(0.0_f64, |e, &x| e.max((x - h) / up).max((h - x) / down)),
                None => 10.0,
            };
            match max_horizontal {
                Some(a) => e.max(hor / a),
                None => e,
            }
        };
        let dt = d / (n - 1) as f64;
        let (mut best, mut best_k) = (f64::NEG_INFINITY, 0);
        let mut k = 0;
        while k < n {
            let taus: [f64; 4] = std::array::from_fn(|l| dt * (k + l).min(n - 1) as f64);
            let (t, yr, sc) = seg.at_x4(taus);
            let hor = horizontal_x4(&t);
            for (l, f) in model.motor_forces_x4(t, yr, sc).iter().enumerate() {
                let e = excursion(f, hor[l]);
                if k + l < n && e > best {
                    (best, best_k) = (e, k + l);
                }
            }
            k += 4;
        }
        // Refine on the neighbouring intervals: four interior points at a time (one SIMD
        // call), keeping the fifth around the best, five times (the bracket shrinks to 1 %).
        let (mut a, mut b) = (
            (best_k as f64 - 1.0).max(0.0) * dt,
            ((best_k + 1) as f64 * dt).min(d),
        );
        for _ in 0..5 {
            let w = (b - a) / 5.0;
            let taus: [f64; 4] = std::array::from_fn(|l| a + w * (l + 1) as f64);
            let (t, yr, sc) = seg.at_x4(taus);
            let hor = horizontal_x4(&t);
            let (mut bl, mut be) = (0, f64::NEG_INFINITY);
            for (l, f) in model.motor_forces_x4(t, yr, sc).iter().enumerate() {
                let e = excursion(f, hor[l]);
                if e > be {
                    (bl, be) = (l, e);
                }
            }
            best = best.max(be);
            (a, b) = ((taus[bl] - w).max(a), (taus[bl] + w).min(b));
        }
        out.push(best);
    }
}

/// The horizontal specific thrust an end state asks for, `|a_xy + k v_xy|` `[m/s²]` (0 when it
/// leaves the acceleration free).
fn horizontal_at(model: &Model, b: &minsnap::Boundary) -> f64 {
    let k = model.drag_per_mass();
    match b.acceleration {
        Some(a) => {
            let v = b.velocity.unwrap_or([0.0; 3]);
            (a[0] + k * v[0]).hypot(a[1] + k * v[1])
        }
        None => 0.0,
    }
}

fn check_end_thrust(
    model: &Model,
    at: &'static str,
    b: &minsnap::Boundary,
    limits: [f64; 2],
) -> Result<(), PlanError> {
    if let Some(a) = b.acceleration {
        let needed = model.collective_for(b.velocity.unwrap_or([0.0; 3]), a);
        let (min, max) = (4.0 * limits[0], 4.0 * limits[1]);
        if !(needed >= min && needed <= max) {
            return Err(PlanError::ThrustInsufficient {
                at,
                needed,
                min,
                max,
            });
        }
    }
    Ok(())
}

/// The fastest verified trajectory for `problem` (see the module notes).
pub fn plan_min_time(
    problem: &Problem,
    model: &Model,
    opts: &MinTimeOptions,
) -> Result<MinTimeReport, PlanError> {
    problem.validate()?;
    let v = &model.vehicle;
    let limits = match opts.force_limits {
        Some(l) => {
            if !(l[0] >= v.motor_min_thrust && l[1] <= v.motor_max_thrust && l[0] < l[1]) {
                return Err(PlanError::BadVehicle(format!(
                    "force limits [{}, {}] N must lie within the motors' [{}, {}] N",
                    l[0], l[1], v.motor_min_thrust, v.motor_max_thrust
                )));
            }
            l
        }
        None => [v.motor_min_thrust, v.motor_max_thrust],
    };
    let h = model.hover_motor_force();
    if !(limits[0] < h && h < limits[1]) {
        return Err(PlanError::BadVehicle(format!(
            "hover needs {h:.2} N per motor, outside the limits [{}, {}] N",
            limits[0], limits[1]
        )));
    }
    if !(opts.verify_step > 0.0 && opts.verify_step.is_finite()) || opts.coarse_samples < 2 {
        return Err(PlanError::NoFeasibleTiming(
            "verify_step must be > 0 and coarse_samples >= 2".into(),
        ));
    }
    check_end_thrust(model, "start", &problem.start, limits)?;
    check_end_thrust(model, "end", &problem.end, limits)?;
    let max_horizontal = opts.max_horizontal_accel;
    if let Some(a) = max_horizontal {
        if !(a.is_finite() && a > 0.0) {
            return Err(PlanError::BadVehicle(format!(
                "the horizontal acceleration limit must be a positive number of m/s², got {a}"
            )));
        }
        for (at, b) in [("start", &problem.start), ("end", &problem.end)] {
            let needed = horizontal_at(model, b);
            if needed > a {
                return Err(PlanError::Infeasible(format!(
                    "the {at} state needs {needed:.2} m/s² of horizontal thrust, over the limit {a} m/s²"
                )));
            }
        }
    }

    let m = problem.segments();
    let mut a_max = ((4.0 * limits[1] / v.mass).powi(2) - GRAVITY * GRAVITY).sqrt();
    if let Some(a) = max_horizontal {
        a_max = a_max.min(a);
    }
    let mut durations: Vec<f64> = match &opts.initial_durations {
        Some(d) => {
            if d.len() != m {
                return Err(PlanError::Infeasible(format!(
                    "{} initial durations for {m} segments",
                    d.len()
                )));
            }
            for (i, &x) in d.iter().enumerate() {
                if !(x.is_finite() && x > 0.0) {
                    return Err(PlanError::BadDuration {
                        segment: i,
                        value: x,
                    });
                }
            }
            d.clone()
        }
        None => problem
            .segment_lengths()
            .iter()
            .map(|d| (7.5 * d / a_max).sqrt().max(0.1))
            .collect(),
    };
    let mut solves = 0;
    let mut e = Vec::with_capacity(m);
    let n = opts.coarse_samples;

    // 1. Allocation: the relative durations that minimise the snap cost at a fixed total
    //    (Richter, Bry & Roy), by gradient descent on log-durations with a numerical gradient.
    if m > 1 {
        let total: f64 = durations.iter().sum();
        let cost = |d: &[f64], solves: &mut usize| -> Result<f64, PlanError> {
            *solves += 1;
            Ok(minsnap::snap_cost(&minsnap::solve(problem, d)?))
        };
        let mut j = cost(&durations, &mut solves)?;
        let mut step = 0.5;
        for _ in 0..opts.max_iterations {
            let mut g = vec![0.0; m];
            for i in 0..m {
                let mut d = durations.clone();
                d[i] *= 1.0 + 1e-4;
                let s: f64 = d.iter().sum();
                d.iter_mut().for_each(|x| *x *= total / s);
                g[i] = (cost(&d, &mut solves)? - j) / (1e-4 * j.max(1e-300));
            }
            let gn = g.iter().map(|x| x * x).sum::<f64>().sqrt();
            if gn.is_nan() || gn <= 1e-6 {
                break;
            }
            let mut improved = false;
            while step > 1e-3 {
                let mut d: Vec<f64> = durations
                    .iter()
                    .zip(&g)
                    .map(|(x, gi)| x * (-step * gi / gn).exp())
                    .collect();
                let s: f64 = d.iter().sum();
                d.iter_mut().for_each(|x| *x *= total / s);
                let jn = cost(&d, &mut solves)?;
                if jn < j {
                    durations = d;
                    j = jn;
                    improved = true;
                    step *= 1.5;
                    break;
                }
                step *= 0.5;
            }
            if !improved {
                break;
            }
        }
    }

    // 2. Scale: bracket, then regula falsi on the worst coarse excursion.
    // Without inequality constraints one factorisation serves every scale.
    let factored = if problem.constraints.is_empty() {
        Some(minsnap::ClosedForm::new(problem, &durations)?)
    } else {
        None
    };
    let worst = |durations: &[f64], s: f64, solves: &mut usize, e: &mut Vec<f64>| {
        let tr = match &factored {
            Some(f) => f.solve(problem, s)?,
            None => {
                let d: Vec<f64> = durations.iter().map(|x| x * s).collect();
                minsnap::solve(problem, &d)?
            }
        };
        *solves += 1;
        excursions(model, &tr, limits, max_horizontal, n, e);
        Ok::<f64, PlanError>(e.iter().cloned().fold(0.0, f64::max))
    };
    // Bracket [lo infeasible, hi feasible] in σ, starting from the power law e ∝ σ⁻² …
    let w1 = worst(&durations, 1.0, &mut solves, &mut e)?;
    let guess = if w1 > 0.0 { w1.sqrt() } else { 0.5 };
    let (mut lo, mut hi);
    let mut s = if w1 > 1.0 { guess * 1.02 } else { guess * 0.98 };
    let mut ws = worst(&durations, s, &mut solves, &mut e)?;
    if ws <= 1.0 {
        hi = (s, ws);
        loop {
            s /= 1.25;
            let w = worst(&durations, s, &mut solves, &mut e)?;
            if w > 1.0 {
                lo = (s, w);
                break;
            }
            hi = (s, w);
            if s < 1e-4 {
                return Err(PlanError::NoFeasibleTiming(
                    "the search ran away to zero time (a degenerate problem)".into(),
                ));
            }
        }
    } else {
        lo = (s, ws);
        loop {
            s *= 1.25;
            ws = worst(&durations, s, &mut solves, &mut e)?;
            if ws <= 1.0 {
                hi = (s, ws);
                break;
            }
            lo = (s, ws);
            if s > 1e4 {
                return Err(PlanError::NoFeasibleTiming(
                    "even 10⁴ times slower the motors leave their limits (check the end states)"
                        .into(),
                ));
            }
        }
    }
    // … then Illinois regula falsi on ln e(ln σ) = 0, keeping the bracket.
    let (mut glo, mut ghi) = (lo.1.ln(), hi.1.ln());
    let mut side = 0;
    for _ in 0..12 {
        if hi.0 / lo.0 - 1.0 < 1e-3 || hi.1 > 0.997 {
            break;
        }
        let (xl, xh) = (lo.0.ln(), hi.0.ln());
        let mut x = xh - ghi * (xh - xl) / (ghi - glo);
        if !(x > xl && x < xh) {
            x = 0.5 * (xl + xh);
        }
        let sm = x.exp();
        let w = worst(&durations, sm, &mut solves, &mut e)?;
        if w <= 1.0 {
            hi = (sm, w);
            ghi = w.ln();
            if side == 1 {
                glo *= 0.5;
            }
            side = 1;
        } else {
            lo = (sm, w);
            glo = w.ln();
            if side == -1 {
                ghi *= 0.5;
            }
            side = -1;
        }
    }
    let mut hi = hi.0;
    for d in durations.iter_mut() {
        *d *= hi;
    }

    // 3. Verify densely; grow until it passes.
    for _ in 0..60 {
        let tr = match &factored {
            Some(f) => f.solve(problem, hi)?,
            None => minsnap::solve(problem, &durations)?,
        };
        solves += 1;
        let ver = verify_with(model, &tr, limits, max_horizontal, opts.verify_step);
        if ver.violation_at.is_none() {
            let total_time = tr.duration();
            return Ok(MinTimeReport {
                trajectory: tr,
                total_time,
                solves,
                peak_motor_force: ver.peak,
                min_motor_force: ver.min,
                verified_samples: ver.samples,
                force_limits: limits,
                peak_horizontal_accel: ver.peak_horizontal,
            });
        }
        hi *= 1.005;
        for d in durations.iter_mut() {
            *d *= 1.005;
        }
    }
    Err(PlanError::NoFeasibleTiming(
        "the dense check kept finding motor forces outside the limits".into(),
    ))
}

/// The thrust-limited point-mass bound for a rest-to-rest straight horizontal move of `d`
/// `[m]`: bang-bang at `a_max = sqrt((4 f_max/m)² − g²)`, `T* = 2 sqrt(d/a_max)` `[s]`.
pub fn bang_bang_time(model: &Model, d: f64) -> f64 {
    let v = &model.vehicle;
    let a_max = ((4.0 * v.motor_max_thrust / v.mass).powi(2) - GRAVITY * GRAVITY).sqrt();
    2.0 * (d / a_max).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flat::Vehicle;
    use crate::minsnap::Waypoint;
    use crate::poly::ForceEval;

    #[test]
    fn the_checks_fast_path_gives_the_flatness_maps_forces() {
        let model = Model::new(&Vehicle::m7()).unwrap();
        let mut p = Problem::rest_to_rest(&[[2.0, 2.0, 1.0], [5.0, 4.0, 2.0], [7.0, 2.0, 1.5]]);
        p.waypoints[1] = Waypoint {
            position: [5.0, 4.0, 2.0],
            yaw: Some(1.0),
        };
        p.start.velocity = Some([1.0, -0.5, 0.2]);
        let tr = minsnap::closed_form(&p, &[0.9, 1.1]).unwrap();
        for (i, &d) in tr.durations.iter().enumerate() {
            let fe = ForceEval::new(&tr.coeffs[i], model.drag_per_mass());
            for k in 0..=20 {
                let tau = d * k as f64 / 20.0;
                let (t, yr, sc) = fe.at(tau);
                let fast = model.motor_forces_thrust(t, yr, sc).unwrap();
                let full = model
                    .flat_state(&tr.sample_segment(i, tau, 0.0))
                    .unwrap()
                    .motor_forces;
                for m in 0..4 {
                    assert!((fast[m] - full[m]).abs() < 1e-9, "segment {i} τ {tau}");
                }
            }
            // Four lanes at once, as the dense check runs.
            let taus = [0.0, 0.3 * d, 0.71 * d, d];
            let (t, yr, sc) = fe.at_x4(taus);
            let lanes = model.motor_forces_x4(t, yr, sc);
            for (l, &tau) in taus.iter().enumerate() {
                let full = model
                    .flat_state(&tr.sample_segment(i, tau, 0.0))
                    .unwrap()
                    .motor_forces;
                let f = lanes[l].unwrap();
                for m in 0..4 {
                    assert!((f[m] - full[m]).abs() < 1e-9, "segment {i} lane {l}");
                }
            }
        }
    }
}
