//! The multi-robot tracker (issue 6): every target and obstacle from sparse, anonymous
//! detections, through the targets' discontinuous firmware.
//!
//! # A target track: a Gaussian mixture that branches where the firmware does
//! Each component holds a Gaussian over `[x, y, heading]` (world ENU `[m]`, `[rad]`), a
//! firmware mode ([`Mode`]: driving, or spinning clockwise in place with the time left and
//! the cause) and its weight. Between frames every component follows its mode exactly
//! (driving: the unicycle at 0.33 m/s through a 7-point unscented transform; spinning: the
//! heading turns at 1.279 rad/s, position fixed, linear). Where the process branches, the
//! mixture branches:
//! - **The 20 s reversal.** All targets reverse at `t₀ + 20 k` (one start signal). Once the
//!   shared phase `t₀` is known ([`SharedPhase`], at least two agreeing observed spin starts)
//!   every driving component switches to the 180° spin at exactly that instant, and a
//!   component already spinning queues it (the firmware's rule). Before that, a reversal is
//!   an unexplained spin (below) with hazard `1 / 20 s`.
//! - **Unexplained 180° spins** (bumps, and reversals while `t₀` is unknown). Every
//!   `branch_interval` each driving component of weight `w` splits into itself (`w (1 − p)`)
//!   and a copy that started the 180° spin half an interval ago (`w p`), with
//!   `p = 1 − exp(−λ Δt)`: `λ` is a base bump rate plus `contact_hazard` while another robot
//!   (target or obstacle track) is predicted within `contact_distance` in front of this one
//!   (robot-robot contacts make the bump branch likely), plus the unknown-phase rate.
//!   Detections decide between the branches within a few frames. A spin branch that ends with
//!   most of its track's weight, seen through its spin, gives [`SharedPhase`] a sample of its
//!   start; bump spins fall outside the consensus.
//! - **Known inputs** ([`Tracker::event`]): the drone's own top touch turns every driving
//!   component of the touched track into the 45° spin, its block into the 180° spin (the
//!   firmware ignores switches while spinning, so spinning components stay as they are).
//! - The 5 s noise segments (wheel offsets uniform in −32..+31 mm/s for 850 ms) are heading
//!   diffusion, inside the segments' windows once `t₀` is known, spread evenly before.
//!
//! Bound: at most [`MAX_TARGET_COMPONENTS`] components per target. Above it the pair of
//! components of the same mode with the smallest weighted distance between their means is
//! merged by moment matching (Runnalls-style cost `wᵢwⱼ/(wᵢ+wⱼ) · d²`); components lighter
//! than `weight_floor` are dropped.
//!
//! # Association and track management
//! Detections come per class (red plate, green plate, obstacle) without identity.
//! Per class, global nearest neighbour ([`crate::assign::gnn`]) under a χ² gate on each
//! track's moment-matched position, in two stages: the confirmed (and retired) tracks take
//! their detections first, the tentative tracks share what is left (the matching cascade of
//! SORT-style trackers). A tentative track born beside a confirmed one from an outlier or a
//! false alarm otherwise won that robot's detections, got confirmed and took over another
//! robot's identity (seeds 1–10: 67.7 → 45.4 swaps a game). A track not detected for
//! `reacquire_after` (stale) takes a detection directly only inside the narrow `stale_gate`
//! (χ² 2.0, its 63 % region), and only when it holds `reidentify_confidence` of the
//! likelihood among the class's stale tracks; otherwise the detection starts a tentative track
//! and identity is decided at re-identification (below). A stale track's broad prediction
//! used to take another robot's detections.
//!
//! An assigned track updates every component (the position
//! measurement is linear, so the UKF update is the Kalman update) and re-weights it by its
//! likelihood; an unassigned track whose component means lie inside the frame's
//! [`Footprint`] loses weight there by `1 − P_d` (negative information). A detection no track
//! takes starts a tentative track (six heading hypotheses 60° apart: a first detection says
//! nothing about heading), driving, or spinning out the reversal when the shared timer says
//! every target is spinning now (a robot spinning in place fits no driving hypothesis; born
//! driving, such a track locked onto a wrong heading with σ 1.5 cm and lost the robot:
//! 40 games, 32.4 → 27.6 swaps). A track detected again after `reacquire_gap`
//! without detections gets the same hypotheses at the detection with `reacquire_weight` of
//! its mixture: the robot may have done what the mixture did not hold while unseen. A
//! tentative track is confirmed after `confirm_hits` detections within `tentative_timeout`,
//! otherwise dropped. At most `targets_per_colour` target tracks per colour (5 red, 5 green:
//! never more than ten) and `obstacles` obstacle tracks exist.
//!
//! **Re-identification.** When a colour is full, a confirmed tentative track replaces the
//! state of a stale track of its colour: the one whose mixture overlaps its own most
//! (`∫ p_stale p_new` over position and heading, 0.25 m and 20° of unmodelled motion added,
//! in log space), among those it could have driven from since last seen (`speed · gap + 1 m`).
//! It keeps that track's identity only when sure: the track holds `reidentify_confidence`
//! (0.999) of the candidates' likelihood and the new position is inside its
//! `reidentify_gate` (χ² 6.0). Otherwise the robot takes the track's place under a **new
//! identity** (`Counters::relabelled`): a fragment, not a swap. Under the evaluation's sweep
//! robots go unseen for 16 s (median; 46 s at the 90th percentile), a re-identification only
//! happens when the robot was found outside its own track's prediction, and of the ones kept
//! on position alone nearly half were another robot's (seeds 2–4: 50 of 106), which then
//! chained: a robot whose identity was gone had no right candidate when it came back. Over
//! 40 games, this rule, the stale gate and the stale tracks' share took swaps from 27.3 to 4.8
//! a game, and to 3.2 with the evaluation's rule that coasting tracks match no robot
//! (README, Tracking); a robot's identity changes (swaps plus new identities, CLEAR-MOT's
//! IDSW) went from 32 to 50.
//!
//! A target track whose probability of lying off the field (centre beyond an edge by the
//! robot radius) exceeds `retire_probability` is retired with its fate: scored over the green
//! edge (`y > size`), lost over the others.
//!
//! Obstacles: [`ObstacleModel`], one UKF each (angle, radius, speed on the circle).

use crate::assign::gnn_costs;
use crate::footprint::Footprint;
use crate::obstacle::ObstacleModel;
use crate::phase::{Sample, SharedPhase};
use crate::unscented::{MerweScaled, Ukf, wrap_angle};
use nalgebra::{DMatrix, DVector, Matrix2, Matrix3, SMatrix, Vector2, Vector3};

/// A component's `(weight, predicted position, innovation covariance)`.
type Part = (f64, Vector2<f64>, Matrix2<f64>);

/// Components kept per target track.
pub const MAX_TARGET_COMPONENTS: usize = 8;

/// Mean tangential speed of an obstacle, its stops included `[m/s]`: 0.33 m/s while moving,
/// stopped 3.8 % of the time while a robot presses its bumper (20 obstacle-games of the
/// simulator: 1295 stops, median 0.01 s, 90th percentile 2.5 s, longest 9.8 s).
pub const OBSTACLE_MEAN_SPEED: f64 = 0.3175;

/// Plate colour of a target, or an obstacle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Class {
    /// Target with a red plate.
    Red,
    /// Target with a green plate.
    Green,
    /// Obstacle robot (with a pole).
    Obstacle,
}

/// Why a target spins.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Cause {
    /// The 20 s timer (the reversal at a known phase).
    Timer,
    /// An unexplained 180° spin: a bump, or a reversal while the phase is unknown.
    Bump,
    /// The drone blocked it (a known bumper press, 180°).
    Block,
    /// The drone touched its top (45°).
    Touch,
}

/// A component's firmware mode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Mode {
    /// Driving straight (noise segments included).
    Drive,
    /// Spinning clockwise in place.
    Spin {
        /// Why.
        cause: Cause,
        /// Time left `[s]`.
        remaining: f64,
    },
}

/// One detection.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Detection {
    /// What was seen.
    pub class: Class,
    /// Position on the floor, world ENU `[m]`.
    pub position: [f64; 2],
    /// Position covariance, row-major `[m²]`.
    pub covariance: [f64; 4],
}

/// Every class, for a [`Frame`] that looked for all of them.
pub const ALL_CLASSES: [Class; 3] = [Class::Red, Class::Green, Class::Obstacle];

/// A perception cycle: the detections and where the cameras looked.
#[derive(Debug, Clone, Copy)]
pub struct Frame<'a> {
    /// The detections.
    pub detections: &'a [Detection],
    /// Where robots could have been seen.
    pub footprint: &'a Footprint,
    /// The classes this cycle looked for: tracks of other classes are left alone (no miss),
    /// as when target and obstacle detections arrive as separate messages.
    pub classes: &'a [Class],
}

/// A known input from the drone.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DroneEvent {
    /// The drone touched the top plate of the target at `[x, y]` `[m]`.
    TopTouch([f64; 2]),
    /// The drone landed in front of the target at `[x, y]` `[m]` (its bumper was pressed).
    Block([f64; 2]),
}

/// A track's lifecycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Status {
    /// Not yet confirmed (not published).
    Tentative,
    /// Confirmed.
    Confirmed,
    /// Left the field.
    Retired(Fate),
}

/// How a target left the field.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fate {
    /// Over the green edge.
    Scored,
    /// Over another edge.
    Lost,
}

