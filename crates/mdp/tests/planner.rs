//! The planner against closed forms (the firmware's straight drive, its reversal, a touch's
//! 45°), its unscented outcome against a Monte Carlo of the same motion, and its choices in
//! situations with an obvious answer.

use mdp::{
    Action, Choice, Contact, Exit, Obstacle, PlannerConfig, RobotState, Situation, Target, decide,
    outcome, rollout,
};
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};
use std::f64::consts::{FRAC_PI_2, FRAC_PI_4, PI};

fn cfg() -> PlannerConfig {
    PlannerConfig::default()
}

fn state(x: f64, y: f64, heading: f64) -> RobotState {
    RobotState {
        position: [x, y],
        heading,
        spin_remaining: 0.0,
    }
}

fn target(id: u32, x: f64, y: f64, heading: f64, sd_heading: f64) -> Target {
    Target {
        id,
        position: [x, y],
        heading,
        covariance: [
            [0.01, 0.0, 0.0],
            [0.0, 0.01, 0.0],
            [0.0, 0.0, sd_heading * sd_heading],
        ],
        spin_remaining: 0.0,
        age: 0.0,
    }
}

fn situation(targets: Vec<Target>, obstacles: Vec<Obstacle>, timer_phase: f64) -> Situation {
    Situation {
        now: 100.0,
        game_time: 100.0,
        game_length: 600.0,
        field_size: 20.0,
        drone: [10.0, 8.0, 2.5],
        timer_phase,
        timer_phase_variance: 0.01,
        targets,
        obstacles,
        current: None,
        plan: None,
    }
}

#[test]
fn a_robot_driving_north_leaves_over_the_green_edge_when_the_closed_form_says() {
    let c = cfg();
    let (exit, _, _) = rollout(
        &c,
        20.0,
        state(10.0, 19.0, FRAC_PI_2),
        0.0,
        30.0,
        100.0,
        &[],
    );
    let expect = (20.0 + c.robot_radius - 19.0) / c.robot_speed;
    match exit {
        Exit::Green(t) => assert!((t - expect).abs() < 1e-9, "{t} vs {expect}"),
        e => panic!("{e:?}"),
    }
    // West: lost over the west edge.
    let (exit, _, _) = rollout(&c, 20.0, state(1.0, 10.0, PI), 0.0, 30.0, 100.0, &[]);
    assert!(
        matches!(exit, Exit::Lost(t) if (t - (1.0 + c.robot_radius) / c.robot_speed).abs() < 1e-9)
    );
}

#[test]
fn the_reversal_stops_it_for_the_spin_and_sends_it_back() {
    let c = cfg();
    let (exit, s, _) = rollout(&c, 20.0, state(5.0, 10.0, 0.0), 0.0, 20.0, 10.0, &[]);
    assert_eq!(exit, Exit::Inside);
    let x = 5.0 + c.robot_speed * 10.0 - c.robot_speed * (20.0 - 10.0 - c.reversal_spin);
    assert!((s.position[0] - x).abs() < 1e-9, "{} vs {x}", s.position[0]);
    assert!((s.heading.rem_euclid(2.0 * PI) - PI).abs() < 1e-9);
}

#[test]
fn a_touch_turns_it_45_degrees_clockwise_only_where_the_drone_reaches_it() {
    let c = cfg();
    let start = state(10.0, 10.0, FRAC_PI_2);
    let at = [10.0, 10.0 + c.robot_speed * 2.0];
    let touch = Contact {
        t: 2.0,
        block: false,
        aim: at,
        reach: 0.3,
    };
    let (_, s, n) = rollout(&c, 20.0, start, 0.0, 4.0, 100.0, &[touch]);
    assert_eq!(n, 1);
    assert!((s.heading - FRAC_PI_4).abs() < 1e-9, "{}", s.heading);
    // The spin (45° at the firmware's rate) and then 45° north-east.
    let spin = FRAC_PI_4 / (PI / c.reversal_spin);
    let d = c.robot_speed * (4.0 - 2.0 - spin);
    assert!((s.position[0] - (10.0 + d * FRAC_PI_4.cos())).abs() < 1e-9);
    // Aimed a metre off: nothing happens.
    let miss = Contact {
        aim: [at[0] + 1.0, at[1]],
        ..touch
    };
    let (_, s, n) = rollout(&c, 20.0, start, 0.0, 4.0, 100.0, &[miss]);
    assert_eq!(n, 0);
    assert!((s.heading - FRAC_PI_2).abs() < 1e-12);
}

