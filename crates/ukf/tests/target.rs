//! The target prediction against Monte Carlo (the exact mean motion applied to 40,000 samples of
//! the prior) and against the competition firmware itself (`arena_sim::firmware`, noise
//! segments included).

use arena_sim::firmware::{Pose2, Profile, Switches, TargetFirmware, drive};
use nalgebra::{DMatrix, DVector};
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use ukf::target::{Gaussian, Mixture, TargetModel};
use ukf::wrap_angle;

/// Headings unwrapped onto one branch around `centre` (the prediction spreads them over about
/// π, so they are compared as numbers, not by circular statistics).
fn unwrap(h: f64, centre: f64) -> f64 {
    centre + wrap_angle(h - centre)
}

/// Sample mean and covariance over (x, y, heading), headings unwrapped around `centre`.
fn moments(samples: &[DVector<f64>], centre: f64) -> (DVector<f64>, DMatrix<f64>) {
    let v: Vec<DVector<f64>> = samples
        .iter()
        .map(|s| DVector::from_vec(vec![s[0], s[1], unwrap(s[2], centre)]))
        .collect();
    let n = v.len() as f64;
    let m = v.iter().fold(DVector::zeros(3), |a, s| a + s) / n;
    let p = v.iter().fold(DMatrix::zeros(3, 3), |a, s| {
        let d = s - &m;
        a + &d * d.transpose()
    }) / (n - 1.0);
    (m, p)
}

/// The mixture's moments the same way, and their errors against Monte Carlo's.
fn error(mix: &Mixture, m: &DVector<f64>, p: &DMatrix<f64>, centre: f64) -> (f64, f64) {
    let comps: Vec<(f64, DVector<f64>, DMatrix<f64>)> = mix
        .components
        .iter()
        .map(|(w, g)| {
            let mu = DVector::from_vec(vec![g.mean[0], g.mean[1], unwrap(g.mean[2], centre)]);
            (*w, mu, g.cov.view((0, 0), (3, 3)).into_owned())
        })
        .collect();
    let mm = comps
        .iter()
        .fold(DVector::zeros(3), |a, (w, mu, _)| a + mu * *w);
    let pm = comps.iter().fold(DMatrix::zeros(3, 3), |a, (w, mu, c)| {
        let d = mu - &mm;
        a + (c + &d * d.transpose()) * *w
    });
    ((mm - m).norm(), (pm - p).norm() / p.norm())
}

#[test]
fn the_split_mixture_matches_monte_carlo_across_the_reversal() {
    let model = TargetModel {
        heading_diffusion: 0.0,
        position_diffusion: 0.0,
        phase_diffusion: 0.0,
        ..TargetModel::firmware()
    };
    // 1 s (± 0.6 s) before the reversal, 3 s ahead: most samples start the spin inside the
    // horizon, some finish it, some do not start it.
    let prior = Gaussian {
        mean: DVector::from_vec(vec![10.0, 10.0, 0.3, 19.0]),
        cov: DMatrix::from_row_slice(
            4,
            4,
            &[
                0.010, 0.002, 0.0, 0.01, //
                0.002, 0.010, 0.0, 0.0, //
                0.0, 0.0, 0.010, 0.0, //
                0.01, 0.0, 0.0, 0.36,
            ],
        ),
    };
    let l = prior.cov.clone().cholesky().unwrap().l();
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(7);
    let samples: Vec<DVector<f64>> = (0..40_000)
        .map(|_| {
            let z = DVector::from_fn(4, |_, _| StandardNormal.sample(&mut rng));
            model.propagate(&(&prior.mean + &l * z), 3.0)
        })
        .collect();
    // Headings run from 0.3 (not yet spun) down through 0.3 − π (spun): centre the branch.
    let centre = 0.3 - std::f64::consts::FRAC_PI_2;
    let (m, p) = moments(&samples, centre);
    let mix = model.predict(&prior, 3.0);
    let single = model.predict_single(&prior, 3.0);
    let (em, ep) = error(&mix, &m, &p, centre);
    let (sm, sp) = error(&single, &m, &p, centre);
    eprintln!(
        "{} components; mean error {em:.4} (single UT {sm:.4}), covariance error {:.1} % (single {:.1} %)",
        mix.components.len(),
        100.0 * ep,
        100.0 * sp
    );
    assert!(mix.components.len() >= 3 && mix.components.len() <= ukf::target::MAX_COMPONENTS);
    assert!(
        em < 0.01 && ep < 0.05,
        "mixture: mean {em}, covariance {ep}"
    );
    assert!(
        ep < 0.5 * sp && em < sm,
        "the split must beat one UT: {ep} vs {sp}, {em} vs {sm}"
    );
}