/// The tracker's settings.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackerConfig {
    /// Side of the field `[m]`.
    pub field_size: f64,
    /// Centre of the obstacles' circle, world ENU `[m]`.
    pub centre: [f64; 2],
    /// Robot radius `[m]`.
    pub robot_radius: f64,
    /// Target tracks per colour `[-]`.
    pub targets_per_colour: usize,
    /// Obstacle tracks `[-]`.
    pub obstacles: usize,
    /// Probability a robot in the footprint is detected `[-]`.
    pub detection_probability: f64,
    /// χ² gate on the squared Mahalanobis distance (2 degrees of freedom) `[-]`.
    pub gate: f64,
    /// The gate of a track not detected for `reacquire_after` `[-]`: narrower, so that one
    /// detection (another robot's, or a false alarm) cannot pull a stale track's broad
    /// prediction onto itself; a robot found outside it starts a tentative track, which
    /// re-identifies a stale track after `confirm_hits` detections.
    pub stale_gate: f64,
    /// Detections that confirm a tentative track `[-]`.
    pub confirm_hits: u32,
    /// A tentative track not confirmed within this is dropped `[s]`.
    pub tentative_timeout: f64,
    /// A full colour re-identifies only tracks not detected for this long `[s]`.
    pub reacquire_after: f64,
    /// A track detected again after this long without a detection gets fresh hypotheses `[s]`.
    pub reacquire_gap: f64,
    /// Their share of the mixture `[-]`.
    pub reacquire_weight: f64,
    /// A re-identification keeps the stale track's identity only when that track holds at
    /// least this share of the candidates' likelihood; below it the new robot takes the
    /// track's place under a new identity (a fragment, not a swap) `[-]`.
    pub reidentify_confidence: f64,
    /// …and only when the new track's position lies inside this squared Mahalanobis gate of
    /// one of that track's components (its prediction, the new track's covariance and
    /// 0.25 m of unmodelled motion) `[-]`.
    pub reidentify_gate: f64,
    /// Cruise speed `[m/s]`.
    pub speed: f64,
    /// Spin rate, clockwise `[rad/s]`.
    pub spin_rate: f64,
    /// Duration of a 180° spin `[s]`.
    pub spin_180: f64,
    /// Duration of a 45° spin `[s]`.
    pub spin_45: f64,
    /// Reversal period `[s]`.
    pub period: f64,
    /// Noise-segment period `[s]`.
    pub noise_period: f64,
    /// Noise-segment duration `[s]`.
    pub noise_duration: f64,
    /// Heading variance one noise segment adds `[rad²]`.
    pub noise_heading_variance: f64,
    /// Heading diffusion outside noise segments (and while spinning) `[rad²/s]`.
    pub heading_diffusion: f64,
    /// Position diffusion (slip, pushes) `[m²/s]`.
    pub position_diffusion: f64,
    /// Spacing of the unexplained-spin branches `[s]`.
    pub branch_interval: f64,
    /// Rate of unexplained bumps away from any predicted contact `[1/s]`.
    pub bump_hazard: f64,
    /// Extra bump rate while another robot is predicted in contact in front `[1/s]`.
    pub contact_hazard: f64,
    /// Centre distance counted as a contact `[m]`.
    pub contact_distance: f64,
    /// Components lighter than this are dropped `[-]`.
    pub weight_floor: f64,
    /// Retire a target whose probability of being off the field exceeds this `[-]`.
    pub retire_probability: f64,
    /// Standard deviation given to a spin start fed to the shared phase `[s]`.
    pub spin_start_sigma: f64,
    /// The obstacle model.
    pub obstacle: ObstacleModel,
    /// A stale obstacle track (not detected for `reacquire_after`) whose predicted position
    /// σ (worst axis) exceeds this takes no detection directly: its angle on the circle is
    /// too uncertain for the UKF's update (one false alarm 2 m from a track 170 s unseen
    /// moved it a quarter circle the other way, and the pole it had lost hit the drone), and
    /// its gate too wide to tell a false alarm from the pole. A pole found again then starts a
    /// tentative track, whose `confirm_hits` detections re-identify a stale one `[m]`.
    pub obstacle_direct_sigma: f64,
    /// Negative information beyond the mixture's weights: a target whose whole mixture has
    /// been in the footprint on the field for [`miss_run`] frames since its last detection
    /// is not where the mixture says, and its published estimate ([`Tracker::estimates`];
    /// not the mixture association uses) widens by this σ per further such frame (to 5 m).
    /// A phantom track then loses its value to the planner instead of holding the drone over
    /// it; 0 = off `[m]`.
    pub miss_spread: f64,
    /// Negative information for obstacles: a confirmed obstacle track predicted inside the
    /// obstacle footprint and missed [`miss_run`] frames since its last detection is not
    /// there. Its pole is then somewhere in the gap between its neighbours on the circle (the
    /// poles drive one circle in a fixed order; the widest gap when the track sat on another
    /// track's pole): the track moves to the gap's middle with a quarter of the gap as its
    /// angle's σ, so its plausible arc covers the gap. Two tracks
    /// on one pole, after which the pole left without a track hit the drone (seed 67), end so.
    /// Off by default: over seeds 1–100 at the detector level it scored 3.68 (1 crash)
    /// against 3.90 (1 crash) without, the released tracks' wide arcs blocking more maneuvers.
    pub obstacle_release: bool,
    /// Probability that one top touch turns the robot twice, 90° `[-]`: the drone is still on
    /// the plate when the first 45° turn ends (0.61 s), and the pressed switch turns it again.
    /// 8 % of the touches in four games (seeds 110, 131, 135, 193: 15 of 172); a told touch
    /// branches each driving component into a 45° spin and, with this weight, a 90° one.
    /// 0 (off) by default: at 0.08 the detector level scored 6.21 → 5.90 (−0.31 ± 0.29,
    /// seeds 1–100) and 5.88 → 5.83 (−0.05 ± 0.38, seeds 101–200), violations 9 → 4.
    pub double_touch: f64,
}

/// Consecutive in-view misses before [`TrackerConfig::miss_spread`] widens a target: the
/// fewest that a robot really there is missed in a row with probability under 1e-5 at the
/// configured detection probability (5 at 0.9, 3 at 0.99) `[-]`.
pub fn miss_run(detection_probability: f64) -> u32 {
    let q = (1.0 - detection_probability).clamp(1e-9, 0.999);
    ((1e-5f64).ln() / q.ln()).ceil().clamp(1.0, 1000.0) as u32
}

/// Largest position variance [`TrackerConfig::miss_spread`] widens an estimate to `[m²]`.
const MISS_SPREAD_MAX_VAR: f64 = 25.0;

impl TrackerConfig {
    /// The Mission 7 arena and the competition firmware (`../shared/design.md`) with the
    /// detection model of the evaluation (σ 0.10 m, `P_d` 0.9).
    pub fn mission7() -> TrackerConfig {
        Self::for_arena(20.0, 10, 4)
    }

    /// The Mission 7 firmware on a square field of side `field_size` `[m]` (origin at its
    /// south-west corner, so centred at `field_size / 2`), with `targets` target robots (half
    /// of them red, rounded up) and `obstacles` obstacle robots circling the centre: the
    /// arena config's values (`arena.toml`), not a hard-coded field.
    pub fn for_arena(field_size: f64, targets: u32, obstacles: u32) -> TrackerConfig {
        let c = field_size / 2.0;
        let sigma_o = ((64.0f64 * 64.0 - 1.0) / 12.0).sqrt() * 1e-3;
        let per_segment = 2.0 * sigma_o * 0.85 / 0.258;
        let spin_rate = 2.0 * 0.165 / 0.258;
        TrackerConfig {
            field_size,
            centre: [c, c],
            robot_radius: 0.17,
            targets_per_colour: targets.div_ceil(2) as usize,
            obstacles: obstacles as usize,
            detection_probability: 0.9,
            gate: 13.8,
            stale_gate: 2.0,
            confirm_hits: 5,
            tentative_timeout: 1.5,
            reacquire_after: 1.0,
            reacquire_gap: 2.0,
            reacquire_weight: 0.2,
            reidentify_confidence: 0.999,
            reidentify_gate: 6.0,
            speed: 0.330,
            spin_rate,
            spin_180: 2.456,
            spin_45: 2.456 / 4.0,
            period: 20.0,
            noise_period: 5.0,
            noise_duration: 0.85,
            noise_heading_variance: per_segment * per_segment,
            heading_diffusion: 2e-4,
            position_diffusion: 4e-4,
            branch_interval: 0.1,
            bump_hazard: 1.0 / 90.0,
            contact_hazard: 3.0,
            contact_distance: 0.5,
            weight_floor: 1e-3,
            retire_probability: 0.95,
            spin_start_sigma: 0.08,
            obstacle: ObstacleModel::mission7([c, c], 0.10),
            obstacle_direct_sigma: 1.0,
            miss_spread: 0.3,
            obstacle_release: false,
            double_touch: 0.0,
        }
    }
}

/// One component of a target's mixture.
#[derive(Debug, Clone, PartialEq)]
pub struct Component {
    /// Weight `[-]`.
    pub weight: f64,
    /// Mean `[x, y, heading]` (world ENU `[m]`, `[rad]`).
    pub mean: Vector3<f64>,
    /// Covariance.
    pub cov: Matrix3<f64>,
    /// Mode.
    pub mode: Mode,
    /// When the current spin started (or the last one ended) `[s]`.
    pub mode_since: f64,
    /// A reversal fell due while spinning for another cause: it starts when this spin ends.
    pub queued: bool,
    /// This spin branch was spawned while another robot was predicted in contact in front.
    pub contact: bool,
    pub(crate) hits_at_mode: u32,
}

/// What the tracker knows of one robot.
#[derive(Debug, Clone)]
pub struct Track {
    /// Identity, stable over the run `[-]`.
    pub id: u32,
    /// Class.
    pub class: Class,
    /// Lifecycle.
    pub status: Status,
    /// Target mixture (empty for obstacles).
    pub components: Vec<Component>,
    /// Obstacle filter (`None` for targets).
    pub obstacle: Option<Ukf>,
    /// Detections taken `[-]`.
    pub hits: u32,
    /// Time of the first detection `[s]`.
    pub born: f64,
    /// Time of the last detection `[s]`.
    pub last_seen: f64,
    /// Time it was confirmed `[s]`.
    pub confirmed_at: Option<f64>,
    /// Time its current state began: birth, or the birth of the tentative track it was
    /// re-identified from `[s]`.
    pub acquired: f64,
    last_branch: f64,
    /// Where it was last detected, world ENU `[m]`.
    seen_at: [f64; 2],
    /// Frames since its last detection that it was predicted in the footprint (a target: its
    /// whole mixture, on the field; an obstacle: its mean) `[-]`.
    missed: u32,
}

/// A published estimate of one track.
#[derive(Debug, Clone, PartialEq)]
pub struct Estimate {
    /// Track id.
    pub id: u32,
    /// Class.
    pub class: Class,
    /// Lifecycle.
    pub status: Status,
    /// Mean `[x, y, heading]` (world ENU `[m]`, `[rad]`).
    pub mean: [f64; 3],
    /// Covariance of the mean, row-major 3 × 3.
    pub cov: [f64; 9],
    /// Expected ground speed along the heading `[m/s]`.
    pub speed: f64,
    /// Probability of each `msgs::robot_mode` (driving, noise, spin timer, spin bump, spin
    /// touch, stopped, left field) `[-]`.
    pub mode_probabilities: [f64; 7],
    /// Expected time in the most probable mode `[s]`.
    pub time_in_mode: f64,
    /// Time of the last detection `[s]`.
    pub last_seen: f64,
    /// Components held.
    pub components: usize,
}

/// A target's predicted distribution over a horizon ([`Tracker::predict_ahead`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Prediction {
    /// The mixture, weights summing to 1.
    pub components: Vec<Component>,
    /// Probability of each `msgs::robot_mode` at the horizon `[-]`.
    pub mode_probabilities: [f64; 7],
}

impl Prediction {
    /// Mixture density of the position at `p` `[1/m²]`.
    pub fn position_density(&self, p: [f64; 2]) -> f64 {
        position_density(&self.components, p)
    }
}

/// A planned drone action for [`Tracker::predict_ahead`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlannedEvent {
    /// When, from now `[s]`.
    pub after: f64,
    /// A top touch (`false`: a block).
    pub touch: bool,
}