#[test]
fn the_unscented_outcome_matches_a_monte_carlo_of_the_same_motion() {
    // A target 4 m from the green edge, heading north ± 25°, 15 s to its reversal: some of
    // its headings reach the edge before the reversal, some do not.
    let c = cfg();
    let tg = target(0, 10.0, 16.0, FRAC_PI_2, 25f64.to_radians());
    let sit = situation(vec![tg.clone()], vec![], 5.0);
    let horizon = sit.now + 17.0;
    let ut = outcome(&c, &sit, &tg, horizon, &[]);
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(7);
    let n = 20_000;
    let sd_h = (tg.covariance[2][2] + c.heading_diffusion * 17.0).sqrt();
    let (nx, nh, np) = (
        Normal::new(0.0, 0.1).unwrap(),
        Normal::new(0.0, sd_h).unwrap(),
        Normal::new(0.0, 0.1).unwrap(),
    );
    let mut green = 0usize;
    for _ in 0..n {
        let s = state(
            10.0 + nx.sample(&mut rng),
            16.0 + nx.sample(&mut rng),
            FRAC_PI_2 + nh.sample(&mut rng),
        );
        let next_rev = sit.now + (20.0 - (5.0 + np.sample(&mut rng)));
        if let (Exit::Green(_), _, _) = rollout(&c, 20.0, s, sit.now, horizon, next_rev, &[]) {
            green += 1;
        }
    }
    let mc = green as f64 / n as f64;
    assert!(
        (ut.p_green - mc).abs() < 0.15,
        "unscented {:.3} vs Monte Carlo {mc:.3}",
        ut.p_green
    );
    assert!(ut.p_lost < 1e-9);
}

#[test]
fn a_target_heading_south_is_turned_and_one_heading_for_the_goal_is_left_alone() {
    let c = cfg();
    // 18 s to the reversal: turning it north now is worth its whole window.
    let south = situation(vec![target(3, 10.0, 12.0, -FRAC_PI_2, 0.05)], vec![], 2.0);
    let ch = decide(&c, &south);
    assert!(
        matches!(
            ch.action,
            Action::Touch {
                target: 3,
                count: 4
            } | Action::Block { target: 3 }
        ),
        "{ch:?}"
    );
    assert!(ch.gain > 0.3 && ch.success_probability > 0.5, "{ch:?}");
    // Heading for the green edge, 2 m away: nothing does better than leaving it.
    let north = situation(vec![target(4, 10.0, 18.0, FRAC_PI_2, 0.05)], vec![], 2.0);
    let ch = decide(&c, &north);
    assert_eq!(ch.action, Action::Wait, "{ch:?}");
}

#[test]
fn no_maneuver_is_planned_within_the_clearance_of_an_obstacle() {
    let c = cfg();
    let tg = target(3, 10.0, 12.0, -FRAC_PI_2, 0.05);
    // An obstacle driving along with the target, 0.8 m beside it.
    let o = Obstacle {
        position: [10.8, 12.0],
        velocity: [0.0, -c.robot_speed],
        heading: -FRAC_PI_2,
        margin: 0.0,
        angle_sigma: 0.0,
        age: 0.0,
    };
    let ch = decide(&c, &situation(vec![tg], vec![o], 2.0));
    assert_eq!(ch.action, Action::Wait, "{ch:?}");
}

#[test]
fn a_robot_heading_off_the_west_edge_is_saved() {
    let c = cfg();
    // 4 m from the west edge heading west, 15 s to the reversal: lost in 12.6 s unless turned.
    let sit = situation(vec![target(5, 4.0, 10.0, PI, 0.05)], vec![], 5.0);
    let ch = decide(&c, &sit);
    assert!(!matches!(ch.action, Action::Wait), "{ch:?}");
    assert!(ch.gain > 0.5, "{ch:?}");
}

