//! The tracking evaluation (issue 6): the tracker driven by the simulator's ground truth
//! through a documented detection model, scored against that truth. Pure: truth messages in,
//! numbers out; the caller steps the simulator (`m7 eval tracking`, `tests/eval.rs`). The same
//! scoring later runs on `vision`'s real detections.
//!
//! # The detection model (until `vision` exists)
//! - The drone flies [`Sweep`]: a fixed lawnmower at 2.5 m, level, facing along its path. It is
//!   a camera path only (the simulated drone stays on its pad; no touches or blocks happen).
//! - Each 30 Hz frame, a robot whose centre lies inside the [`Footprint`] of the `down` camera
//!   and the four obliques (image borders on the plate plane `z = 0.10 m`, cut at 7 m) is
//!   detected with probability 0.9, at its true centre plus isotropic Gaussian noise of σ 0.10 m,
//!   with its class (red, green, obstacle) and no identity.
//! - False alarms: Poisson with mean 0.1 per frame, uniform over the footprint, of a uniformly
//!   drawn class.
//!
//! # The scores
//! Truth robots are matched to confirmed tracks of their class each frame, among the robots
//! in view (Kuhn–Munkres on distance, gated at 1 m); a robot keeps its last matched track while
//! out of view. Only tracks being detected (within the tracker's `reacquire_after`, 1 s) match
//! robots in view: a coasting track whose prediction passes another robot is not following it
//! (on seeds 1–12 such passes were 16 of 51 swaps, the track not detected for 11–55 s).
//! An identity swap (`id_swaps`) is a track matched to a different robot than before;
//! `robot_id_changes` counts, per robot, a match to a different track than its last one
//! (CLEAR-MOT's IDSW: swaps and new identities alike).
//! - `position_rmse_m`: robots in view, their track's mean position.
//! - `heading_rmse_deg`: the same, once the robot has been in view for 3 s without a break;
//!   `heading_rmse_track_age_deg`: once its track's current state is 3 s old (birth or
//!   re-identification), so the first seconds after a robot comes back into view count.
//! - `reversal_spike_ratio`: per 20 s reversal, the worst per-frame RMS position error (robots
//!   in view) in the 5 s after it over the worst in the 5 s before; the median over the game's
//!   reversals (`reversal_spike_ratio_worst`: the largest).
//! - `timer_phase_error_s`: the largest error of the shared timer offset from the first
//!   estimate on (the truth's offset from each robot's `timer_phase`).
//! - `coverage_95`: every 0.5 s, for robots out of view whose track was detected at most 10 s
//!   ago: the fraction whose true position lies in the track's 95 % highest-density region
//!   (the mixture's position marginal; its density threshold from 400 samples).
//!   `coverage_95_beyond`: the same at 10–20, 20–40 and ≥ 40 s (reported, not a target).

use crate::footprint::{Footprint, FootprintModel};
use crate::tracker::{Class, Detection, Estimate, Frame, Status, Tracker, position_density};
use crate::unscented::wrap_angle;
use camera::CameraModel;
use msgs::{Truth, color, robot_kind, robot_mode};
use nalgebra::{DMatrix, UnitQuaternion, Vector3};
use rand::{RngExt, SeedableRng};
use rand_distr::{Distribution, Normal, Poisson};

/// The detection model's parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct DetectionModel {
    /// Frame rate `[Hz]`.
    pub rate: f64,
    /// Detection probability inside the footprint `[-]`.
    pub probability: f64,
    /// Position noise σ `[m]`.
    pub sigma: f64,
    /// Mean false alarms per frame `[-]`.
    pub false_alarms: f64,
    /// Horizontal range cut of the footprint `[m]`.
    pub max_range: f64,
    /// Height of the plane the footprint lies on (the plates) `[m]`.
    pub plate_height: f64,
}

impl Default for DetectionModel {
    fn default() -> Self {
        DetectionModel {
            rate: 30.0,
            probability: 0.9,
            sigma: 0.10,
            false_alarms: 0.1,
            max_range: 7.0,
            plate_height: 0.10,
        }
    }
}

/// The drone's fixed sweep: a closed lawnmower loop through `waypoints` at `altitude`.
#[derive(Debug, Clone, PartialEq)]
pub struct Sweep {
    /// Corners of the path, world ENU `[m]`; flown forward then back.
    pub waypoints: Vec<[f64; 2]>,
    /// Altitude `[m]`.
    pub altitude: f64,
    /// Ground speed `[m/s]`.
    pub speed: f64,
}

impl Default for Sweep {
    fn default() -> Self {
        Sweep {
            waypoints: vec![
                [3.0, 3.0],
                [17.0, 3.0],
                [17.0, 10.0],
                [3.0, 10.0],
                [3.0, 17.0],
                [17.0, 17.0],
            ],
            altitude: 2.5,
            speed: 1.0,
        }
    }
}