/// The tracker.
#[derive(Debug, Clone)]
pub struct Tracker {
    /// Settings.
    pub config: TrackerConfig,
    /// The shared 20 s timer phase.
    pub phase: SharedPhase,
    tracks: Vec<Track>,
    t: f64,
    next_id: u32,
    wm: [f64; 7],
    wc: [f64; 7],
    gamma: f64,
    phase_applied: bool,
    /// [`Self::timer_offset`], recomputed whenever a sample is added.
    offset: Option<(f64, f64)>,
    /// The timer's start when the rules give it ([`Self::know_timer_offset`]): it takes the
    /// place of the estimate from observed spins.
    known_offset: Option<(f64, f64)>,
    /// Tests only: the birth mode instead of [`Tracker::birth_mode`]'s.
    #[cfg(test)]
    forced_birth: Option<Mode>,
    counters: Counters,
}

/// What track management did so far.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counters {
    /// Tracks confirmed with a new id `[-]`.
    pub confirmed: u32,
    /// Tentative tracks that took over a confirmed (or retired) track of a full class `[-]`.
    pub reidentified: u32,
    /// Tracks dropped as duplicates of another on the same robot `[-]`.
    pub duplicates: u32,
    /// Tentative tracks dropped unconfirmed `[-]`.
    pub expired: u32,
    /// Re-acquisitions not sure enough to keep the stale track's identity: the robot took
    /// its place under a new identity.
    pub relabelled: u32,
    /// Obstacle tracks missed where the stereo pair looked, moved into the gap between their
    /// neighbours ([`TrackerConfig::obstacle_release`]) `[-]`.
    pub released: u32,
}

/// Six driving hypotheses at `z` `[m]` with headings 60° apart (σ 30°) and position
/// covariance `r`, sharing `weight`: what one detection says about a robot.
fn heading_hypotheses(
    z: [f64; 2],
    r: &Matrix2<f64>,
    weight: f64,
    t: f64,
    hits: u32,
    mode: Mode,
) -> impl Iterator<Item = Component> + '_ {
    (0..6).map(move |k| {
        let mut cov = Matrix3::zeros();
        cov.fixed_view_mut::<2, 2>(0, 0).copy_from(r);
        cov[(2, 2)] = (std::f64::consts::PI / 6.0).powi(2);
        Component {
            weight: weight / 6.0,
            mean: Vector3::new(
                z[0],
                z[1],
                wrap_angle(k as f64 * std::f64::consts::FRAC_PI_3),
            ),
            cov,
            mode,
            mode_since: t,
            queued: false,
            contact: false,
            hits_at_mode: hits,
        }
    })
}

/// Mixture density of the position marginal.
pub fn position_density(components: &[Component], p: [f64; 2]) -> f64 {
    components
        .iter()
        .map(|c| {
            let s = c.cov.fixed_view::<2, 2>(0, 0).into_owned();
            let d = Vector2::new(p[0] - c.mean[0], p[1] - c.mean[1]);
            let det = s.determinant();
            if det <= 0.0 {
                return 0.0;
            }
            let m2 = d.dot(&(s.try_inverse().unwrap_or(Matrix2::zeros()) * d));
            c.weight * (-0.5 * m2).exp() / (std::f64::consts::TAU * det.sqrt())
        })
        .sum()
}

/// Squared Mahalanobis distance `dᵀ S⁻¹ d`; infinite where `s` is singular.
fn mahalanobis2(s: &Matrix2<f64>, d: &Vector2<f64>) -> f64 {
    s.try_inverse()
        .map(|si| d.dot(&(si * d)))
        .unwrap_or(f64::INFINITY)
}

/// −ln of the overlap ∫ p_a p_b of two mixtures over (x, y, heading), each pair's covariance
/// widened by `extra`: `−ln Σ w_a w_b N(μ_a − μ_b; 0, Σ_a + Σ_b + extra)`, heading
/// differences wrapped, summed in log space (far tails do not underflow into ties).
fn mixture_overlap(a: &[Component], b: &[Component], extra: &Matrix3<f64>) -> f64 {
    let mut logs = Vec::with_capacity(a.len() * b.len());
    for ca in a {
        for cb in b {
            let s = ca.cov + cb.cov + extra;
            let mut d = ca.mean - cb.mean;
            d[2] = wrap_angle(d[2]);
            let Some(si) = s.try_inverse() else { continue };
            let det = s.determinant();
            if det <= 0.0 {
                continue;
            }
            logs.push(
                (ca.weight * cb.weight).max(1e-300).ln()
                    - 0.5 * d.dot(&(si * d))
                    - 0.5 * det.ln()
                    - 1.5 * std::f64::consts::TAU.ln(),
            );
        }
    }
    let top = logs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if !top.is_finite() {
        return f64::INFINITY;
    }
    -(top + logs.iter().map(|l| (l - top).exp()).sum::<f64>().ln())
}

/// Moment-matched position mean and covariance of a mixture.
fn position_moments(components: &[Component]) -> (Vector2<f64>, Matrix2<f64>) {
    let mut m = Vector2::zeros();
    let mut wsum = 0.0;
    for c in components {
        m += c.weight * Vector2::new(c.mean[0], c.mean[1]);
        wsum += c.weight;
    }
    let m = m / wsum.max(1e-300);
    let mut p = Matrix2::zeros();
    for c in components {
        let d = Vector2::new(c.mean[0], c.mean[1]) - m;
        p += c.weight * (c.cov.fixed_view::<2, 2>(0, 0) + d * d.transpose());
    }
    (m, p / wsum.max(1e-300))
}

impl Tracker {
    /// An empty tracker at time `t` `[s]`.
    pub fn new(config: TrackerConfig, t: f64) -> Tracker {
        let sp = MerweScaled::new(3, 0.5, 2.0, 0.0);
        let (wm, wc) = sp.weights();
        let mut wm7 = [0.0; 7];
        let mut wc7 = [0.0; 7];
        for i in 0..7 {
            wm7[i] = wm[i];
            wc7[i] = wc[i];
        }
        Tracker {
            phase: SharedPhase::new(config.period),
            config,
            tracks: Vec::new(),
            t,
            next_id: 0,
            wm: wm7,
            wc: wc7,
            gamma: (3.0 + sp.lambda()).sqrt(),
            phase_applied: false,
            offset: None,
            known_offset: None,
            #[cfg(test)]
            forced_birth: None,
            counters: Counters::default(),
        }
    }

    /// When the timer phase first becomes known, the last reversal may have passed unseen for
    /// some tracks: a driving component that has not spun since that reversal is moved to
    /// where the reversal would have put it (stopped for the spin, then driving back).
    fn apply_missed_reversal(&mut self, offset: f64) {
        let cfg = &self.config;
        let last = offset + cfg.period * ((self.t - offset) / cfg.period).floor();
        let since = self.t - last;
        if last <= 0.0 || since <= 0.0 {
            return;
        }
        for tr in &mut self.tracks {
            if tr.obstacle.is_some() || matches!(tr.status, Status::Retired(_)) {
                continue;
            }
            for c in &mut tr.components {
                if c.mode != Mode::Drive || c.mode_since > last {
                    continue;
                }
                let (dx, dy) = (c.mean[2].cos(), c.mean[2].sin());
                if since < cfg.spin_180 {
                    let back = cfg.speed * since;
                    c.mean[0] -= back * dx;
                    c.mean[1] -= back * dy;
                    c.mean[2] = wrap_angle(c.mean[2] - cfg.spin_rate * since);
                    c.mode = Mode::Spin {
                        cause: Cause::Timer,
                        remaining: cfg.spin_180 - since,
                    };
                } else {
                    let back = cfg.speed * (2.0 * since - cfg.spin_180);
                    c.mean[0] -= back * dx;
                    c.mean[1] -= back * dy;
                    c.mean[2] = wrap_angle(c.mean[2] - cfg.spin_rate * cfg.spin_180);
                }
                c.mode_since = last;
            }
        }
    }

    /// What track management did so far.
    pub fn counters(&self) -> Counters {
        self.counters
    }

    /// The time the estimates refer to `[s]`.
    pub fn time(&self) -> f64 {
        self.t
    }

    /// Every track, tentative ones included.
    pub fn tracks(&self) -> &[Track] {
        &self.tracks
    }

    /// `t₀` and its σ `[s]` once at least two observed spin starts agree.
    pub fn timer_offset(&self) -> Option<(f64, f64)> {
        self.offset
    }

    /// The targets' shared timer started at `t0` `[s]` (σ `sigma` `[s]`): under the rules it
    /// starts with the game, so the drone knows its phase rather than estimating it from the
    /// spins it sees (which, from sparse detections, saw them about a second late).
    pub fn know_timer_offset(&mut self, t0: f64, sigma: f64) {
        if t0.is_finite() && sigma.is_finite() && sigma >= 0.0 {
            self.known_offset = Some((t0, sigma));
            self.offset = self.known_offset;
        }
    }

    fn refresh_offset(&mut self) {
        if self.known_offset.is_some() {
            self.offset = self.known_offset;
            return;
        }
        self.offset = if self.phase.counts().0 >= 2 {
            self.phase.estimate()
        } else {
            None
        };
    }

    /// Confirmed obstacle tracks at the places the rules start the obstacles (`starts`,
    /// world ENU `[m]`), at the nominal speed, as if detected now: the tracker knows where
    /// they are before it first sees them, and its model (the circle about the centre) carries
    /// them on; a detection then corrects them or, outside their gate, re-identifies one. Up
    /// to the obstacle cap; before any other obstacle track exists.
    pub fn expect_obstacles(&mut self, starts: &[[f64; 2]]) {
        let t = self.t;
        let held = self
            .tracks
            .iter()
            .filter(|x| x.class == Class::Obstacle)
            .count();
        for &p in starts
            .iter()
            .take(self.config.obstacles.saturating_sub(held))
        {
            let f = self.config.obstacle.start(p, OBSTACLE_MEAN_SPEED);
            self.tracks.push(Track {
                id: self.next_id,
                class: Class::Obstacle,
                status: Status::Confirmed,
                components: Vec::new(),
                obstacle: Some(f),
                hits: 0,
                born: t,
                last_seen: t,
                confirmed_at: Some(t),
                acquired: t,
                last_branch: t,
                seen_at: p,
                missed: 0,
            });
            self.next_id += 1;
            self.counters.confirmed += 1;
        }
    }