#[test]
fn a_block_being_flown_keeps_its_landing_point_while_it_stays_feasible() {
    let c = cfg();
    // A target heading south from 14 m, 18 s to the reversal: the planner blocks it.
    let tg = |t: f64| target(3, 10.0, 14.0 - c.robot_speed * t, -FRAC_PI_2, 0.05);
    let mut sit = situation(vec![tg(0.0)], vec![], 2.0);
    sit.drone = [6.0, 8.0, 1.0];
    let first = decide(&c, &sit);
    assert_eq!(first.action, Action::Block { target: 3 }, "{first:?}");
    // One second later: the target has driven 0.33 m south, the drone has flown 1.5 m
    // towards the landing point. Planning afresh moves the landing point with the target
    // (the earliest intercept from the new position); with the plan, it is kept.
    let later = |sit: &Situation, drone: [f64; 3], plan: Option<Choice>| {
        let mut s = sit.clone();
        s.now += 1.0;
        s.game_time += 1.0;
        s.timer_phase += 1.0;
        s.targets = vec![tg(1.0)];
        s.drone = drone;
        s.plan = plan;
        s
    };
    let towards = |f: f64| {
        [
            6.0 + f * (first.aim[0] - 6.0),
            8.0 + f * (first.aim[1] - 8.0),
            1.0,
        ]
    };
    let d0 = (first.aim[0] - 6.0).hypot(first.aim[1] - 8.0);
    let moved = towards((1.5 / d0).min(1.0));
    let fresh = decide(&c, &later(&sit, moved, None));
    let kept = decide(&c, &later(&sit, moved, Some(first)));
    assert_eq!(kept.action, first.action, "{kept:?}");
    assert_eq!(kept.aim, first.aim, "the landing point is kept");
    assert_eq!(kept.at, first.at, "and the bump time");
    assert!(kept.gain > 0.2, "{kept:?}");
    let moved_by = |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).hypot(a[1] - b[1]);
    assert!(
        fresh.action != first.action || moved_by(fresh.aim, first.aim) > 0.05,
        "afresh the point moves: {fresh:?} vs {first:?}"
    );
    // A drone that went the other way can no longer stand there in time: the plan is dropped.
    let away = [first.aim[0] - 12.0, first.aim[1] - 9.0, 1.0];
    let away = [away[0].clamp(0.5, 19.5), away[1].clamp(0.5, 19.5), 1.0];
    let dropped = decide(&c, &later(&sit, away, Some(first)));
    assert!(
        dropped.action != first.action || moved_by(dropped.aim, first.aim) > 0.05,
        "an infeasible plan is not kept: {dropped:?}"
    );
}