impl Sweep {
    /// Position (world ENU `[m]`) and yaw (`[rad]`, along the path) at time `t` `[s]`.
    pub fn pose_at(&self, t: f64) -> (Vector3<f64>, f64) {
        let mut path = self.waypoints.clone();
        path.extend(self.waypoints.iter().rev().skip(1));
        let legs: Vec<([f64; 2], [f64; 2], f64)> = path
            .windows(2)
            .map(|w| (w[0], w[1], (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1])))
            .filter(|l| l.2 > 0.0)
            .collect();
        let total: f64 = legs.iter().map(|l| l.2).sum();
        if legs.is_empty() || self.speed <= 0.0 {
            let p = self.waypoints.first().copied().unwrap_or([10.0, 10.0]);
            return (Vector3::new(p[0], p[1], self.altitude), 0.0);
        }
        let mut s = (t * self.speed).rem_euclid(total);
        for (a, b, len) in &legs {
            if s <= *len {
                let f = s / len;
                let yaw = (b[1] - a[1]).atan2(b[0] - a[0]);
                return (
                    Vector3::new(
                        a[0] + f * (b[0] - a[0]),
                        a[1] + f * (b[1] - a[1]),
                        self.altitude,
                    ),
                    yaw,
                );
            }
            s -= len;
        }
        let (_, b, _) = legs[legs.len() - 1];
        (Vector3::new(b[0], b[1], self.altitude), 0.0)
    }
}

/// The tracker class of a truth robot.
pub fn class_of(kind: u32, colour: u32) -> Option<Class> {
    match (kind, colour) {
        (robot_kind::OBSTACLE, _) => Some(Class::Obstacle),
        (robot_kind::TARGET, color::RED) => Some(Class::Red),
        (robot_kind::TARGET, color::GREEN) => Some(Class::Green),
        _ => None,
    }
}

impl DetectionModel {
    /// The footprint of `cameras` with the drone at `position` (world ENU `[m]`) and
    /// `attitude` (body FLU → world ENU).
    pub fn footprint(
        &self,
        cameras: &[CameraModel],
        position: Vector3<f64>,
        attitude: UnitQuaternion<f64>,
    ) -> Footprint {
        self.footprint_model(cameras).at(position, attitude)
    }

    /// The footprint geometry of `cameras` under this model (plate height, range, 12 samples
    /// a side), built once for many poses.
    pub fn footprint_model(&self, cameras: &[CameraModel]) -> FootprintModel {
        FootprintModel::new(cameras, self.plate_height, self.max_range, 12)
    }

    /// One frame's detections of the robots in `truth`; `(detections, false alarms)`.
    pub fn detect<R: rand::Rng + ?Sized>(
        &self,
        truth: &Truth,
        footprint: &Footprint,
        rng: &mut R,
    ) -> (Vec<Detection>, usize) {
        let noise = Normal::new(0.0, self.sigma).unwrap_or_else(|_| Normal::new(0.0, 0.1).unwrap());
        let cov = [self.sigma * self.sigma, 0.0, 0.0, self.sigma * self.sigma];
        let mut out = Vec::new();
        for r in truth.robots.iter().take(truth.robot_count as usize) {
            if r.mode == robot_mode::LEFT_FIELD {
                continue;
            }
            let Some(class) = class_of(r.kind, r.color) else {
                continue;
            };
            let p = [r.position[0] as f64, r.position[1] as f64];
            if footprint.contains(p) && rng.random::<f64>() < self.probability {
                out.push(Detection {
                    class,
                    position: [p[0] + noise.sample(rng), p[1] + noise.sample(rng)],
                    covariance: cov,
                });
            }
        }
        let n = Poisson::new(self.false_alarms.max(1e-12))
            .map(|d| d.sample(rng) as usize)
            .unwrap_or(0);
        let (lo, hi) = bounds(footprint);
        let mut made = 0;
        for _ in 0..n {
            // Rejection sampling over the footprint's bounding box.
            for _ in 0..64 {
                let p = [
                    lo[0] + rng.random::<f64>() * (hi[0] - lo[0]),
                    lo[1] + rng.random::<f64>() * (hi[1] - lo[1]),
                ];
                if footprint.contains(p) {
                    let class = [Class::Red, Class::Green, Class::Obstacle][rng.random_range(0..3)];
                    out.push(Detection {
                        class,
                        position: p,
                        covariance: cov,
                    });
                    made += 1;
                    break;
                }
            }
        }
        (out, made)
    }
}