    /// Advances every track by `dt` `[s]`.
    pub fn predict(&mut self, dt: f64) {
        if !(dt.is_finite() && dt > 0.0) {
            return;
        }
        let t0 = self.t;
        let t1 = t0 + dt;
        let offset = self.timer_offset().map(|(o, _)| o);
        if let (Some(o), false) = (offset, self.phase_applied) {
            self.phase_applied = true;
            self.apply_missed_reversal(o);
        }
        let hazards = self.contact_hazards();
        let mut samples = Vec::new();
        for (k, track) in self.tracks.iter_mut().enumerate() {
            if matches!(track.status, Status::Retired(_)) {
                continue;
            }
            if let Some(f) = &mut track.obstacle {
                let _ = self.config.obstacle.predict_repaired(f, dt);
                continue;
            }
            for c in &mut track.components {
                advance(
                    &self.config,
                    c,
                    t0,
                    dt,
                    offset,
                    track.hits,
                    (&self.wm, &self.wc, self.gamma),
                    &mut samples,
                );
            }
            // Unexplained spins: branch every interval.
            let since = t1 - track.last_branch;
            if since >= self.config.branch_interval {
                let mut lambda = self.config.bump_hazard + hazards[k];
                if offset.is_none() {
                    lambda += 1.0 / self.config.period;
                }
                let p = 1.0 - (-lambda * since).exp();
                let half = 0.5 * self.config.branch_interval.min(since);
                let mut born = Vec::new();
                for c in &mut track.components {
                    if c.mode == Mode::Drive && c.weight * p > self.config.weight_floor {
                        let mut b = c.clone();
                        b.weight = c.weight * p;
                        c.weight *= 1.0 - p;
                        b.mode = Mode::Spin {
                            cause: Cause::Bump,
                            remaining: self.config.spin_180 - half,
                        };
                        b.mean[2] = wrap_angle(b.mean[2] - self.config.spin_rate * half);
                        b.mode_since = t1 - half;
                        b.hits_at_mode = track.hits;
                        b.contact = hazards[k] > 0.0;
                        born.push(b);
                    }
                }
                track.components.extend(born);
                track.last_branch = t1;
            }
            reduce(&self.config, &mut track.components);
        }
        // Spin starts seen through a whole spin feed the shared phase.
        // Once the phase is known it is kept: a later sample refines it only if it agrees
        // (within 3 combined σ); one that does not is a bump spin and is not stored, so
        // bumps at a recurring phase cannot outvote the reversals seen before.
        for (start, weight_ok) in samples {
            if !weight_ok {
                continue;
            }
            let sigma = self.config.spin_start_sigma;
            match self.timer_offset() {
                None => {
                    let _: Sample = self.phase.add(start, sigma);
                }
                Some((o, sd)) => {
                    let p = self.config.period;
                    let d = (start - o + 0.5 * p).rem_euclid(p) - 0.5 * p;
                    if d.abs() <= self.phase.gate_sigmas * (sigma * sigma + sd * sd).sqrt() {
                        let _: Sample = self.phase.add(start, sigma);
                    }
                }
            }
            self.refresh_offset();
        }
        self.t = t1;
        self.retire();
    }

    /// Per track: the extra bump rate from robots predicted in contact in front `[1/s]`.
    fn contact_hazards(&self) -> Vec<f64> {
        let pos: Vec<Option<([f64; 2], Option<f64>)>> = self
            .tracks
            .iter()
            .map(|t| match t.status {
                Status::Confirmed => {
                    let (m, _) = self.predicted_position(t);
                    let h = if t.class == Class::Obstacle {
                        None
                    } else {
                        // The heaviest component's heading.
                        t.components
                            .iter()
                            .max_by(|a, b| a.weight.total_cmp(&b.weight))
                            .map(|c| c.mean[2])
                    };
                    Some(([m[0], m[1]], h))
                }
                _ => None,
            })
            .collect();
        let mut out = vec![0.0; self.tracks.len()];
        for i in 0..pos.len() {
            let Some((pi, Some(hi))) = pos[i] else {
                continue;
            };
            for (j, pj) in pos.iter().enumerate() {
                let Some((pj, _)) = pj else { continue };
                if i == j {
                    continue;
                }
                let d = [pj[0] - pi[0], pj[1] - pi[1]];
                let dist = d[0].hypot(d[1]);
                if dist < self.config.contact_distance && d[0] * hi.cos() + d[1] * hi.sin() > 0.0 {
                    out[i] = self.config.contact_hazard;
                }
            }
        }
        out
    }

    /// Applies a known drone action to the nearest target track within 0.6 m of its place.
    pub fn event(&mut self, event: DroneEvent) {
        let (p, cause, spin) = match event {
            DroneEvent::TopTouch(p) => (p, Cause::Touch, self.config.spin_45),
            DroneEvent::Block(p) => (p, Cause::Block, self.config.spin_180),
        };
        let t = self.t;
        let mut best: Option<(usize, f64)> = None;
        for (i, tr) in self.tracks.iter().enumerate() {
            if tr.class == Class::Obstacle || tr.status != Status::Confirmed {
                continue;
            }
            let e = self.estimate_of(tr);
            let d = (e.mean[0] - p[0]).hypot(e.mean[1] - p[1]);
            if d < 0.6 && best.is_none_or(|b| d < b.1) {
                best = Some((i, d));
            }
        }
        if let Some((i, _)) = best {
            let double = match cause {
                Cause::Touch => self.config.double_touch.clamp(0.0, 1.0),
                _ => 0.0,
            };
            let floor = self.config.weight_floor;
            let tr = &mut self.tracks[i];
            let mut born = Vec::new();
            for c in &mut tr.components {
                if c.mode == Mode::Drive {
                    if c.weight * double > floor {
                        let mut b = c.clone();
                        b.weight = c.weight * double;
                        c.weight *= 1.0 - double;
                        b.mode = Mode::Spin {
                            cause,
                            remaining: 2.0 * spin,
                        };
                        b.mode_since = t;
                        b.hits_at_mode = tr.hits;
                        born.push(b);
                    }
                    c.mode = Mode::Spin {
                        cause,
                        remaining: spin,
                    };
                    c.mode_since = t;
                    c.hits_at_mode = tr.hits;
                }
            }
            tr.components.extend(born);
            reduce(&self.config, &mut tr.components);
        }
    }

    /// Fuses one perception cycle (detections at the current time).
    pub fn update(&mut self, frame: Frame<'_>) {
        let t = self.t;
        for &class in frame.classes {
            let dets: Vec<&Detection> = frame
                .detections
                .iter()
                .filter(|d| {
                    d.class == class
                        && d.position
                            .iter()
                            .chain(&d.covariance)
                            .all(|v| v.is_finite())
                })
                .collect();
            let idx: Vec<usize> = (0..self.tracks.len())
                .filter(|&i| {
                    self.tracks[i].class == class
                        && !matches!(self.tracks[i].status, Status::Retired(_))
                })
                .collect();
            let r_of = |d: &Detection| {
                Matrix2::new(
                    d.covariance[0],
                    d.covariance[1],
                    d.covariance[2],
                    d.covariance[3],
                )
            };
            let r_nominal = dets
                .first()
                .map(|d| r_of(d))
                .unwrap_or(Matrix2::identity() * 0.01);
            // Two stages, as SORT-style trackers cascade: the confirmed (and retired) tracks
            // take their detections first, and only the detections they leave go to the
            // tentative tracks. A tentative track born beside a confirmed one (from an outlier
            // or a false alarm) then cannot take that robot's detections and get confirmed
            // into another robot's identity.
            let mut taken = vec![false; dets.len()];
            let mut refused: Vec<usize> = Vec::new();
            for stage in [false, true] {
                let tracks: Vec<usize> = idx
                    .iter()
                    .copied()
                    .filter(|&i| (self.tracks[i].status == Status::Tentative) == stage)
                    .collect();
                let free: Vec<usize> = (0..dets.len()).filter(|&j| !taken[j]).collect();
                let mut assignment = self.associate(&tracks, &dets, &free, &r_nominal);
                // A stale track taking a detection claims that robot's identity: only when it
                // explains the detection clearly better than every other stale track of the
                // class (the share `reidentify_confidence` of their likelihood). Otherwise the
                // detection goes to a tentative track, and identity is decided there.
                if !stage {
                    let stale: Vec<usize> = idx
                        .iter()
                        .copied()
                        .filter(|&x| {
                            self.tracks[x].status != Status::Tentative
                                && t - self.tracks[x].last_seen >= self.config.reacquire_after
                        })
                        .collect();
                    for (k, &i) in tracks.iter().enumerate() {
                        let Some(j) = assignment[k] else { continue };
                        if !stale.contains(&i) || stale.len() < 2 {
                            continue;
                        }
                        let z = Vector2::new(dets[j].position[0], dets[j].position[1]);
                        let r = r_of(dets[j]);
                        let like = |x: usize| -> f64 {
                            self.predicted_parts(&self.tracks[x], &r)
                                .iter()
                                .map(|(w, mu, s)| {
                                    let d2 = mahalanobis2(s, &(z - mu));
                                    w * (-0.5 * d2).exp() / s.determinant().max(1e-300).sqrt()
                                })
                                .sum()
                        };
                        let own = like(i);
                        let total: f64 = stale.iter().map(|&x| like(x)).sum();
                        if total > 0.0 && own / total < self.config.reidentify_confidence {
                            assignment[k] = None;
                            refused.push(i);
                        }
                    }
                }
                for (k, &i) in tracks.iter().enumerate() {
                    match assignment[k] {
                        Some(j) => {
                            taken[j] = true;
                            let d = dets[j];
                            self.fuse(i, d.position, r_of(d));
                        }
                        None => self.miss(i, frame.footprint),
                    }
                }
            }
            for (j, d) in dets.iter().enumerate() {
                let inside = d.position.iter().all(|&v| {
                    v > -self.config.robot_radius
                        && v < self.config.field_size + self.config.robot_radius
                });
                if taken[j] || !inside {
                    continue;
                }
                // Two robots' centres are never closer than two radii: a detection that
                // close to a track of its class is that track's, not a new robot.
                let near = idx.iter().filter(|i| !refused.contains(i)).any(|&i| {
                    let (m, _) = self.predicted_position(&self.tracks[i]);
                    (m[0] - d.position[0]).hypot(m[1] - d.position[1])
                        < 2.0 * self.config.robot_radius
                });
                if !near {
                    self.spawn(d, r_of(d), t);
                }
            }
        }
        self.manage();
    }

    /// Global nearest neighbour between `tracks` (indices) and the detections `free`
    /// (indices into `dets`): for each track, the index into `dets` it takes, if any. Costs are
    /// the negative log-likelihood of a detection under the track's predicted mixture
    /// (`−2 ln Σ w N`, up to a constant), gated where no component's squared Mahalanobis
    /// distance is inside the gate; a track left without a detection costs a detection on the
    /// gate.
    fn associate(
        &self,
        tracks: &[usize],
        dets: &[&Detection],
        free: &[usize],
        r_nominal: &Matrix2<f64>,
    ) -> Vec<Option<usize>> {
        if tracks.is_empty() {
            return Vec::new();
        }
        let mut cost = DMatrix::from_element(tracks.len(), free.len(), f64::INFINITY);
        let mut miss = vec![0.0; tracks.len()];
        let (mut d2s, mut terms) = (Vec::new(), Vec::new());
        for (k, &i) in tracks.iter().enumerate() {
            let parts = self.predicted_parts(&self.tracks[i], r_nominal);
            // Per part, once: ln w, the inverse and ln det of the innovation covariance.
            let pre: Vec<(f64, Option<Matrix2<f64>>, f64)> = parts
                .iter()
                .map(|p| {
                    (
                        p.0.max(1e-300).ln(),
                        p.2.try_inverse(),
                        p.2.determinant().max(1e-300).ln(),
                    )
                })
                .collect();
            let at = |terms: &mut Vec<f64>, d2: &dyn Fn(usize) -> f64| {
                terms.clear();
                terms.extend(
                    pre.iter()
                        .enumerate()
                        .map(|(n, (lw, _, ld))| lw - 0.5 * (d2(n) + ld)),
                );
                terms.sort_by(f64::total_cmp);
                let top = terms.last().copied().unwrap_or(f64::NEG_INFINITY);
                -2.0 * (top + terms.iter().map(|x| (x - top).exp()).sum::<f64>().ln())
            };
            let gate = if self.t - self.tracks[i].last_seen >= self.config.reacquire_after {
                self.config.stale_gate
            } else {
                self.config.gate
            };
            miss[k] = at(&mut terms, &|_| gate);
            if self.too_wide_for_direct(&self.tracks[i]) {
                continue;
            }
            for (c, &j) in free.iter().enumerate() {
                let d = dets[j];
                let z = Vector2::new(d.position[0], d.position[1]);
                d2s.clear();
                d2s.extend(parts.iter().zip(&pre).map(|(p, (_, si, _))| {
                    let y = z - p.1;
                    si.map(|si| y.dot(&(si * y))).unwrap_or(f64::INFINITY)
                }));
                if d2s.iter().any(|&x| x <= gate) {
                    cost[(k, c)] = at(&mut terms, &|n| d2s[n]);
                }
            }
        }
        gnn_costs(&cost, &miss)
            .into_iter()
            .map(|a| a.map(|c| free[c]))
            .collect()
    }