#[test]
fn a_stale_track_is_revisited_from_the_view_distance_worth_its_chance_of_being_found() {
    let c = cfg();
    // Isotropic: the mass of a 2-D Gaussian within r is exactly 1 − exp(−r²/2σ²); against a
    // Monte Carlo of an elongated one, the bound from the larger eigenvalue is below it.
    let mut tg = target(5, 14.0, 8.0, 0.0, 0.05);
    tg.covariance = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.01]];
    let p = mdp::found_probability(&c, &tg);
    let exact = 1.0 - (-c.view_radius.powi(2) / 2.0).exp();
    assert!((p - exact).abs() < 1e-12, "{p} vs {exact}");
    tg.covariance = [[4.0, 1.0, 0.0], [1.0, 0.5, 0.0], [0.0, 0.0, 0.01]];
    let p = mdp::found_probability(&c, &tg);
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(3);
    let n = Normal::new(0.0, 1.0).unwrap();
    // Cholesky of [[4, 1], [1, 0.5]]: l11 = 2, l21 = 0.5, l22 = 0.5.
    let inside = (0..20_000)
        .filter(|_| {
            let (a, b): (f64, f64) = (n.sample(&mut rng), n.sample(&mut rng));
            let (x, y) = (2.0 * a, 0.5 * a + 0.5 * b);
            x.hypot(y) < c.view_radius
        })
        .count() as f64
        / 20_000.0;
    assert!(p <= inside && p > 0.3, "bound {p} vs Monte Carlo {inside}");
    // 10 s unseen, 6 m east of the drone: the revisit stops the view distance short of it.
    tg.covariance = [[0.2, 0.0, 0.0], [0.0, 0.2, 0.0], [0.0, 0.0, 0.01]];
    tg.age = 30.0;
    let mut sit = situation(vec![tg.clone()], vec![], 2.0);
    sit.drone = [8.0, 8.0, 1.0];
    let ch = decide(&c, &sit);
    assert_eq!(ch.action, Action::Revisit { target: 5 }, "{ch:?}");
    assert!((ch.aim[0] - (14.0 - c.view_distance)).abs() < 1e-9 && (ch.aim[1] - 8.0).abs() < 1e-9);
    assert!((ch.gain - c.revisit_weight * mdp::found_probability(&c, &tg)).abs() < 1e-12);
    // Nearer than the view distance (0.5 m west of it), or right over it: the revisit backs
    // off to the view distance, where the cameras see it (they see nothing under the drone).
    for (drone, back) in [
        ([13.5, 8.0], [14.0 - c.view_distance, 8.0]),
        ([14.0, 8.0], {
            // Toward the field's centre (10, 10).
            let n = 4f64.hypot(2.0);
            [
                14.0 - c.view_distance * 4.0 / n,
                8.0 + c.view_distance * 2.0 / n,
            ]
        }),
    ] {
        sit.drone = [drone[0], drone[1], 1.0];
        let ch = decide(&c, &sit);
        assert_eq!(ch.action, Action::Revisit { target: 5 }, "{ch:?}");
        let off = (ch.aim[0] - tg.position[0]).hypot(ch.aim[1] - tg.position[1]);
        assert!((off - c.view_distance).abs() < 1e-9, "{ch:?}");
        assert!(
            (ch.aim[0] - back[0]).abs() < 1e-9 && (ch.aim[1] - back[1]).abs() < 1e-9,
            "{ch:?}"
        );
        assert!(ch.duration > 0.0, "{ch:?}");
    }
    sit.drone = [8.0, 8.0, 1.0];
    // A wide belief is worth less than a narrow one.
    let mut wide = tg.clone();
    wide.covariance = [[9.0, 0.0, 0.0], [0.0, 9.0, 0.0], [0.0, 0.0, 0.01]];
    let ch_wide = decide(&c, &situation(vec![wide], vec![], 2.0));
    assert!(ch_wide.gain < ch.gain, "{ch_wide:?} vs {ch:?}");
}

#[test]
fn an_obstacle_track_is_kept_clear_of_by_its_uncertainty_too() {
    use msgs::{RobotTrack, Tracks, robot_kind};
    let c = cfg();
    let mut tr = Tracks {
        count: 3,
        ..Default::default()
    };
    // σ 0.5 m along its worst axis; a huge one (capped); one with a NaN covariance.
    for (i, var) in [0.25f32, 100.0, f32::NAN].into_iter().enumerate() {
        tr.tracks[i] = RobotTrack {
            id: i as u32,
            kind: robot_kind::OBSTACLE,
            position: [5.0 + i as f32, 5.0],
            heading: 0.0,
            speed: 0.33,
            covariance: [var, 0.0, 0.0, 0.0, 0.04, 0.0, 0.0, 0.0, 0.01],
            ..Default::default()
        };
    }
    let (_, obstacles, _, _) = mdp::beliefs(&c, &tr, 0.0, 0.0);
    assert_eq!(obstacles.len(), 3);
    assert!((obstacles[0].margin - c.clearance_sigmas * 0.5).abs() < 1e-6);
    assert_eq!(obstacles[1].margin, mdp::MAX_CLEARANCE_MARGIN);
    assert_eq!(obstacles[2].margin, mdp::MAX_CLEARANCE_MARGIN);
    // An obstacle driving along with the target 1.8 m beside it: every contact point is 1.8 m
    // from it, outside the clearance of a certain obstacle, inside that of one with σ 0.5 m.
    let tg = target(3, 10.0, 12.0, -FRAC_PI_2, 0.05);
    let beside = |margin: f64| Obstacle {
        position: [11.8, 12.0],
        velocity: [0.0, -c.robot_speed],
        heading: -FRAC_PI_2,
        margin,
        angle_sigma: 0.0,
        age: 0.0,
    };
    let sure = decide(&c, &situation(vec![tg.clone()], vec![beside(0.0)], 2.0));
    let unsure = decide(&c, &situation(vec![tg], vec![beside(0.5)], 2.0));
    assert_ne!(sure.action, Action::Wait, "{sure:?}");
    assert_eq!(unsure.action, Action::Wait, "{unsure:?}");
}

