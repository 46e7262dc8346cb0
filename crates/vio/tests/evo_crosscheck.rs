//! The trajectory figures of `m7 eval vio` against `evo` (PyPI, installed by
//! `.ci/install-deps`): ATE (APE translation part, no alignment) and RPE over 10 m (evo's
//! consecutive pairs, taken on the reference: `--pairs_from_reference`) on TUM files written by `vio::trajectory::write_tum`.

use nalgebra::{UnitQuaternion, Vector3};
use std::io::Write;
use std::process::Command;
use vio::trajectory::{Pose, ate_rmse, rpe, write_tum};

fn trajectories() -> (Vec<Pose>, Vec<Pose>) {
    use std::f64::consts::TAU;
    let mut truth = Vec::new();
    let mut est = Vec::new();
    for k in 0..6000 {
        let t = k as f64 / 50.0;
        let p = Vector3::new(
            10.0 - 7.5 * (TAU * t / 60.0).cos(),
            10.0 - 7.5 * (TAU * t / 43.0).cos(),
            2.0 + (TAU * t / 37.0).sin(),
        );
        let q = UnitQuaternion::from_euler_angles(
            0.05 * (TAU * t / 7.0).sin(),
            0.04 * (TAU * t / 5.0).sin(),
            0.7 * (TAU * t / 13.0).sin(),
        );
        truth.push(Pose { t, p, q });
        // A drifting estimate: 1 % scale, a yaw drift of 0.01 rad/min about the start, and
        // a deterministic wobble.
        let yaw = UnitQuaternion::from_euler_angles(0.0, 0.0, 0.01 * t / 60.0);
        let e = yaw * ((p - truth[0].p) * 1.01)
            + truth[0].p
            + Vector3::new(
                0.003 * (t * 3.1).sin(),
                0.002 * (t * 2.3).cos(),
                0.001 * (t * 1.7).sin(),
            );
        est.push(Pose {
            t,
            p: e,
            q: yaw * q,
        });
    }
    (truth, est)
}

#[test]
fn ate_and_rpe_match_evo() {
    let (truth, est) = trajectories();
    let dir = std::env::temp_dir().join(format!("m7_evo_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (rt, re) = (dir.join("truth.tum"), dir.join("est.tum"));
    for (path, poses) in [(&rt, &truth), (&re, &est)] {
        let mut w = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
        write_tum(&mut w, poses).unwrap();
        w.flush().unwrap();
    }
    let script = format!(
        r#"
from evo.tools import file_interface
from evo.core import metrics
ref = file_interface.read_tum_trajectory_file({rt:?})
est = file_interface.read_tum_trajectory_file({re:?})
ape = metrics.APE(metrics.PoseRelation.translation_part)
ape.process_data((ref, est))
rpe = metrics.RPE(metrics.PoseRelation.translation_part, delta=10.0, delta_unit=metrics.Unit.meters, all_pairs=False, pairs_from_reference=True)
rpe.process_data((ref, est))
print(ape.get_statistic(metrics.StatisticsType.rmse), rpe.get_statistic(metrics.StatisticsType.mean), len(rpe.error))
"#,
        rt = rt.display().to_string(),
        re = re.display().to_string()
    );
    let out = Command::new("python3")
        .arg("-c")
        .arg(&script)
        .output()
        .expect("python3 runs (install it with .ci/install-deps)");
    assert!(
        out.status.success(),
        "evo failed (pip install evo, as .ci/install-deps does): {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    let v: Vec<f64> = text
        .split_whitespace()
        .map(|x| x.parse().unwrap())
        .collect();
    let (evo_ate, evo_rpe, evo_pairs) = (v[0], v[1], v[2] as usize);
    let ours = rpe(&truth, &est, 10.0);
    let ours_mean = ours.iter().sum::<f64>() / ours.len() as f64;
    let ate = ate_rmse(&truth, &est);
    std::fs::remove_dir_all(&dir).ok();
    assert!(
        ate > 0.05,
        "the estimate must drift for the check to mean anything: {ate}"
    );
    assert!((ate - evo_ate).abs() < 1e-5, "ATE {ate} vs evo {evo_ate}");
    assert_eq!(ours.len(), evo_pairs, "RPE pairs");
    assert!(
        (ours_mean - evo_rpe).abs() < 1e-5,
        "RPE {ours_mean} vs evo {evo_rpe}"
    );
}