    /// A stale obstacle track too uncertain to take a detection directly
    /// ([`TrackerConfig::obstacle_direct_sigma`]).
    fn too_wide_for_direct(&self, tr: &Track) -> bool {
        if tr.obstacle.is_none() || self.t - tr.last_seen < self.config.reacquire_after {
            return false;
        }
        let (_, p) = self.predicted_position(tr);
        let l = p.symmetric_eigenvalues().max();
        !(l.is_finite() && l <= self.config.obstacle_direct_sigma.powi(2))
    }

    /// Each component's `(weight, predicted position, innovation covariance)` with
    /// measurement noise `r`.
    fn predicted_parts(&self, tr: &Track, r: &Matrix2<f64>) -> Vec<Part> {
        if tr.obstacle.is_some() {
            let (m, p) = self.predicted_position(tr);
            return vec![(1.0, m, p + r)];
        }
        tr.components
            .iter()
            .map(|c| {
                (
                    c.weight,
                    Vector2::new(c.mean[0], c.mean[1]),
                    c.cov.fixed_view::<2, 2>(0, 0) + r,
                )
            })
            .collect()
    }

    fn predicted_position(&self, tr: &Track) -> (Vector2<f64>, Matrix2<f64>) {
        if let Some(f) = &tr.obstacle {
            let (m, p) = obstacle_position(&self.config.obstacle, f);
            return (m, p);
        }
        position_moments(&tr.components)
    }

    /// The mode a robot first seen now is in: spinning out the reversal while the shared
    /// timer says every target is (a robot spinning in place is not driving at any heading),
    /// else driving.
    fn birth_mode(&self) -> Mode {
        #[cfg(test)]
        if let Some(m) = self.forced_birth {
            return m;
        }
        if let Some((o, _)) = self.offset {
            let p = self.config.period;
            let since = (self.t - o).rem_euclid(p);
            if since < self.config.spin_180 {
                return Mode::Spin {
                    cause: Cause::Timer,
                    remaining: self.config.spin_180 - since,
                };
            }
        }
        Mode::Drive
    }

    fn fuse(&mut self, i: usize, z: [f64; 2], r: Matrix2<f64>) {
        let t = self.t;
        let tr = &mut self.tracks[i];
        tr.hits += 1;
        let unseen = t - tr.last_seen;
        tr.last_seen = t;
        tr.seen_at = z;
        tr.missed = 0;
        if let Some(f) = &mut tr.obstacle {
            f.r = DMatrix::from_column_slice(2, 2, r.as_slice());
            let _ = self.config.obstacle.update_repaired(f, z);
            return;
        }
        // Back in view after a while: the robot may have done what the mixture does not hold
        // (a bump it did not branch for, a push). Hypotheses at the detection with any heading
        // take `reacquire_weight` of the mixture; the next detections decide.
        let w_new = self.config.reacquire_weight;
        let reacquire = unseen >= self.config.reacquire_gap && w_new > 0.0;
        let mode = if reacquire {
            self.birth_mode()
        } else {
            Mode::Drive
        };
        let tr = &mut self.tracks[i];
        if reacquire {
            for c in &mut tr.components {
                c.weight *= 1.0 - w_new;
            }
            let hits = tr.hits;
            tr.components
                .extend(heading_hypotheses(z, &r, w_new, t, hits, mode));
        }
        let z = Vector2::new(z[0], z[1]);
        let mut max_log = f64::NEG_INFINITY;
        let mut logs = Vec::with_capacity(tr.components.len());
        for c in &mut tr.components {
            let s = c.cov.fixed_view::<2, 2>(0, 0) + r;
            let Some(s_inv) = s.try_inverse() else {
                logs.push(f64::NEG_INFINITY);
                continue;
            };
            let y = z - Vector2::new(c.mean[0], c.mean[1]);
            let pxz: SMatrix<f64, 3, 2> = c.cov.fixed_view::<3, 2>(0, 0).into_owned();
            let k = pxz * s_inv;
            c.mean += k * y;
            c.mean[2] = wrap_angle(c.mean[2]);
            c.cov -= k * s * k.transpose();
            c.cov = (c.cov + c.cov.transpose()) * 0.5;
            let l = -0.5 * y.dot(&(s_inv * y)) - 0.5 * s.determinant().max(1e-300).ln();
            logs.push(l);
            max_log = max_log.max(l);
        }
        if max_log.is_finite() {
            for (c, l) in tr.components.iter_mut().zip(&logs) {
                c.weight *= (l - max_log).exp();
            }
        }
        reduce(&self.config, &mut tr.components);
    }

    fn miss(&mut self, i: usize, footprint: &Footprint) {
        let pd = self.config.detection_probability;
        let size = self.config.field_size;
        if self.tracks[i].obstacle.is_some() {
            let (m, _) = self.predicted_position(&self.tracks[i]);
            let tr = &mut self.tracks[i];
            if tr.status == Status::Confirmed && footprint.contains([m[0], m[1]]) {
                tr.missed = tr.missed.saturating_add(1);
            }
            return;
        }
        let tr = &mut self.tracks[i];
        let inside: Vec<bool> = tr
            .components
            .iter()
            .map(|c| footprint.contains([c.mean[0], c.mean[1]]))
            .collect();
        let w_in: f64 = tr
            .components
            .iter()
            .zip(&inside)
            .filter(|(_, i)| **i)
            .map(|(c, _)| c.weight)
            .sum();
        let total: f64 = tr.components.iter().map(|c| c.weight).sum();
        // Counted while the whole mixture is in view on the field (a robot gone over an edge
        // is not seen either); kept while out of view, reset by a detection.
        let (pm, _) = position_moments(&tr.components);
        let on_field = (0..2).all(|a| (0.0..=size).contains(&pm[a]));
        if total > 0.0 && w_in >= 0.9 * total && on_field {
            tr.missed = tr.missed.saturating_add(1);
        }
        for (c, &inside) in tr.components.iter_mut().zip(&inside) {
            if inside {
                c.weight *= 1.0 - pd;
            }
        }
        reduce(&self.config, &mut tr.components);
    }

    fn spawn(&mut self, d: &Detection, r: Matrix2<f64>, t: f64) {
        let tentative = self
            .tracks
            .iter()
            .filter(|x| x.class == d.class && x.status == Status::Tentative)
            .count();
        if tentative >= 8 {
            return;
        }
        let (obstacle, components) = if d.class == Class::Obstacle {
            let mut f = self.config.obstacle.start(d.position, OBSTACLE_MEAN_SPEED);
            f.r = DMatrix::from_column_slice(2, 2, r.as_slice());
            (Some(f), Vec::new())
        } else {
            let comps = heading_hypotheses(d.position, &r, 1.0, t, 1, self.birth_mode()).collect();
            (None, comps)
        };
        self.tracks.push(Track {
            id: u32::MAX,
            class: d.class,
            status: Status::Tentative,
            components,
            obstacle,
            hits: 1,
            born: t,
            last_seen: t,
            confirmed_at: None,
            acquired: t,
            last_branch: t,
            seen_at: d.position,
            missed: 0,
        });
    }

    /// Moves obstacle tracks missed where they were predicted in view into the gap between
    /// their neighbours ([`TrackerConfig::obstacle_release`]).
    fn release_missed_obstacles(&mut self) {
        use std::f64::consts::TAU;
        if !self.config.obstacle_release {
            return;
        }
        let run = miss_run(self.config.detection_probability);
        for i in 0..self.tracks.len() {
            let tr = &self.tracks[i];
            if tr.obstacle.is_none() || tr.status != Status::Confirmed || tr.missed < run {
                continue;
            }
            let mut others: Vec<f64> = self
                .tracks
                .iter()
                .enumerate()
                .filter(|(j, x)| *j != i && x.status == Status::Confirmed)
                .filter_map(|(_, x)| x.obstacle.as_ref().map(|f| f.x[0].rem_euclid(TAU)))
                .collect();
            if others.is_empty() {
                continue;
            }
            others.sort_by(f64::total_cmp);
            // The gaps between the others, counter-clockwise: (width, start).
            let mut gaps: Vec<(f64, f64)> =
                others.windows(2).map(|w| (w[1] - w[0], w[0])).collect();
            gaps.push((
                others[0] + TAU - others[others.len() - 1],
                others[others.len() - 1],
            ));
            // The poles keep their order on the circle: this one is in the gap its track is in,
            // unless the track sits on another's pole (within 15°), when the pole without a
            // track is likeliest in the widest gap.
            let own = self.tracks[i]
                .obstacle
                .as_ref()
                .map_or(0.0, |f| f.x[0].rem_euclid(TAU));
            let near = |a: f64, b: f64| ((a - b + 0.5 * TAU).rem_euclid(TAU) - 0.5 * TAU).abs();
            let duplicate = others.iter().any(|&a| near(a, own) < 15f64.to_radians());
            let widest = gaps
                .iter()
                .copied()
                .fold((0.0, 0.0), |b, g| if g.0 > b.0 { g } else { b });
            let containing = gaps
                .iter()
                .copied()
                .find(|&(w, from)| (own - from).rem_euclid(TAU) < w)
                .unwrap_or(widest);
            let (gap, from) = if duplicate { widest } else { containing };
            let tr = &mut self.tracks[i];
            if let Some(f) = &mut tr.obstacle {
                f.x[0] = (from + 0.5 * gap).rem_euclid(TAU);
                f.x[2] = OBSTACLE_MEAN_SPEED;
                let r_var = f.p[(1, 1)];
                f.p = DMatrix::from_diagonal(&DVector::from_vec(vec![
                    (0.25 * gap).powi(2),
                    r_var,
                    0.01f64.powi(2),
                ]));
            }
            tr.missed = 0;
            self.counters.released += 1;
        }
    }