#[test]
fn an_obstacle_unseen_is_kept_clear_of_along_its_plausible_arc() {
    use mdp::plausible_arc;
    let c = cfg();
    let centre = [10.0, 10.0];
    let at = |a: f64, sa: f64, age: f64| Obstacle {
        position: [10.0 + 5.0 * a.cos(), 10.0 + 5.0 * a.sin()],
        // Clockwise along the circle.
        velocity: [c.robot_speed * a.sin(), -c.robot_speed * a.cos()],
        heading: a - FRAC_PI_2,
        margin: 0.0,
        angle_sigma: sa,
        age,
    };
    // Seen just now: nothing more.
    assert!(plausible_arc(&c, &at(0.3, 0.01, 0.0), centre, 5.0).is_empty());
    // σ 0.3 rad, 20 s unseen: from 2σ ahead (clockwise) to 2σ plus the 3 m stop lag behind,
    // on the circle (the mean of a spread angle lies inside it: exp(−σ²/2) of the radius),
    // each point driving clockwise with it, spaced at most twice its margin, the end points'
    // discs ending where the arc ends.
    let sa: f64 = 0.3;
    let shrunk = 5.0 * (-0.5 * sa * sa).exp();
    let mut o = at(0.0, sa, 20.0);
    o.position = [10.0 + shrunk, 10.0];
    let pts = plausible_arc(&c, &o, centre, 5.0);
    let r = 5.0;
    let ang = |p: [f64; 2]| (p[1] - 10.0).atan2(p[0] - 10.0);
    assert!(pts.len() >= 9, "{}", pts.len());
    assert!(
        (ang(pts[0].position) - pts[0].margin / r + 2.0 * sa).abs() < 1e-9,
        "{:?}",
        pts[0]
    );
    let last = pts.last().unwrap();
    assert!(
        (ang(last.position) + last.margin / r - (2.0 * sa + c.stop_lag / r)).abs() < 1e-9,
        "{last:?}"
    );
    // A track unseen a moment (an arc just over a metre): two points, and nothing kept clear
    // of beyond 2 σ along the circle (their discs reached 4 σ when they sat at the ends).
    let no_lag = PlannerConfig {
        stop_lag: 0.0,
        ..c.clone()
    };
    let short = plausible_arc(&no_lag, &at(0.0, 0.06, 1.5), centre, 5.0);
    assert_eq!(short.len(), 2, "{short:?}");
    for p in &short {
        let reach = ang(p.position).abs() + p.margin / r;
        assert!(reach <= 2.0 * 0.06 + 1e-9, "{reach} rad: {p:?}");
    }
    for w in pts.windows(2) {
        let gap = (w[0].position[0] - w[1].position[0]).hypot(w[0].position[1] - w[1].position[1]);
        assert!(gap <= 2.0 * w[0].margin + 1e-9, "{gap} vs {}", w[0].margin);
    }
    for p in &pts {
        let d = (p.position[0] - 10.0).hypot(p.position[1] - 10.0);
        assert!((d - r).abs() < 1e-9, "{p:?}");
        let radial =
            (p.position[0] - 10.0) * p.velocity[0] + (p.position[1] - 10.0) * p.velocity[1];
        let cross = (p.position[0] - 10.0) * p.velocity[1] - (p.position[1] - 10.0) * p.velocity[0];
        assert!(
            radial.abs() < 1e-9 && cross < 0.0,
            "clockwise along the circle: {p:?}"
        );
    }
    // Unseen for minutes (σ over a radian): the whole circle.
    let wide = plausible_arc(&c, &at(1.0, 3.0, f64::INFINITY), centre, 5.0);
    for k in 0..72 {
        let a = f64::from(k) * 5f64.to_radians();
        let q = [10.0 + 5.0 * a.cos(), 10.0 + 5.0 * a.sin()];
        assert!(
            wide.iter()
                .any(|p| (p.position[0] - q[0]).hypot(p.position[1] - q[1]) <= p.margin + 1e-9),
            "{a} rad uncovered"
        );
    }
    // A target on the circle opposite an obstacle lost for minutes: no maneuver while its
    // arc is kept clear of, one without it (arc_sigmas = 0).
    let tg = target(3, 15.0, 10.0, -FRAC_PI_2, 0.05);
    let mut sit = situation(vec![tg], vec![], 2.0);
    sit.obstacles = vec![at(PI, 3.0, f64::INFINITY)];
    sit.obstacles[0].position = [9.0, 10.0];
    let without = decide(&c, &sit);
    assert!(
        matches!(without.action, Action::Touch { .. } | Action::Block { .. }),
        "{without:?}"
    );
    let arc = plausible_arc(&c, &sit.obstacles[0], centre, 5.0);
    sit.obstacles.extend(arc);
    let with = decide(&c, &sit);
    assert_eq!(with.action, Action::Wait, "{with:?}");
}