fn bounds(f: &Footprint) -> ([f64; 2], [f64; 2]) {
    let mut lo = [f64::INFINITY; 2];
    let mut hi = [f64::NEG_INFINITY; 2];
    for p in f.polygons.iter().flatten() {
        for k in 0..2 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    if !lo[0].is_finite() {
        return ([0.0; 2], [0.0; 2]);
    }
    (lo, hi)
}

/// One row of the error series (the CSV and the log).
#[derive(Debug, Clone, PartialEq)]
pub struct SeriesRow {
    /// Game time `[s]`.
    pub t: f64,
    /// Truth robot id.
    pub robot: u32,
    /// Matched track id, or `u32::MAX`.
    pub track: u32,
    /// Inside the footprint.
    pub in_view: bool,
    /// True `[x, y, heading]` (world ENU `[m]`, `[rad]`).
    pub truth: [f64; 3],
    /// Track mean `[x, y, heading]`, NaN without a track.
    pub estimate: [f64; 3],
    /// Position error `[m]` (NaN without a track).
    pub position_error: f64,
    /// Heading error `[rad]` (NaN without a track).
    pub heading_error: f64,
    /// Track's position σ (square root of the covariance's larger eigenvalue) `[m]`.
    pub position_sigma: f64,
    /// The robot's firmware mode (`msgs::robot_mode`).
    pub mode: u32,
    /// The sample counts in the heading score (in view for ≥ 3 s without a break).
    pub heading_scored: bool,
}

/// The scores of one game.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Report {
    /// Frames evaluated `[-]`.
    pub frames: u64,
    /// Simulated time `[s]`.
    pub sim_seconds: f64,
    /// Detections of real robots `[-]`.
    pub detections: u64,
    /// False alarms `[-]`.
    pub false_alarms: u64,
    /// Position RMSE of targets in view `[m]`.
    pub position_rmse_m: f64,
    /// Heading RMSE of targets in view for ≥ 3 s without a break `[deg]`.
    pub heading_rmse_deg: f64,
    /// Heading RMSE of targets in view whose track state is ≥ 3 s old (birth or
    /// re-identification; a robot coming back into view counts at once) `[deg]`.
    pub heading_rmse_track_age_deg: f64,
    /// Median over reversals of worst-after / worst-before `[-]`.
    pub reversal_spike_ratio: f64,
    /// The largest of those ratios `[-]`.
    pub reversal_spike_ratio_worst: f64,
    /// Reversals scored `[-]`.
    pub reversals: u32,
    /// Largest timer-offset error from the first estimate on `[s]`.
    pub timer_phase_error_s: f64,
    /// Time of the first timer estimate `[s]` (NaN: never).
    pub timer_phase_known_at_s: f64,
    /// Out-of-view coverage of the 95 % region `[-]`.
    pub coverage_95: f64,
    /// Samples behind `coverage_95` `[-]`.
    pub coverage_samples: u64,
    /// `coverage_95` by time since the last detection: < 2 s, 2–5 s, 5–10 s `[-]`.
    pub coverage_95_by_horizon: [f64; 3],
    /// The same coverage beyond the scored 10 s: 10–20 s, 20–40 s, ≥ 40 s since the last
    /// detection (reported, not a target) `[-]`.
    pub coverage_95_beyond: [f64; 3],
    /// Identity swaps `[-]`.
    pub id_swaps: u32,
    /// Robot-centric identity changes (CLEAR-MOT's IDSW): a robot matched to a different
    /// track than the last one it was matched to, whether that track is another robot's
    /// (a swap) or a new identity (a fragmentation) `[-]`.
    pub robot_id_changes: u32,
    /// Position RMSE of obstacles in view `[m]`.
    pub obstacle_rmse_m: f64,
    /// Fraction of in-view target samples with a matched track `[-]`.
    pub in_view_tracked: f64,
    /// Target tracks confirmed by the end `[-]`.
    pub target_tracks: u32,
    /// Track management: new ids, re-identifications that kept the stale track's id,
    /// duplicates dropped, tentative tracks expired (targets and obstacles) `[-]`.
    pub management: [u32; 4],
    /// Re-acquisitions that were not sure enough to keep a stale track's identity and took its
    /// place under a new one (targets and obstacles) `[-]`.
    pub relabelled: u32,
    /// Target tracks retired as scored / lost `[-]`.
    pub retired_scored: u32,
    /// Target tracks retired as lost `[-]`.
    pub retired_lost: u32,
    /// Targets the truth says scored / lost `[-]`.
    pub truth_scored: u32,
    /// Targets the truth says were lost `[-]`.
    pub truth_lost: u32,
}

/// Runs the tracker on a game and scores it.
pub struct Evaluation {
    /// The tracker under test.
    pub tracker: Tracker,
    /// Detection model.
    pub model: DetectionModel,
    /// Camera path.
    pub sweep: Sweep,
    cameras: Vec<CameraModel>,
    rng: rand_pcg::Pcg64Mcg,
    /// The scoring's own draws (highest-density thresholds), apart from the detections'.
    score_rng: rand_pcg::Pcg64Mcg,
    /// Rows of the error series.
    pub series: Vec<SeriesRow>,
    /// Keep the series (`false` saves memory in long batch runs).
    pub keep_series: bool,
    ids: Identities,
    frames: u64,
    detections: u64,
    false_alarms: u64,
    pos_sq: (f64, u64),
    head_sq: (f64, u64),
    head_age_sq: (f64, u64),
    in_view_since: Vec<Option<f64>>,
    obst_sq: (f64, u64),
    in_view: (u64, u64),
    frame_err: Vec<(f64, f64)>,
    phase_err: f64,
    phase_known: f64,
    coverage: (u64, u64),
    coverage_bins: [(u64, u64); 3],
    coverage_long: [(u64, u64); 3],
    long_rng: rand_pcg::Pcg64Mcg,
    last_t: f64,
    truth_offset: Option<f64>,
}