    /// Drops duplicates, confirms, re-identifies and drops tentative tracks.
    fn manage(&mut self) {
        self.release_missed_obstacles();
        let t = self.t;
        // Two tracks of one class closer than a robot radius follow one robot: keep the one
        // detected last.
        let mut drop = Vec::new();
        let at: Vec<Vector2<f64>> = self
            .tracks
            .iter()
            .map(|t| self.predicted_position(t).0)
            .collect();
        for i in 0..self.tracks.len() {
            for j in i + 1..self.tracks.len() {
                let (a, b) = (&self.tracks[i], &self.tracks[j]);
                if a.class != b.class
                    || matches!(a.status, Status::Retired(_))
                    || matches!(b.status, Status::Retired(_))
                {
                    continue;
                }
                if (at[i] - at[j]).norm() < self.config.robot_radius {
                    let keep_a = match (a.status, b.status) {
                        (Status::Confirmed, Status::Tentative) => true,
                        (Status::Tentative, Status::Confirmed) => false,
                        // The stale one drifted onto a robot the other follows.
                        _ => (a.last_seen, a.hits) >= (b.last_seen, b.hits),
                    };
                    drop.push(if keep_a { j } else { i });
                }
            }
        }
        drop.sort_unstable();
        drop.dedup();
        for k in drop.into_iter().rev() {
            if self.tracks[k].status != Status::Tentative {
                self.counters.duplicates += 1;
            }
            self.tracks.remove(k);
        }
        let mut i = 0;
        while i < self.tracks.len() {
            let tr = &self.tracks[i];
            if tr.status != Status::Tentative {
                i += 1;
                continue;
            }
            if t - tr.born > self.config.tentative_timeout {
                self.tracks.remove(i);
                self.counters.expired += 1;
                continue;
            }
            if tr.hits < self.config.confirm_hits {
                i += 1;
                continue;
            }
            let class = tr.class;
            let cap = if class == Class::Obstacle {
                self.config.obstacles
            } else {
                self.config.targets_per_colour
            };
            let held = self
                .tracks
                .iter()
                .filter(|x| x.class == class && x.status != Status::Tentative)
                .count();
            if held < cap {
                let tr = &mut self.tracks[i];
                tr.status = Status::Confirmed;
                tr.confirmed_at = Some(t);
                tr.id = self.next_id;
                self.next_id += 1;
                self.counters.confirmed += 1;
                i += 1;
                continue;
            }
            // Full: re-identify the confirmed track not seen for a while under whose predicted
            // mixture the new track's state (position and heading) is most likely: the
            // overlap of the two mixtures, with 0.25 m and 20° of unmodelled motion added.
            // It keeps that track's identity only when the match is sure (see below).
            let (m, p_new) = self.predicted_position(&self.tracks[i]);
            let extra =
                Matrix3::from_diagonal(&Vector3::new(0.0625, 0.0625, 20f64.to_radians().powi(2)));
            let mut best: Option<(usize, f64)> = None;
            let mut best_plausible = false;
            let reid_gate = self.config.reidentify_gate;
            let mut scores: Vec<f64> = Vec::new();
            for (j, x) in self.tracks.iter().enumerate() {
                // Retired tracks are candidates too: a robot seen again was not gone.
                if x.class != class
                    || x.status == Status::Tentative
                    || t - x.last_seen < self.config.reacquire_after
                {
                    continue;
                }
                let score = if let (Some(fo), Some(fnew)) = (&x.obstacle, &self.tracks[i].obstacle)
                {
                    obstacle_match_score(fo, fnew, 0.0625)
                } else {
                    mixture_overlap(&x.components, &self.tracks[i].components, &extra)
                };
                // A robot drives at most `speed`: one last seen farther away than it could
                // have driven since (plus a metre for noise and pushes) is not this one.
                let reach = self.config.speed * (t - x.last_seen) + 1.0;
                let far = (m[0] - x.seen_at[0]).hypot(m[1] - x.seen_at[1]) > reach;
                let score = if far { 1e6 + score.min(1e6) } else { score };
                // Plausible: inside the gate of some component's position.
                let r_extra = p_new + extra.fixed_view::<2, 2>(0, 0);
                let d2 = self
                    .predicted_parts(x, &r_extra)
                    .iter()
                    .map(|(_, mu, s)| mahalanobis2(s, &(m - mu)))
                    .fold(f64::INFINITY, f64::min);
                let plausible = !far && d2 <= reid_gate;
                scores.push(score);
                if best.is_none_or(|b| score < b.1) {
                    best = Some((j, score));
                    best_plausible = plausible;
                }
            }
            match best {
                Some((j, s_best)) => {
                    // The best candidate's share of the likelihood (each candidate equally
                    // likely before the detection).
                    let posterior = 1.0 / scores.iter().map(|s| (s_best - s).exp()).sum::<f64>();
                    let conf = self.config.reidentify_confidence;
                    let new = self.tracks.remove(i);
                    let j = if j > i { j - 1 } else { j };
                    let old = &mut self.tracks[j];
                    if posterior < conf || !best_plausible {
                        // Not sure which robot this is: it takes the likeliest stale track's
                        // place under a new identity, and that identity ends.
                        old.id = self.next_id;
                        self.next_id += 1;
                        old.born = new.born;
                        old.confirmed_at = Some(t);
                        old.hits = 0;
                        self.counters.relabelled += 1;
                    } else {
                        self.counters.reidentified += 1;
                    }
                    old.components = new.components;
                    old.obstacle = new.obstacle;
                    old.hits += new.hits;
                    old.last_seen = new.last_seen;
                    old.last_branch = new.last_branch;
                    old.acquired = new.born;
                    old.status = Status::Confirmed;
                }
                None => i += 1,
            }
        }
    }

    fn retire(&mut self) {
        let (size, r) = (self.config.field_size, self.config.robot_radius);
        for tr in &mut self.tracks {
            if tr.status != Status::Confirmed || tr.obstacle.is_some() {
                continue;
            }
            let mut out = 0.0;
            let mut green = 0.0;
            for c in &tr.components {
                let sx = c.cov[(0, 0)].max(1e-12).sqrt();
                let sy = c.cov[(1, 1)].max(1e-12).sqrt();
                let beyond = |m: f64, s: f64, edge: f64, up: bool| {
                    let z = if up { (m - edge) / s } else { (edge - m) / s };
                    crate::target::phi(z)
                };
                let p_green = beyond(c.mean[1], sy, size + r, true);
                let others = [
                    beyond(c.mean[0], sx, -r, false),
                    beyond(c.mean[0], sx, size + r, true),
                    beyond(c.mean[1], sy, -r, false),
                ];
                let p_in = (1.0 - p_green) * others.iter().map(|p| 1.0 - p).product::<f64>();
                out += c.weight * (1.0 - p_in);
                green += c.weight * p_green;
            }
            if out > self.config.retire_probability {
                let fate = if green > 0.5 * out {
                    Fate::Scored
                } else {
                    Fate::Lost
                };
                tr.status = Status::Retired(fate);
            }
        }
    }

    /// The estimate of every confirmed or retired track, by id.
    pub fn estimates(&self) -> Vec<Estimate> {
        let mut v: Vec<Estimate> = self
            .tracks
            .iter()
            .filter(|t| t.status != Status::Tentative)
            .map(|t| self.estimate_of(t))
            .collect();
        v.sort_by_key(|e| e.id);
        v
    }

    fn estimate_of(&self, tr: &Track) -> Estimate {
        let mut probs = [0.0; 7];
        if let Status::Retired(_) = tr.status {
            probs[6] = 1.0;
        }
        if let Some(f) = &tr.obstacle {
            let v = f.x[2];
            let tangent = f.x[0] - std::f64::consts::FRAC_PI_2; // clockwise direction
            let (pm, pp) = obstacle_position(&self.config.obstacle, f);
            let stopped = v.abs() < 0.1;
            if !matches!(tr.status, Status::Retired(_)) {
                probs[if stopped { 5 } else { 0 }] = 1.0;
            }
            return Estimate {
                id: tr.id,
                class: tr.class,
                status: tr.status,
                mean: [pm[0], pm[1], wrap_angle(tangent)],
                cov: [
                    pp[(0, 0)],
                    pp[(0, 1)],
                    0.0,
                    pp[(1, 0)],
                    pp[(1, 1)],
                    0.0,
                    0.0,
                    0.0,
                    f.p[(0, 0)],
                ],
                speed: v,
                mode_probabilities: probs,
                time_in_mode: 0.0,
                last_seen: tr.last_seen,
                components: 1,
            };
        }
        let mix = &tr.components;
        let (pm, pp) = position_moments(mix);
        let (mut hs, mut hc, mut wsum, mut speed) = (0.0, 0.0, 0.0, 0.0);
        for c in mix {
            let r = (-0.5 * c.cov[(2, 2)]).exp();
            hs += c.weight * r * c.mean[2].sin();
            hc += c.weight * r * c.mean[2].cos();
            wsum += c.weight;
            if c.mode == Mode::Drive {
                speed += c.weight * self.config.speed;
            }
        }
        let h = hs.atan2(hc);
        let mut cov = [0.0; 9];
        let mut ph = 0.0;
        let mut pxh = [0.0; 2];
        for c in mix {
            let dh = wrap_angle(c.mean[2] - h);
            let d = [c.mean[0] - pm[0], c.mean[1] - pm[1]];
            ph += c.weight * (c.cov[(2, 2)] + dh * dh);
            for (k, dk) in d.iter().enumerate() {
                pxh[k] += c.weight * (c.cov[(k, 2)] + dk * dh);
            }
        }
        let w = wsum.max(1e-300);
        for a in 0..2 {
            for b in 0..2 {
                cov[3 * a + b] = pp[(a, b)];
            }
            cov[3 * a + 2] = pxh[a] / w;
            cov[6 + a] = pxh[a] / w;
        }
        cov[8] = ph / w;
        // Missed in view since its last detection: the robot is not where the mixture says,
        // which its Gaussians cannot hold; the published belief widens (the mixture, which
        // association uses, does not: widened, it took other robots' detections, 0 → 3 swaps
        // in the evaluation game).
        let run = miss_run(self.config.detection_probability);
        if tr.missed >= run
            && self.config.miss_spread > 0.0
            && !matches!(tr.status, Status::Retired(_))
        {
            let extra = self.config.miss_spread.powi(2) * f64::from(tr.missed - run + 1);
            for k in [0, 4] {
                cov[k] = cov[k].max((cov[k] + extra).min(MISS_SPREAD_MAX_VAR));
            }
        }
        let mut tim = [0.0f64; 7];
        if !matches!(tr.status, Status::Retired(_)) {
            let offset = self.timer_offset().map(|o| o.0);
            for c in mix {
                let k = self.mode_index(c, offset);
                probs[k] += c.weight / w;
                tim[k] += c.weight / w * (self.t - c.mode_since);
            }
        }
        let best = (0..7)
            .max_by(|&a, &b| probs[a].total_cmp(&probs[b]))
            .unwrap_or(0);
        Estimate {
            id: tr.id,
            class: tr.class,
            status: tr.status,
            mean: [pm[0], pm[1], h],
            cov,
            speed: speed / w,
            mode_probabilities: probs,
            time_in_mode: if probs[best] > 0.0 {
                tim[best] / probs[best]
            } else {
                0.0
            },
            last_seen: tr.last_seen,
            components: mix.len(),
        }
    }