#[test]
fn a_block_is_never_landed_within_the_box_corners_reach_of_a_robot_spinning_in_place() {
    let c = cfg();
    // A target heading north under the hovering drone, its reversal 0.5 s away: after the
    // 2.5 s spin it heads south, so a block on its new path is worth flying. Planned for the
    // earliest intercept, the landing point was 0.6 m from where it spins (box corner reach
    // 0.665 m), and the box landed on its side (seeds 110, 174, 191, 198 at perfect
    // information).
    let tg = target(4, 10.0, 10.0, FRAC_PI_2, 0.05);
    let mut sit = situation(vec![tg], vec![], c.reversal_period - 0.5);
    sit.drone = [10.0, 10.05, 0.95];
    let choice = decide(&c, &sit);
    assert_eq!(choice.action, Action::Block { target: 4 }, "{choice:?}");
    // Where it spins: 0.5 s of driving north.
    let spin = [10.0, 10.0 + 0.5 * c.robot_speed];
    let d = (choice.aim[0] - spin[0]).hypot(choice.aim[1] - spin[1]);
    assert!(
        d >= mdp::corner_reach(&c) + 0.1 - 1e-9,
        "lands {d:.3} m from the spinning robot: {choice:?}"
    );
    // On its path south, with the bump after the spin.
    assert!(
        (choice.aim[0] - 10.0).abs() < 1e-6 && choice.aim[1] < spin[1],
        "{choice:?}"
    );
    assert!(
        choice.at >= sit.now + 0.5 + c.reversal_spin,
        "the bump after the spin: {choice:?}"
    );
    assert!(
        (mdp::corner_reach(&c) - (0.35 * std::f64::consts::SQRT_2 + 0.17)).abs() < 1e-9,
        "the default box: 0.7 m square, robots 0.17 m in radius"
    );
}

#[test]
fn a_block_is_never_landed_within_the_box_corners_reach_of_another_robot_spinning_there() {
    let c = cfg();
    // A target heading south with 12 s to its reversal, the drone hovering beside it: a block
    // turns it north (seeds 16 and 84 at perfect information: another robot spinning or
    // passing by 0.65-0.71 m from the landing point met the box's side).
    let tg = target(4, 10.0, 12.0, -FRAC_PI_2, 0.05);
    let mut sit = situation(vec![tg.clone()], vec![], 8.0);
    sit.drone = [10.5, 12.0, 0.95];
    let alone = decide(&c, &sit);
    assert_eq!(alone.action, Action::Block { target: 4 }, "{alone:?}");
    // Another robot 0.6 m east of that landing point, starting a 180° spin there (a bump),
    // then driving north, away from it.
    let mut other = target(7, alone.aim[0] + 0.6, alone.aim[1], -FRAC_PI_2, 0.05);
    other.spin_remaining = PI;
    sit.targets.push(other.clone());
    let with = decide(&c, &sit);
    if let Action::Block { .. } = with.action {
        let d = (with.aim[0] - other.position[0]).hypot(with.aim[1] - other.position[1]);
        assert!(
            d >= mdp::corner_reach(&c) + 0.1 - 1e-9,
            "lands {d:.3} m from the spinning robot: {with:?}"
        );
    }
    assert_ne!(with.aim, alone.aim, "{with:?}");
}