/// The root mean square of a `(sum of squares, count)`; NaN for none.
fn rms(s: (f64, u64)) -> f64 {
    if s.1 == 0 {
        f64::NAN
    } else {
        (s.0 / s.1 as f64).sqrt()
    }
}

/// Who is who: the identity bookkeeping of the scores (see the module notes), shared by
/// [`Evaluation`] and [`RecordedScore`].
#[derive(Debug, Clone, Default)]
struct Identities {
    /// Per robot, the track it was last matched to (cleared when the track moves on).
    last_track: Vec<Option<u32>>,
    /// Per robot, the track it was last matched to (never cleared).
    robot_track: Vec<Option<u32>>,
    /// Per track, the robot it was last matched to.
    track_robot: std::collections::BTreeMap<u32, u32>,
    swaps: u32,
    robot_id_changes: u32,
}

impl Identities {
    fn grow(&mut self, robots: usize) {
        if self.last_track.len() < robots {
            self.last_track.resize(robots, None);
            self.robot_track.resize(robots, None);
        }
    }

    /// Matches the robots in `footprint` to the confirmed tracks `live` detected within
    /// `coasting` `[s]` of `t`, per class (Kuhn–Munkres on distance, gated at 1 m), counting
    /// swaps and identity changes; which robots matched.
    fn match_frame(
        &mut self,
        t: f64,
        robots: &[&msgs::RobotTruth],
        live: &[&Estimate],
        footprint: &Footprint,
        coasting: f64,
    ) -> Vec<bool> {
        self.grow(robots.len());
        let mut matched = vec![false; robots.len()];
        for class in [Class::Red, Class::Green, Class::Obstacle] {
            let rs: Vec<usize> = (0..robots.len())
                .filter(|&i| {
                    let r = robots[i];
                    r.mode != robot_mode::LEFT_FIELD
                        && class_of(r.kind, r.color) == Some(class)
                        && footprint.contains([r.position[0] as f64, r.position[1] as f64])
                })
                .collect();
            // A coasting track (not detected for the tracker's `reacquire_after`) whose
            // prediction passes a robot is not following it: only tracks being detected
            // match robots in view.
            let ts: Vec<&&Estimate> = live
                .iter()
                .filter(|e| e.class == class && t - e.last_seen < coasting)
                .collect();
            if rs.is_empty() || ts.is_empty() {
                continue;
            }
            let cost = DMatrix::from_fn(rs.len(), ts.len(), |i, j| {
                let r = robots[rs[i]];
                let d = (ts[j].mean[0] - r.position[0] as f64)
                    .hypot(ts[j].mean[1] - r.position[1] as f64);
                if d < 1.0 { d } else { 1e6 }
            });
            for (i, j) in crate::assign::hungarian(&cost).into_iter().enumerate() {
                let Some(j) = j else { continue };
                if cost[(i, j)] >= 1e6 {
                    continue;
                }
                let robot = robots[rs[i]].id;
                let track = ts[j].id;
                if let Some(&prev) = self.track_robot.get(&track)
                    && prev != robot
                {
                    self.swaps += 1;
                }
                self.track_robot.insert(track, robot);
                for l in self.last_track.iter_mut() {
                    if *l == Some(track) {
                        *l = None;
                    }
                }
                self.last_track[rs[i]] = Some(track);
                if self.robot_track[rs[i]].is_some_and(|x| x != track) {
                    self.robot_id_changes += 1;
                }
                self.robot_track[rs[i]] = Some(track);
                matched[rs[i]] = true;
            }
        }
        matched
    }
}

/// The scores of a recorded game's own tracks (`m7 eval tracking --log`: the tracker as it
/// ran in the stack, under the planner's flight), against the recorded truth.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct RecordedReport {
    /// Frames scored (`tracks` messages with a truth at most 20 ms from them) `[-]`.
    pub frames: u64,
    /// A track that went from one robot to another (see the module notes) `[-]`.
    pub id_swaps: u32,
    /// A robot matched to a different track than its last one `[-]`.
    pub robot_id_changes: u32,
    /// Targets in view: their matched track's position error, RMS `[m]`.
    pub position_rmse_m: f64,
    /// Targets in view with a matched track, of all target-frames in view `[-]`.
    pub in_view_matched: f64,
    /// Obstacles in view: the same RMS `[m]`.
    pub obstacle_rmse_m: f64,
    /// Every 0.5 s, targets out of view whose last track was detected at most 10 s ago: the
    /// share whose true position lies inside the track's 95 % Gaussian ellipse (the message
    /// carries moments only, not the mixture: [`Report::coverage_95`] is the mixture's) `[-]`.
    pub coverage_95_gaussian: f64,
    /// Samples of it `[-]`.
    pub coverage_samples: u64,
}