    /// `msgs::robot_mode` index of a component.
    fn mode_index(&self, c: &Component, offset: Option<f64>) -> usize {
        match c.mode {
            Mode::Drive => match offset {
                Some(o) if in_noise_window(&self.config, self.t, o) => 1,
                _ => 0,
            },
            Mode::Spin { cause, .. } => match cause {
                Cause::Timer => 2,
                Cause::Bump => match offset {
                    Some(o) => {
                        let d = (c.mode_since - o + 0.5 * self.config.period)
                            .rem_euclid(self.config.period)
                            - 0.5 * self.config.period;
                        if d.abs() < 0.3 { 2 } else { 3 }
                    }
                    None => 3,
                },
                Cause::Block => 3,
                Cause::Touch => 4,
            },
        }
    }

    /// The distribution of track `id` `horizon` `[s]` ahead, with the drone's planned
    /// `events`, branching exactly as tracking does (no detections): the unscented
    /// transform the planner scores actions with. `None` for an unknown id or an obstacle.
    pub fn predict_ahead(
        &self,
        id: u32,
        horizon: f64,
        events: &[PlannedEvent],
    ) -> Option<Prediction> {
        let k = self
            .tracks
            .iter()
            .position(|t| t.id == id && t.obstacle.is_none() && t.status == Status::Confirmed)?;
        let mut sim = Tracker {
            config: self.config.clone(),
            phase: self.phase.clone(),
            tracks: vec![self.tracks[k].clone()],
            t: self.t,
            next_id: self.next_id,
            wm: self.wm,
            wc: self.wc,
            gamma: self.gamma,
            phase_applied: self.phase_applied,
            offset: self.offset,
            known_offset: self.known_offset,
            #[cfg(test)]
            forced_birth: self.forced_birth,
            counters: self.counters,
        };
        let mut evs: Vec<PlannedEvent> = events
            .iter()
            .copied()
            .filter(|e| e.after.is_finite() && e.after >= 0.0 && e.after <= horizon)
            .collect();
        evs.sort_by(|a, b| a.after.total_cmp(&b.after));
        let end = self.t + horizon.max(0.0);
        let step = 0.1;
        let mut next = 0;
        while sim.t < end - 1e-9 {
            let stop = evs
                .get(next)
                .map(|e| self.t + e.after)
                .unwrap_or(end)
                .min(end)
                .min(sim.t + step);
            if stop > sim.t + 1e-12 {
                sim.predict(stop - sim.t);
            }
            while next < evs.len() && self.t + evs[next].after <= sim.t + 1e-12 {
                let e = sim.estimate_of(&sim.tracks[0]);
                let p = [e.mean[0], e.mean[1]];
                sim.event(if evs[next].touch {
                    DroneEvent::TopTouch(p)
                } else {
                    DroneEvent::Block(p)
                });
                next += 1;
            }
        }
        let tr = &sim.tracks[0];
        let e = sim.estimate_of(tr);
        Some(Prediction {
            components: tr.components.clone(),
            mode_probabilities: e.mode_probabilities,
        })
    }
}

fn in_noise_window(cfg: &TrackerConfig, t: f64, offset: f64) -> bool {
    let since = (t - offset).rem_euclid(cfg.noise_period);
    let k = ((t - offset) / cfg.noise_period).floor() as i64;
    since < cfg.noise_duration
        && (k as f64 * cfg.noise_period).rem_euclid(cfg.period) > 1e-6
        && k > 0
}

/// How unlikely it is that obstacle filters `old` and `new` follow one pole: the negative log
/// density of their difference in the circle's own coordinates, the angle as a wrapped normal
/// (a Gaussian in x, y puts a track unseen for minutes, its angle spread over the circle, at
/// the circle's centre), the radius as a normal, with `extra` `[m²]` of unmodelled motion
/// along and across the circle. Lower is likelier; the scale matches a 2-D position density
/// up to a term common to every candidate.
pub(crate) fn obstacle_match_score(old: &Ukf, new: &Ukf, extra: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    let r = new.x[1].max(0.5);
    let s_a = (old.p[(0, 0)] + new.p[(0, 0)] + extra / (r * r)).max(1e-12);
    let s_r = (old.p[(1, 1)] + new.p[(1, 1)] + extra).max(1e-12);
    let da = (new.x[0] - old.x[0] + PI).rem_euclid(TAU) - PI;
    let dr = new.x[1] - old.x[1];
    let wrapped: f64 = (-3..=3)
        .map(|k| {
            let d = da + TAU * f64::from(k);
            (-0.5 * d * d / s_a).exp() / (TAU * s_a).sqrt()
        })
        .sum::<f64>()
        .max(1e-300);
    // Per metre along the circle: the angle's density over the radius.
    -(wrapped / r).ln() + 0.5 * dr * dr / s_r + 0.5 * (TAU * s_r).ln()
}

fn obstacle_position(model: &ObstacleModel, f: &Ukf) -> (Vector2<f64>, Matrix2<f64>) {
    let Ok(points) = f.points.points(&f.x, &f.p) else {
        let m = model.position(&f.x);
        return (Vector2::new(m[0], m[1]), Matrix2::identity());
    };
    let (wm, wc) = f.points.weights();
    let zs: Vec<Vector2<f64>> = (0..points.nrows())
        .map(|i| {
            let m = model.position(&points.row(i).transpose());
            Vector2::new(m[0], m[1])
        })
        .collect();
    let mean = zs
        .iter()
        .zip(wm.iter())
        .map(|(z, w)| z * *w)
        .sum::<Vector2<f64>>();
    let cov = zs
        .iter()
        .zip(wc.iter())
        .map(|(z, w)| (z - mean) * (z - mean).transpose() * *w)
        .sum::<Matrix2<f64>>();
    (mean, cov)
}

/// The drive motion of `[x, y, h]` over `d` `[s]` at `v` `[m/s]`.
fn drive(s: &Vector3<f64>, v: f64, d: f64) -> Vector3<f64> {
    Vector3::new(s[0] + v * d * s[2].cos(), s[1] + v * d * s[2].sin(), s[2])
}

/// The unscented transform of the drive motion with fixed-size matrices (the same scaled
/// point set as [`MerweScaled`], heading averaged circularly), plus `q`.
fn ut_drive(
    mean: &Vector3<f64>,
    cov: &Matrix3<f64>,
    v: f64,
    d: f64,
    q: &Matrix3<f64>,
    w: (&[f64; 7], &[f64; 7], f64),
) -> Option<(Vector3<f64>, Matrix3<f64>)> {
    let l = cov.cholesky()?.l() * w.2;
    let mut pts = [Vector3::zeros(); 7];
    pts[0] = drive(mean, v, d);
    for i in 0..3 {
        let col = l.column(i);
        pts[i + 1] = drive(&(mean + col), v, d);
        pts[i + 4] = drive(&(mean - col), v, d);
    }
    let mut m = Vector3::zeros();
    let (mut s, mut c) = (0.0, 0.0);
    for (p, wm) in pts.iter().zip(w.0) {
        m += p * *wm;
        s += wm * p[2].sin();
        c += wm * p[2].cos();
    }
    m[2] = s.atan2(c);
    let mut out = *q;
    for (p, wc) in pts.iter().zip(w.1) {
        let mut dd = p - m;
        dd[2] = wrap_angle(dd[2]);
        out += dd * dd.transpose() * *wc;
    }
    Some((m, out))
}

/// Advances one component from `t0` by `dt`, following its mode exactly; pushes the start time
/// of an unexplained 180° spin that ends here, and whether it carried most of the weight and
/// was watched through the spin.
#[allow(clippy::too_many_arguments)]
fn advance(
    cfg: &TrackerConfig,
    c: &mut Component,
    t0: f64,
    dt: f64,
    offset: Option<f64>,
    hits: u32,
    w: (&[f64; 7], &[f64; 7], f64),
    samples: &mut Vec<(f64, bool)>,
) {
    let mut t = t0;
    let end = t0 + dt;
    let next_reversal =
        |t: f64| offset.map(|o| o + cfg.period * (((t - o) / cfg.period).floor() + 1.0));
    while t < end - 1e-12 {
        match c.mode {
            Mode::Spin { cause, remaining } => {
                let d = remaining.min(end - t);
                if let Some(r) = next_reversal(t)
                    && r <= t + d
                    && cause != Cause::Timer
                {
                    c.queued = true;
                }
                c.mean[2] = wrap_angle(c.mean[2] - cfg.spin_rate * d);
                c.cov[(2, 2)] += cfg.heading_diffusion * d;
                c.cov[(0, 0)] += cfg.position_diffusion * d * 0.25;
                c.cov[(1, 1)] += cfg.position_diffusion * d * 0.25;
                t += d;
                let left = remaining - d;
                if left <= 1e-9 {
                    if cause == Cause::Bump {
                        let watched = hits.saturating_sub(c.hits_at_mode) as f64
                            >= 0.5 * cfg.spin_180 * 30.0 * 0.9;
                        // A spin a predicted contact explains says nothing about the timer.
                        samples.push((c.mode_since, watched && c.weight >= 0.6 && !c.contact));
                    }
                    if c.queued {
                        c.queued = false;
                        c.mode = Mode::Spin {
                            cause: Cause::Timer,
                            remaining: cfg.spin_180,
                        };
                    } else {
                        c.mode = Mode::Drive;
                    }
                    c.mode_since = t;
                    c.hits_at_mode = hits;
                } else {
                    c.mode = Mode::Spin {
                        cause,
                        remaining: left,
                    };
                }
            }
            Mode::Drive => {
                let mut d = end - t;
                let mut reverse = false;
                if let Some(r) = next_reversal(t)
                    && r <= end
                {
                    d = (r - t).max(0.0);
                    reverse = true;
                }
                if d > 0.0 {
                    let hdiff = match offset {
                        Some(o) => {
                            let mid = t + 0.5 * d;
                            if in_noise_window(cfg, mid, o) {
                                cfg.noise_heading_variance / cfg.noise_duration
                            } else {
                                cfg.heading_diffusion
                            }
                        }
                        None => {
                            cfg.noise_heading_variance / cfg.noise_period * 0.75
                                + cfg.heading_diffusion
                        }
                    };
                    let q = Matrix3::from_diagonal(&Vector3::new(
                        cfg.position_diffusion * d,
                        cfg.position_diffusion * d,
                        hdiff * d,
                    ));
                    match ut_drive(&c.mean, &c.cov, cfg.speed, d, &q, w) {
                        Some((m, p)) => {
                            c.mean = m;
                            c.cov = p;
                        }
                        None => {
                            // The documented repair: symmetrise and floor the spectrum.
                            let p = crate::unscented::repair_covariance(
                                &DMatrix::from_column_slice(3, 3, c.cov.as_slice()),
                                1e-9,
                            );
                            c.cov = Matrix3::from_column_slice(p.as_slice());
                            c.mean = drive(&c.mean, cfg.speed, d);
                        }
                    }
                }
                t += d;
                if reverse {
                    c.mode = Mode::Spin {
                        cause: Cause::Timer,
                        remaining: cfg.spin_180,
                    };
                    c.mode_since = t;
                    c.hits_at_mode = hits;
                }
            }
        }
    }
}