#[test]
fn the_firmware_lands_inside_the_predicted_distribution() {
    // 300 firmware runs with independent noise from one start; predict 6 s ahead of t = 16 s
    // from each run's true state at 16 s (tight prior) and check coverage of the truth.
    let model = TargetModel::firmware();
    let (t0, horizon, dt) = (16.0, 6.0, 0.005);
    let mut inside = 0;
    let runs = 300;
    for seed in 0..runs {
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(1000 + seed);
        let mut fw = TargetFirmware::new(Profile::Firmware);
        let mut pose = Pose2 {
            x: 10.0,
            y: 10.0,
            heading: 0.7,
        };
        let mut at = |t_end: f64, fw: &mut TargetFirmware, pose: &mut Pose2, t: &mut f64| {
            while *t < t_end - 1e-9 {
                let w = fw.step((*t * 1e9).round() as u64, Switches::default(), &mut rng);
                *pose = drive(*pose, w, dt);
                *t += dt;
            }
        };
        let mut t = 0.0;
        at(t0, &mut fw, &mut pose, &mut t);
        let start = DVector::from_vec(vec![pose.x, pose.y, wrap_angle(pose.heading), t0 % 20.0]);
        at(t0 + horizon, &mut fw, &mut pose, &mut t);
        let truth = DVector::from_vec(vec![pose.x, pose.y, wrap_angle(pose.heading)]);
        let prior = Gaussian {
            mean: start,
            cov: DMatrix::from_diagonal(&DVector::from_vec(vec![1e-6, 1e-6, 1e-6, 1e-4])),
        };
        let mix = model.predict(&prior, horizon);
        // Inside the 95 % region of some component (x, y, heading; χ²₃ 95 % = 7.81).
        let hit = mix.components.iter().any(|(_, g)| {
            let mut d = truth.clone() - g.mean.rows(0, 3);
            d[2] = wrap_angle(d[2]);
            let s = g.cov.view((0, 0), (3, 3)).into_owned();
            s.cholesky().is_some_and(|c| d.dot(&c.solve(&d)) <= 7.81)
        });
        inside += usize::from(hit);
    }
    let coverage = inside as f64 / runs as f64;
    eprintln!(
        "firmware truth inside the predicted 95 % region: {:.1} %",
        100.0 * coverage
    );
    assert!(coverage >= 0.90, "coverage {coverage}");
}

#[test]
fn the_shared_phase_comes_from_every_target_and_ignores_bump_spins() {
    // Ten targets under the real firmware, bumped at random times; the tracker would observe
    // each 180° spin start with 0.15 s of noise. Timer reversals and bump spins both look like
    // 180° spins: the estimator must find the timer's 0 s and reject the bumps.
    use rand::RngExt;
    use ukf::phase::{Sample, SharedPhase};
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(3);
    let mut est = SharedPhase::new(20.0);
    let (mut timer_spins, mut bump_spins, mut bumps_rejected) = (0, 0, 0);
    let dt = 0.005;
    for robot in 0..10u64 {
        let mut fw = TargetFirmware::new(Profile::Firmware);
        let mut frng = rand_pcg::Pcg64Mcg::seed_from_u64(100 + robot);
        let mut was_spinning = false;
        let bump_at: Vec<f64> = (0..3).map(|_| rng.random_range(5.0..95.0)).collect();
        let mut t = 0.0f64;
        while t < 100.0 {
            let bump = bump_at.iter().any(|b| (t - b).abs() < dt / 2.0);
            let sw = Switches {
                front_bump: bump,
                ..Default::default()
            };
            fw.step((t * 1e9).round() as u64, sw, &mut frng);
            let mode = fw.mode();
            let spinning = matches!(mode, arena_sim::TargetMode::Spin { .. });
            if spinning && !was_spinning {
                let timer = matches!(
                    mode,
                    arena_sim::TargetMode::Spin {
                        cause: arena_sim::firmware::SpinCause::Timer,
                        ..
                    }
                );
                let observed = t + 0.15 * rng.random_range(-1.7..1.7);
                let r = est.add(observed, 0.15);
                if timer {
                    timer_spins += 1;
                } else {
                    bump_spins += 1;
                    bumps_rejected += usize::from(r == Sample::Rejected);
                }
            }
            was_spinning = spinning;
            t += dt;
        }
    }
    let (t0, sd) = est.estimate().unwrap();
    let err = t0.min(20.0 - t0);
    eprintln!(
        "timer spins {timer_spins}, bump spins {bump_spins} ({bumps_rejected} rejected): t0 = {t0:.3} s ± {sd:.3} s"
    );
    assert!(timer_spins >= 40 && bump_spins >= 10);
    assert!(err < 0.05, "phase off by {err} s");
    assert!(
        bumps_rejected as f64 >= 0.8 * bump_spins as f64,
        "{bumps_rejected}/{bump_spins}"
    );
}