/// Scores `tracks` messages of a recorded game against its truth.
#[derive(Debug, Clone)]
pub struct RecordedScore {
    ids: Identities,
    reacquire_after: f64,
    frames: u64,
    pos_sq: (f64, u64),
    obst_sq: (f64, u64),
    in_view: (u64, u64),
    coverage: (u64, u64),
    next_coverage: f64,
}

impl RecordedScore {
    /// A score for a tracker that reacquires after `reacquire_after` `[s]` (the tracker's
    /// setting: only tracks detected that recently match robots in view).
    pub fn new(reacquire_after: f64) -> RecordedScore {
        RecordedScore {
            ids: Identities::default(),
            reacquire_after,
            frames: 0,
            pos_sq: (0.0, 0),
            obst_sq: (0.0, 0),
            in_view: (0, 0),
            coverage: (0, 0),
            next_coverage: 0.0,
        }
    }

    /// One frame: the truth, the tracks as published at the same instant (`estimates`, their
    /// times on the truth's game clock), and the footprint the detections came from.
    pub fn frame(&mut self, truth: &Truth, estimates: &[Estimate], footprint: &Footprint) {
        let t = truth.game_time as f64;
        let robots: Vec<&msgs::RobotTruth> = truth
            .robots
            .iter()
            .take(truth.robot_count as usize)
            .collect();
        let live: Vec<&Estimate> = estimates
            .iter()
            .filter(|e| e.status == Status::Confirmed)
            .collect();
        let matched = self
            .ids
            .match_frame(t, &robots, &live, footprint, self.reacquire_after);
        let coverage = t >= self.next_coverage;
        if coverage {
            self.next_coverage = t + 0.5;
        }
        for (i, r) in robots.iter().enumerate() {
            if r.mode == robot_mode::LEFT_FIELD {
                continue;
            }
            let p = [r.position[0] as f64, r.position[1] as f64];
            let inside = footprint.contains(p);
            let is_target = r.kind == robot_kind::TARGET;
            if inside && is_target {
                self.in_view.1 += 1;
            }
            let est = if inside && !matched[i] {
                None
            } else {
                self.ids.last_track[i].and_then(|id| live.iter().find(|e| e.id == id))
            };
            let Some(e) = est else { continue };
            let (dx, dy) = (p[0] - e.mean[0], p[1] - e.mean[1]);
            if inside {
                let sq = dx * dx + dy * dy;
                if is_target {
                    self.in_view.0 += 1;
                    self.pos_sq.0 += sq;
                    self.pos_sq.1 += 1;
                } else {
                    self.obst_sq.0 += sq;
                    self.obst_sq.1 += 1;
                }
            } else if is_target && coverage && t - e.last_seen <= 10.0 {
                let (a, b, c) = (e.cov[0], e.cov[1], e.cov[4]);
                let det = a * c - b * b;
                // χ²(2) at 95 %: 5.991.
                let hit =
                    det > 0.0 && (c * dx * dx - 2.0 * b * dx * dy + a * dy * dy) / det <= 5.991;
                self.coverage.1 += 1;
                self.coverage.0 += hit as u64;
            }
        }
        self.frames += 1;
    }

    /// The scores so far.
    pub fn report(&self) -> RecordedReport {
        let share = |s: (u64, u64)| {
            if s.1 == 0 {
                f64::NAN
            } else {
                s.0 as f64 / s.1 as f64
            }
        };
        RecordedReport {
            frames: self.frames,
            id_swaps: self.ids.swaps,
            robot_id_changes: self.ids.robot_id_changes,
            position_rmse_m: rms(self.pos_sq),
            in_view_matched: share(self.in_view),
            obstacle_rmse_m: rms(self.obst_sq),
            coverage_95_gaussian: share(self.coverage),
            coverage_samples: self.coverage.1,
        }
    }
}

impl Evaluation {
    /// An evaluation with `cameras` (the footprint's), the tracker, and the seed of the
    /// detection noise.
    pub fn new(tracker: Tracker, cameras: Vec<CameraModel>, seed: u64) -> Evaluation {
        Evaluation {
            tracker,
            model: DetectionModel::default(),
            sweep: Sweep::default(),
            cameras,
            rng: rand_pcg::Pcg64Mcg::seed_from_u64(seed ^ 0x7472_6163_6b65_7273),
            score_rng: rand_pcg::Pcg64Mcg::seed_from_u64(seed ^ 0x6870_6400),
            series: Vec::new(),
            keep_series: true,
            ids: Identities::default(),
            frames: 0,
            detections: 0,
            false_alarms: 0,
            pos_sq: (0.0, 0),
            head_sq: (0.0, 0),
            head_age_sq: (0.0, 0),
            in_view_since: Vec::new(),
            obst_sq: (0.0, 0),
            in_view: (0, 0),
            frame_err: Vec::new(),
            phase_err: 0.0,
            phase_known: f64::NAN,
            coverage: (0, 0),
            coverage_bins: [(0, 0); 3],
            coverage_long: [(0, 0); 3],
            long_rng: rand_pcg::Pcg64Mcg::seed_from_u64(seed ^ 0x6c6f_6e67),
            last_t: 0.0,
            truth_offset: None,
        }
    }