/// Prunes, merges to the bound, renormalises.
fn reduce(cfg: &TrackerConfig, comps: &mut Vec<Component>) {
    let total: f64 = comps.iter().map(|c| c.weight).sum();
    if !(total.is_finite() && total > 0.0) {
        let n = comps.len().max(1) as f64;
        for c in comps.iter_mut() {
            c.weight = 1.0 / n;
        }
    } else {
        for c in comps.iter_mut() {
            c.weight /= total;
        }
    }
    if comps.len() > 1 {
        let best = comps.iter().map(|c| c.weight).fold(0.0, f64::max);
        comps.retain(|c| c.weight >= cfg.weight_floor || c.weight == best);
    }
    while comps.len() > MAX_TARGET_COMPONENTS {
        let mut best: Option<(usize, usize, f64)> = None;
        for i in 0..comps.len() {
            for j in i + 1..comps.len() {
                if !same_mode(&comps[i], &comps[j]) {
                    continue;
                }
                let (a, b) = (&comps[i], &comps[j]);
                let mut d = a.mean - b.mean;
                d[2] = wrap_angle(d[2]);
                let s = a.cov + b.cov;
                let d2 = s
                    .try_inverse()
                    .map(|si| d.dot(&(si * d)))
                    .unwrap_or(f64::INFINITY);
                let cost = a.weight * b.weight / (a.weight + b.weight) * d2;
                if best.is_none_or(|x| cost < x.2) {
                    best = Some((i, j, cost));
                }
            }
        }
        match best {
            Some((i, j, _)) => {
                let b = comps.swap_remove(j);
                let a = &mut comps[i];
                merge_into(a, &b);
            }
            None => {
                // No two share a mode: drop the lightest.
                let k = (0..comps.len())
                    .min_by(|&x, &y| comps[x].weight.total_cmp(&comps[y].weight))
                    .unwrap_or(0);
                comps.swap_remove(k);
            }
        }
    }
    let total: f64 = comps.iter().map(|c| c.weight).sum();
    if total > 0.0 {
        for c in comps.iter_mut() {
            c.weight /= total;
        }
    }
}

fn same_mode(a: &Component, b: &Component) -> bool {
    match (a.mode, b.mode) {
        (Mode::Drive, Mode::Drive) => a.queued == b.queued,
        (
            Mode::Spin {
                cause: ca,
                remaining: ra,
            },
            Mode::Spin {
                cause: cb,
                remaining: rb,
            },
        ) => ca == cb && (ra - rb).abs() < 0.5 && a.queued == b.queued,
        _ => false,
    }
}

/// Moment-matched merge of `b` into `a`.
fn merge_into(a: &mut Component, b: &Component) {
    let w = a.weight + b.weight;
    let (fa, fb) = (a.weight / w, b.weight / w);
    let mut db = b.mean - a.mean;
    db[2] = wrap_angle(db[2]);
    let mean_off = db * fb;
    let da = -mean_off;
    let dbm = db - mean_off;
    let cov = (a.cov + da * da.transpose()) * fa + (b.cov + dbm * dbm.transpose()) * fb;
    a.mean += mean_off;
    a.mean[2] = wrap_angle(a.mean[2]);
    a.cov = cov;
    if let (
        Mode::Spin {
            cause,
            remaining: ra,
        },
        Mode::Spin { remaining: rb, .. },
    ) = (a.mode, b.mode)
    {
        a.mode = Mode::Spin {
            cause,
            remaining: ra * fa + rb * fb,
        };
    }
    a.mode_since = a.mode_since * fa + b.mode_since * fb;
    a.weight = w;
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::DVector;
    use rand::SeedableRng;
    use rand_distr::Distribution;

    /// A robot first seen 0.5 s into the shared reversal, spinning in place, then driving
    /// off, detected with σ 0.1 m: `(modes at birth, most tracks alive at once, final position
    /// error [m], worst heading error from 1 s after the spin on [rad])`.
    fn seen_first_in_the_reversal(birth: Option<Mode>) -> (Vec<Mode>, usize, f64, f64) {
        let cfg = TrackerConfig::mission7();
        let (spin_rate, spin_180, speed) = (cfg.spin_rate, cfg.spin_180, cfg.speed);
        let mut tr = Tracker::new(cfg, 20.5);
        tr.offset = Some((0.0, 0.01));
        tr.phase_applied = true;
        tr.forced_birth = birth;
        let fp = Footprint {
            polygons: vec![vec![[-5.0, -5.0], [25.0, -5.0], [25.0, 25.0], [-5.0, 25.0]]],
        };
        let end_heading = 1.0;
        let truth = |t: f64| {
            if t < 20.0 + spin_180 {
                let h = end_heading + spin_rate * (20.0 + spin_180 - t);
                (10.0, 10.0, h)
            } else {
                let d = speed * (t - 20.0 - spin_180);
                (
                    10.0 + d * f64::cos(end_heading),
                    10.0 + d * f64::sin(end_heading),
                    end_heading,
                )
            }
        };
        let (mut modes, mut most, mut worst) = (Vec::new(), 0, 0.0f64);
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(11);
        let noise = rand_distr::Normal::new(0.0, 0.1).unwrap();
        for k in 1..=165 {
            tr.predict(1.0 / 30.0);
            let (x, y, h) = truth(tr.time());
            if k > 1 && tr.time() > 20.0 + spin_180 + 1.0 {
                let e = &tr.estimates()[0];
                worst = worst.max(wrap_angle(e.mean[2] - h).abs());
            }
            let d = [Detection {
                class: Class::Red,
                position: [x + noise.sample(&mut rng), y + noise.sample(&mut rng)],
                covariance: [0.01, 0.0, 0.0, 0.01],
            }];
            tr.update(Frame {
                detections: &d,
                footprint: &fp,
                classes: &ALL_CLASSES,
            });
            if k == 1 {
                modes = tr.tracks()[0].components.iter().map(|c| c.mode).collect();
            }
            most = most.max(tr.tracks().len());
        }
        let (x, y, _) = truth(tr.time());
        let e = &tr.estimates()[0];
        (modes, most, (e.mean[0] - x).hypot(e.mean[1] - y), worst)
    }

    #[test]
    fn a_robot_first_seen_in_the_reversal_spin_is_born_spinning_and_followed_through_it() {
        let (modes, most, pos, head) = seen_first_in_the_reversal(None);
        assert!(
            modes.iter().all(|m| matches!(
                m,
                Mode::Spin { cause: Cause::Timer, remaining } if (remaining - 1.956).abs() < 0.04
            )),
            "{modes:?}"
        );
        assert_eq!(most, 1);
        eprintln!("born spinning: {most} tracks, {pos:.3} m, {head:.3} rad");
        assert!(pos < 0.1 && head < 0.25, "{pos} {head}");
        // Born driving at any heading instead, the same robot is lost.
        let (_, most_d, pos_d, head_d) = seen_first_in_the_reversal(Some(Mode::Drive));
        eprintln!("born driving: {most_d} tracks, {pos_d:.3} m, {head_d:.3} rad");
        assert!(most_d > 1 || pos_d > 0.3 || head_d > 0.5);
    }

    #[test]
    fn the_fixed_size_transform_matches_the_generic_ukf() {
        // The filterpy-checked generic UKF is the reference for the fixed-size drive step.
        let cfg = TrackerConfig::mission7();
        let t = Tracker::new(cfg.clone(), 0.0);
        let mean = Vector3::new(3.0, 4.0, 3.0);
        let cov = Matrix3::new(0.02, 0.004, 0.01, 0.004, 0.03, -0.006, 0.01, -0.006, 0.2);
        let q = Matrix3::from_diagonal(&Vector3::new(1e-4, 2e-4, 3e-3));
        let (m, p) = ut_drive(&mean, &cov, 0.33, 0.7, &q, (&t.wm, &t.wc, t.gamma)).unwrap();
        let mut g = Ukf::new(3, 2, MerweScaled::new(3, 0.5, 2.0, 0.0));
        g.x = DVector::from_column_slice(mean.as_slice());
        g.p = DMatrix::from_column_slice(3, 3, cov.as_slice());
        g.q = DMatrix::from_column_slice(3, 3, q.as_slice());
        g.state_angles = vec![2];
        g.predict(|s| {
            let y = drive(&Vector3::new(s[0], s[1], s[2]), 0.33, 0.7);
            DVector::from_column_slice(y.as_slice())
        })
        .unwrap();
        for i in 0..3 {
            assert!((m[i] - g.x[i]).abs() < 1e-12, "{m} vs {}", g.x);
            for j in 0..3 {
                assert!((p[(i, j)] - g.p[(i, j)]).abs() < 1e-12);
            }
        }
        // And the Kalman position update equals the UKF update for the linear measurement.
        let z = DVector::from_vec(vec![3.3, 4.1]);
        g.r = DMatrix::identity(2, 2) * 0.01;
        let prior = (g.x.clone(), g.p.clone());
        g.update(&z, |s| DVector::from_vec(vec![s[0], s[1]]))
            .unwrap();
        let mut tr = Tracker::new(cfg, 0.0);
        tr.tracks.push(Track {
            id: 0,
            class: Class::Red,
            status: Status::Confirmed,
            components: vec![Component {
                weight: 1.0,
                mean: Vector3::from_column_slice(prior.0.as_slice()),
                cov: Matrix3::from_column_slice(prior.1.as_slice()),
                mode: Mode::Drive,
                mode_since: 0.0,
                queued: false,
                contact: false,
                hits_at_mode: 0,
            }],
            obstacle: None,
            hits: 0,
            born: 0.0,
            last_seen: 0.0,
            confirmed_at: Some(0.0),
            acquired: 0.0,
            last_branch: 0.0,
            seen_at: [0.0; 2],
            missed: 0,
        });
        tr.fuse(0, [3.3, 4.1], Matrix2::identity() * 0.01);
        let c = &tr.tracks[0].components[0];
        for i in 0..3 {
            assert!((c.mean[i] - g.x[i]).abs() < 1e-12);
            for j in 0..3 {
                assert!((c.cov[(i, j)] - g.p[(i, j)]).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn merging_keeps_the_mixture_moments() {
        let mk = |w: f64, x: f64, h: f64| Component {
            weight: w,
            mean: Vector3::new(x, 1.0, h),
            cov: Matrix3::identity() * 0.01,
            mode: Mode::Drive,
            mode_since: 0.0,
            queued: false,
            contact: false,
            hits_at_mode: 0,
        };
        let comps = vec![mk(0.25, 0.0, 3.1), mk(0.75, 0.4, -3.1)];
        let (m0, p0) = position_moments(&comps);
        let mut a = comps[0].clone();
        merge_into(&mut a, &comps[1]);
        let (m1, p1) = position_moments(std::slice::from_ref(&a));
        assert!((m0 - m1).norm() < 1e-12 && (p0 - p1).norm() < 1e-12);
        // The heading is merged across ±π, not through 0.
        assert!(a.mean[2].abs() > 3.0, "{}", a.mean[2]);
    }
}
