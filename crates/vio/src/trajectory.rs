//! Trajectory figures against the truth, as `evo` computes them, and TUM files.
//!
//! - ATE: the RMSE of the position error, no alignment (the VIO starts at the known launch
//!   pose; `evo_ape tum truth est` without `-a`).
//! - RPE over `delta` metres: evo's `evo_rpe --delta D --delta_unit m --pairs_from_reference`
//!   (translation part):
//!   consecutive pose pairs (i, j) with j the first pose at least `delta` metres of true path
//!   after i, the next pair starting at j; the error of each pair is the translation of
//!   `(Q_i⁻¹ Q_j)⁻¹ (P_i⁻¹ P_j)` (Q truth, P estimate).
//! - Drift: the final position error over the path length, and the RPE's mean over `delta`.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use std::io::Write;

/// A stamped pose: time `[s]`, position world ENU `[m]`, attitude body → world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Time `[s]`.
    pub t: f64,
    /// Position `[m]`.
    pub p: Vector3<f64>,
    /// Attitude.
    pub q: UnitQuaternion<f64>,
}

impl Pose {
    fn iso(&self) -> Isometry3<f64> {
        Isometry3::from_parts(Translation3::from(self.p), self.q)
    }
}

/// Path length of a trajectory `[m]`.
pub fn path_length(truth: &[Pose]) -> f64 {
    truth.windows(2).map(|w| (w[1].p - w[0].p).norm()).sum()
}

/// ATE RMSE (positions, no alignment) `[m]`; NaN for empty input.
pub fn ate_rmse(truth: &[Pose], est: &[Pose]) -> f64 {
    let n = truth.len().min(est.len());
    if n == 0 {
        return f64::NAN;
    }
    let s: f64 = (0..n).map(|i| (est[i].p - truth[i].p).norm_squared()).sum();
    (s / n as f64).sqrt()
}

/// RPE translation errors over `delta` metres of path `[m]`, with evo's pairs
/// (`evo_rpe --delta D --delta_unit m --pairs_from_reference`): consecutive segments of the true path, each starting
/// where the last ended once it is at least `delta` long.
pub fn rpe(truth: &[Pose], est: &[Pose], delta: f64) -> Vec<f64> {
    let n = truth.len().min(est.len());
    let mut ids = Vec::new();
    if n > 0 {
        ids.push(0);
    }
    let mut path = 0.0;
    for i in 1..n {
        path += (truth[i].p - truth[i - 1].p).norm();
        if path >= delta {
            ids.push(i);
            path = 0.0;
        }
    }
    ids.windows(2)
        .map(|w| {
            let (i, j) = (w[0], w[1]);
            let dq = truth[i].iso().inverse() * truth[j].iso();
            let dp = est[i].iso().inverse() * est[j].iso();
            (dq.inverse() * dp).translation.vector.norm()
        })
        .collect()
}

/// Writes poses in TUM format (`t x y z qx qy qz qw`).
pub fn write_tum(w: &mut impl Write, poses: &[Pose]) -> std::io::Result<()> {
    for p in poses {
        let q = p.q.quaternion();
        writeln!(
            w,
            "{:.6} {:.6} {:.6} {:.6} {:.9} {:.9} {:.9} {:.9}",
            p.t, p.p.x, p.p.y, p.p.z, q.i, q.j, q.k, q.w
        )?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line(n: usize, err: f64) -> (Vec<Pose>, Vec<Pose>) {
        let q = UnitQuaternion::identity();
        let truth: Vec<Pose> = (0..n)
            .map(|i| Pose {
                t: i as f64,
                p: Vector3::new(i as f64, 0.0, 1.0),
                q,
            })
            .collect();
        let est = truth
            .iter()
            .map(|p| Pose {
                p: p.p * (1.0 + err),
                ..*p
            })
            .collect();
        (truth, est)
    }

    #[test]
    fn a_scale_error_gives_its_share_of_every_segment() {
        // Estimate = truth × 1.01 along x: every 10 m segment is 0.1 m long (the z offset
        // scales too, but only differences count in the RPE).
        let (t, e) = line(50, 0.01);
        let r = rpe(&t, &e, 10.0);
        // Poses 0, 10, 20, 30, 40: four segments.
        assert_eq!(r.len(), 4);
        assert!(r.iter().all(|x| (x - 0.1).abs() < 1e-9), "{r:?}");
        assert!((path_length(&t) - 49.0).abs() < 1e-12);
        let ate = ate_rmse(&t, &e);
        assert!(ate > 0.0 && ate < 0.5);
    }
}