    /// Runs frames at the model's rate until `duration` `[s]`; `truth_at(t_ns)` advances the
    /// simulator to `t_ns` (game time) and returns its truth, `None` to stop early.
    pub fn run(&mut self, duration: f64, mut truth_at: impl FnMut(u64) -> Option<Truth>) {
        let n = (duration * self.model.rate).floor() as u64;
        for k in 1..=n {
            let t_ns = (k as f64 / self.model.rate * 1e9).round() as u64;
            let Some(truth) = truth_at(t_ns) else { break };
            self.frame(&truth);
        }
    }

    /// One frame at the truth's game time: detect, track, score.
    pub fn frame(&mut self, truth: &Truth) {
        let t = truth.game_time as f64;
        let (pos, yaw) = self.sweep.pose_at(t);
        let footprint = self.model.footprint(
            &self.cameras,
            pos,
            UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
        );
        let (dets, fa) = self.model.detect(truth, &footprint, &mut self.rng);
        let look = Frame {
            detections: &dets,
            footprint: &footprint,
            classes: &crate::tracker::ALL_CLASSES,
        };
        self.frame_detected(truth, &[look], &footprint, fa);
    }

    /// One frame at the truth's game time with detections from elsewhere (a detector on
    /// rendered frames, `m7 eval tracking --detections vision`): `looks` are its perception
    /// cycles (detections, where they looked, which classes), `scored_in` the footprint a
    /// robot counts as in view in (the targets'), `false_alarms` how many of the detections
    /// matched no robot. Tracks, then scores.
    pub fn frame_detected(
        &mut self,
        truth: &Truth,
        looks: &[Frame<'_>],
        scored_in: &Footprint,
        false_alarms: usize,
    ) {
        let t = truth.game_time as f64;
        let found: usize = looks.iter().map(|l| l.detections.len()).sum();
        self.detections += found.saturating_sub(false_alarms) as u64;
        self.false_alarms += false_alarms as u64;
        let dt = t - self.tracker.time();
        self.tracker.predict(dt);
        for look in looks {
            self.tracker.update(Frame {
                detections: look.detections,
                footprint: look.footprint,
                classes: look.classes,
            });
        }
        self.score(t, truth, scored_in);
        self.frames += 1;
        self.last_t = t;
    }

    fn score(&mut self, t: f64, truth: &Truth, footprint: &Footprint) {
        let robots: Vec<&msgs::RobotTruth> = truth
            .robots
            .iter()
            .take(truth.robot_count as usize)
            .collect();
        self.ids.grow(robots.len());
        if self.in_view_since.len() < robots.len() {
            self.in_view_since.resize(robots.len(), None);
        }
        for (i, r) in robots.iter().enumerate() {
            let inside = r.mode != robot_mode::LEFT_FIELD
                && footprint.contains([r.position[0] as f64, r.position[1] as f64]);
            self.in_view_since[i] = match (inside, self.in_view_since[i]) {
                (false, _) => None,
                (true, None) => Some(t),
                (true, since) => since,
            };
        }
        // The truth's timer offset, from any live target.
        if self.truth_offset.is_none()
            && let Some(r) = robots.iter().find(|r| r.kind == robot_kind::TARGET)
        {
            self.truth_offset = Some(
                ((truth.game_time - r.timer_phase) as f64).rem_euclid(self.tracker.config.period),
            );
        }
        let estimates = self.tracker.estimates();
        let live: Vec<&Estimate> = estimates
            .iter()
            .filter(|e| e.status == Status::Confirmed)
            .collect();
        let matched = self.ids.match_frame(
            t,
            &robots,
            &live,
            footprint,
            self.tracker.config.reacquire_after,
        );
        // Errors.
        let mut frame_sq = (0.0, 0u32);
        let check_coverage = self.frames.is_multiple_of(15);
        for (i, r) in robots.iter().enumerate() {
            if r.mode == robot_mode::LEFT_FIELD {
                continue;
            }
            let p = [r.position[0] as f64, r.position[1] as f64];
            let inside = footprint.contains(p);
            // In view: this frame's match; out of view: the last one.
            let est = if inside && !matched[i] {
                None
            } else {
                self.ids.last_track[i].and_then(|id| live.iter().find(|e| e.id == id))
            };
            let is_target = r.kind == robot_kind::TARGET;
            if inside && is_target {
                self.in_view.1 += 1;
            }
            let (mut pe, mut he, mut sig) = (f64::NAN, f64::NAN, f64::NAN);
            let mut heading_scored = false;
            if let Some(e) = est {
                pe = (e.mean[0] - p[0]).hypot(e.mean[1] - p[1]);
                he = wrap_angle(e.mean[2] - r.heading as f64);
                let (a, b, c) = (e.cov[0], e.cov[1], e.cov[4]);
                sig = (0.5 * (a + c) + ((0.5 * (a - c)).powi(2) + b * b).sqrt()).sqrt();
                if inside {
                    if is_target {
                        self.in_view.0 += 1;
                        self.pos_sq.0 += pe * pe;
                        self.pos_sq.1 += 1;
                        frame_sq.0 += pe * pe;
                        frame_sq.1 += 1;
                        // Seen for 3 s: in view without a break for 3 s (the score), and,
                        // stricter, the track's current state 3 s old (re-entries count).
                        if self.in_view_since[i].is_some_and(|a| t - a >= 3.0) {
                            heading_scored = true;
                            self.head_sq.0 += he * he;
                            self.head_sq.1 += 1;
                        }
                        let acquired = self
                            .tracker
                            .tracks()
                            .iter()
                            .find(|x| x.id == e.id)
                            .map(|x| x.acquired);
                        if acquired.is_some_and(|a| t - a >= 3.0) {
                            self.head_age_sq.0 += he * he;
                            self.head_age_sq.1 += 1;
                        }
                    } else {
                        self.obst_sq.0 += pe * pe;
                        self.obst_sq.1 += 1;
                    }
                } else if is_target
                    && check_coverage
                    && let Some(tr) = self.tracker.tracks().iter().find(|x| x.id == e.id)
                {
                    // Up to 10 s the score; beyond, reported only, with its own draws (so the
                    // scored thresholds stay the same).
                    let h = t - e.last_seen;
                    let scored = h <= 10.0;
                    let rng = if scored {
                        &mut self.score_rng
                    } else {
                        &mut self.long_rng
                    };
                    let hit = inside_hpd(&tr.components, p, 0.95, rng);
                    let (bins, edges) = if scored {
                        self.coverage.1 += 1;
                        self.coverage.0 += hit as u64;
                        (&mut self.coverage_bins, [2.0, 5.0])
                    } else {
                        (&mut self.coverage_long, [20.0, 40.0])
                    };
                    let bin = &mut bins[edges.iter().filter(|&&x| h >= x).count()];
                    bin.1 += 1;
                    bin.0 += hit as u64;
                }
            }
            if self.keep_series {
                self.series.push(SeriesRow {
                    t,
                    robot: r.id,
                    track: self.ids.last_track[i].unwrap_or(u32::MAX),
                    in_view: inside,
                    truth: [p[0], p[1], r.heading as f64],
                    estimate: est.map(|e| e.mean).unwrap_or([f64::NAN; 3]),
                    position_error: pe,
                    heading_error: he,
                    position_sigma: sig,
                    mode: r.mode,
                    heading_scored,
                });
            }
        }
        if frame_sq.1 > 0 {
            self.frame_err
                .push((t, (frame_sq.0 / frame_sq.1 as f64).sqrt()));
        }
        // Timer phase.
        if let (Some((o, _)), Some(truth_o)) = (self.tracker.timer_offset(), self.truth_offset) {
            if self.phase_known.is_nan() {
                self.phase_known = t;
            }
            let p = self.tracker.config.period;
            let e = ((o - truth_o + 0.5 * p).rem_euclid(p) - 0.5 * p).abs();
            self.phase_err = self.phase_err.max(e);
        }
    }

    /// The scores so far; `truth_score` is the game's `(scored, lost)` targets.
    pub fn report(&self, truth_score: (u32, u32)) -> Report {
        let period = self.tracker.config.period;
        let mut ratios = Vec::new();
        let mut k = 1.0;
        while k * period + 5.0 <= self.last_t {
            let r = k * period;
            let worst = |a: f64, b: f64| {
                self.frame_err
                    .iter()
                    .filter(|(t, _)| *t >= a && *t < b)
                    .map(|x| x.1)
                    .fold(f64::NAN, f64::max)
            };
            let (before, after) = (worst(r - 5.0, r), worst(r, r + 5.0));
            if before.is_finite() && after.is_finite() && before > 0.0 {
                ratios.push(after / before);
            }
            k += 1.0;
        }
        ratios.sort_by(f64::total_cmp);
        let median = if ratios.is_empty() {
            f64::NAN
        } else {
            ratios[ratios.len() / 2]
        };
        let ests = self.tracker.estimates();
        let count = |s: Status| {
            ests.iter()
                .filter(|e| e.status == s && e.class != Class::Obstacle)
                .count() as u32
        };
        Report {
            frames: self.frames,
            sim_seconds: self.last_t,
            detections: self.detections,
            false_alarms: self.false_alarms,
            position_rmse_m: rms(self.pos_sq),
            heading_rmse_deg: rms(self.head_sq).to_degrees(),
            heading_rmse_track_age_deg: rms(self.head_age_sq).to_degrees(),
            reversal_spike_ratio: median,
            reversal_spike_ratio_worst: ratios.last().copied().unwrap_or(f64::NAN),
            reversals: ratios.len() as u32,
            timer_phase_error_s: if self.phase_known.is_nan() {
                f64::NAN
            } else {
                self.phase_err
            },
            timer_phase_known_at_s: self.phase_known,
            coverage_95: if self.coverage.1 == 0 {
                f64::NAN
            } else {
                self.coverage.0 as f64 / self.coverage.1 as f64
            },
            coverage_samples: self.coverage.1,
            coverage_95_by_horizon: self.coverage_bins.map(|(a, n)| {
                if n == 0 {
                    f64::NAN
                } else {
                    a as f64 / n as f64
                }
            }),
            coverage_95_beyond: self.coverage_long.map(|(a, n)| {
                if n == 0 {
                    f64::NAN
                } else {
                    a as f64 / n as f64
                }
            }),
            id_swaps: self.ids.swaps,
            robot_id_changes: self.ids.robot_id_changes,
            obstacle_rmse_m: rms(self.obst_sq),
            in_view_tracked: if self.in_view.1 == 0 {
                f64::NAN
            } else {
                self.in_view.0 as f64 / self.in_view.1 as f64
            },
            management: {
                let c = self.tracker.counters();
                [c.confirmed, c.reidentified, c.duplicates, c.expired]
            },
            relabelled: self.tracker.counters().relabelled,
            target_tracks: ests.iter().filter(|e| e.class != Class::Obstacle).count() as u32,
            retired_scored: count(Status::Retired(crate::tracker::Fate::Scored)),
            retired_lost: count(Status::Retired(crate::tracker::Fate::Lost)),
            truth_scored: truth_score.0,
            truth_lost: truth_score.1,
        }
    }
}

/// Whether `p` lies in the `level` highest-density region of the mixture's position marginal
/// (density threshold: the `1 − level` quantile of the density over 400 draws).
pub fn inside_hpd<R: rand::Rng + ?Sized>(
    components: &[crate::tracker::Component],
    p: [f64; 2],
    level: f64,
    rng: &mut R,
) -> bool {
    let n = 400;
    let total: f64 = components.iter().map(|c| c.weight).sum();
    if components.is_empty() || total <= 0.0 {
        return false;
    }
    let mut dens = Vec::with_capacity(n);
    for _ in 0..n {
        let mut u = rng.random::<f64>() * total;
        let mut pick = &components[0];
        for c in components {
            if u < c.weight {
                pick = c;
                break;
            }
            u -= c.weight;
        }
        let s = pick.cov.fixed_view::<2, 2>(0, 0).into_owned();
        let Some(l) = s.cholesky() else { continue };
        let z = nalgebra::Vector2::new(
            rand_distr::StandardNormal.sample(rng),
            rand_distr::StandardNormal.sample(rng),
        );
        let x = l.l() * z;
        dens.push(position_density(
            components,
            [pick.mean[0] + x[0], pick.mean[1] + x[1]],
        ));
    }
    if dens.is_empty() {
        return false;
    }
    dens.sort_by(f64::total_cmp);
    let k = (((1.0 - level) * dens.len() as f64) as usize).min(dens.len() - 1);
    position_density(components, p) >= dens[k]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tracker::{Component, Mode};
    use nalgebra::{Matrix3, Vector3};

    #[test]
    fn the_highest_density_region_of_one_gaussian_is_its_chi_square_ellipse() {
        // 95 % of a 2-D Gaussian: squared Mahalanobis distance ≤ 5.991.
        let c = Component {
            weight: 1.0,
            mean: Vector3::new(1.0, 2.0, 0.0),
            cov: Matrix3::new(0.04, 0.01, 0.0, 0.01, 0.09, 0.0, 0.0, 0.0, 0.1),
            mode: Mode::Drive,
            mode_since: 0.0,
            queued: false,
            contact: false,
            hits_at_mode: 0,
        };
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(3);
        // Along the first axis: d² = x² / 0.04 · (1 / (1 − ρ²)) with ρ² = 0.01² / (0.04 · 0.09).
        let scale = 0.04 * (1.0 - 0.0001 / 0.0036);
        let at = |d2: f64| [1.0 + (d2 * scale).sqrt(), 2.0];
        let (mut inside5, mut inside7) = (0, 0);
        for _ in 0..50 {
            inside5 += inside_hpd(std::slice::from_ref(&c), at(5.0), 0.95, &mut rng) as u32;
            inside7 += inside_hpd(std::slice::from_ref(&c), at(7.0), 0.95, &mut rng) as u32;
        }
        assert!(inside5 >= 45 && inside7 <= 5, "{inside5} {inside7}");
    }
}
