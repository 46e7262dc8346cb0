//! The ground robots' firmware, at the wheel level: what the IARC Mission 7 target and
//! obstacle robots do with their two wheels, given time since the start signal and their
//! switches. Numbers from `../shared/design.md` ("The arena"); every one is a constant here.
//!
//! Choices where the rules are silent (documented, tested):
//! - A target's 20 s reversal that falls due while it is spinning (after a bump or a touch)
//!   is queued and starts the moment that spin ends; its timer keeps its own phase.
//! - A 5 s noise event at a multiple of 20 s is replaced by the reversal; one that falls due
//!   while spinning is skipped. A spin (touch, bump, reversal) ends a running noise segment.
//! - While spinning, the front bumper and the top switch are ignored.
//! - The controller runs at the simulator's tick: a segment ends at the first step at or after
//!   its end time, so at 200 Hz a 180° spin lasts 2460 ms instead of 2456 ms (180.3°).

use rand::RngExt;
use rand_distr::{Distribution, Normal};

/// Distance between the two drive wheels `[m]`.
pub const WHEEL_BASE: f64 = 0.258;
/// Cruise speed of both wheels `[m/s]`.
pub const CRUISE_SPEED: f64 = 0.330;
/// Wheel speed magnitude while spinning in place `[m/s]`.
pub const SPIN_WHEEL_SPEED: f64 = 0.165;
/// Duration of a 180° spin `[ns]` (2456 ms at ±165 mm/s on a 0.258 m wheel base).
pub const SPIN_180_NS: u64 = 2_456_000_000;
/// Duration of a 45° spin (a quarter of the 180°) `[ns]`.
pub const SPIN_45_NS: u64 = SPIN_180_NS / 4;
/// Period of the wheel-speed noise `[ns]`.
pub const NOISE_PERIOD_NS: u64 = 5_000_000_000;
/// Duration of one noise segment `[ns]`.
pub const NOISE_DURATION_NS: u64 = 850_000_000;
/// Smallest noise offset `[mm/s]` (inclusive).
pub const NOISE_MIN_MM_S: i32 = -32;
/// Largest noise offset `[mm/s]` (inclusive).
pub const NOISE_MAX_MM_S: i32 = 31;
/// Period of the 180° reversal `[ns]`.
pub const REVERSAL_PERIOD_NS: u64 = 20_000_000_000;
/// `paper` profile: standard deviation of the heading noise every 5 s `[rad]` (20°).
pub const PAPER_HEADING_SIGMA: f64 = 20.0 * std::f64::consts::PI / 180.0;
/// `paper` profile: how long an obstacle pauses after a front hit `[ns]`.
pub const PAPER_OBSTACLE_PAUSE_NS: u64 = 2_000_000_000;
/// Tangential speed of an obstacle on its circle `[m/s]`.
pub const OBSTACLE_SPEED: f64 = 0.33;

/// Which rule set the robots follow (`arena.profile`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Profile {
    /// The competition firmware (the default).
    Firmware,
    /// The seed paper's description: Gaussian heading noise, 2 s obstacle pause.
    Paper,
}

impl Profile {
    /// `firmware` / `paper`.
    pub fn parse(s: &str) -> Option<Profile> {
        match s {
            "firmware" => Some(Profile::Firmware),
            "paper" => Some(Profile::Paper),
            _ => None,
        }
    }
}

/// Wheel speeds to hold until the next step `[m/s]`, positive forward.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct WheelSpeeds {
    /// Left wheel `[m/s]`.
    pub left: f64,
    /// Right wheel `[m/s]`.
    pub right: f64,
}

impl WheelSpeeds {
    /// Forward speed of the robot's centre `[m/s]`.
    pub fn forward(&self) -> f64 {
        0.5 * (self.left + self.right)
    }
    /// Yaw rate, counter-clockwise positive (ENU) `[rad/s]`.
    pub fn yaw_rate(&self) -> f64 {
        (self.right - self.left) / WHEEL_BASE
    }
}

/// Why a target spins.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SpinCause {
    /// The 20 s reversal (180°).
    Timer,
    /// The front bumper (180°).
    Bump,
    /// The top switch (45°).
    Touch,
    /// `paper` profile: the 5 s heading noise, by the drawn angle.
    HeadingNoise,
}

/// A target's firmware state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TargetMode {
    /// Before the start signal.
    Waiting,
    /// Driving straight.
    Driving,
    /// Driving with the wheel-speed offset `[mm/s]` (right v − o, left v + o) until `until_ns`.
    Noise {
        /// Offset `[mm/s]`.
        offset_mm_s: i32,
        /// End of the segment `[ns]`.
        until_ns: u64,
    },
    /// Spinning in place until `until_ns`; `clockwise` is the direction.
    Spin {
        /// Why.
        cause: SpinCause,
        /// End of the spin `[ns]`.
        until_ns: u64,
        /// Direction (all firmware spins are clockwise; paper heading noise may be either).
        clockwise: bool,
    },
}

impl TargetMode {
    /// The `msgs::robot_mode` code of this mode.
    pub fn code(&self) -> u32 {
        use msgs::robot_mode::*;
        match self {
            TargetMode::Waiting => STOPPED,
            TargetMode::Driving => DRIVING,
            TargetMode::Noise { .. } => NOISE,
            TargetMode::Spin {
                cause: SpinCause::Timer,
                ..
            } => SPIN_TIMER,
            TargetMode::Spin {
                cause: SpinCause::Bump,
                ..
            } => SPIN_BUMP,
            TargetMode::Spin {
                cause: SpinCause::Touch,
                ..
            } => SPIN_TOUCH,
            TargetMode::Spin {
                cause: SpinCause::HeadingNoise,
                ..
            } => NOISE,
        }
    }
    /// Whether the robot is spinning (switches are ignored).
    pub fn is_spinning(&self) -> bool {
        matches!(self, TargetMode::Spin { .. })
    }
}

/// The switches a robot read since its last step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Switches {
    /// A contact on the front half of the bumper.
    pub front_bump: bool,
    /// The top plate's switch (the drone touched it).
    pub top_touch: bool,
}

/// One target robot's controller.
#[derive(Debug, Clone)]
pub struct TargetFirmware {
    profile: Profile,
    mode: TargetMode,
    mode_since_ns: u64,
    /// Index of the next 5 s event (1 = at 5 s).
    next_noise: u64,
    /// Index of the next 20 s event (1 = at 20 s).
    next_reversal: u64,
    reversal_pending: bool,
}

fn spin_duration_ns(angle: f64) -> u64 {
    // Spin rate with ±165 mm/s wheels: 2 · 0.165 / 0.258 rad/s.
    let rate = 2.0 * SPIN_WHEEL_SPEED / WHEEL_BASE;
    (angle.abs() / rate * 1e9).round() as u64
}

impl TargetFirmware {
    /// A target waiting for the start signal.
    pub fn new(profile: Profile) -> Self {
        TargetFirmware {
            profile,
            mode: TargetMode::Waiting,
            mode_since_ns: 0,
            next_noise: 1,
            next_reversal: 1,
            reversal_pending: false,
        }
    }

    /// The current mode.
    pub fn mode(&self) -> TargetMode {
        self.mode
    }

    /// Time spent in the current mode at `t_ns` `[ns]`.
    pub fn time_in_mode_ns(&self, t_ns: u64) -> u64 {
        t_ns.saturating_sub(self.mode_since_ns)
    }

    /// Phase of the 20 s timer at `t_ns` `[ns]`, in [0, 20 s).
    pub fn timer_phase_ns(&self, t_ns: u64) -> u64 {
        t_ns % REVERSAL_PERIOD_NS
    }

    fn set(&mut self, mode: TargetMode, t_ns: u64) {
        self.mode = mode;
        self.mode_since_ns = t_ns;
    }

    fn spin(&mut self, cause: SpinCause, t_ns: u64, duration_ns: u64, clockwise: bool) {
        self.set(
            TargetMode::Spin {
                cause,
                until_ns: t_ns + duration_ns,
                clockwise,
            },
            t_ns,
        );
    }

    /// Advances the controller to `t_ns` after the start signal, with the switches read since
    /// the last step; returns the wheel speeds to hold until the next step. Timed events take
    /// effect at the first step at or after their time.
    pub fn step<R: rand::Rng + ?Sized>(
        &mut self,
        t_ns: u64,
        switches: Switches,
        rng: &mut R,
    ) -> WheelSpeeds {
        if self.mode == TargetMode::Waiting {
            self.set(TargetMode::Driving, t_ns);
        }
        // Finished segments end first (so a due reversal can start right away).
        match self.mode {
            TargetMode::Noise { until_ns, .. } if t_ns >= until_ns => {
                self.set(TargetMode::Driving, until_ns)
            }
            TargetMode::Spin { until_ns, .. } if t_ns >= until_ns => {
                self.set(TargetMode::Driving, until_ns)
            }
            _ => {}
        }
        // The 20 s timer: never reset, queued while spinning.
        while self.next_reversal * REVERSAL_PERIOD_NS <= t_ns {
            self.next_reversal += 1;
            self.reversal_pending = true;
        }
        // The 5 s timer: replaced by the reversal at multiples of 20 s, skipped while spinning.
        let mut noise_due = false;
        while self.next_noise * NOISE_PERIOD_NS <= t_ns {
            let at = self.next_noise * NOISE_PERIOD_NS;
            self.next_noise += 1;
            noise_due = !at.is_multiple_of(REVERSAL_PERIOD_NS);
        }
        if !self.mode.is_spinning() {
            if self.reversal_pending {
                self.reversal_pending = false;
                self.spin(SpinCause::Timer, t_ns, SPIN_180_NS, true);
            } else if switches.top_touch {
                self.spin(SpinCause::Touch, t_ns, SPIN_45_NS, true);
            } else if switches.front_bump {
                self.spin(SpinCause::Bump, t_ns, SPIN_180_NS, true);
            } else if noise_due {
                match self.profile {
                    Profile::Firmware => {
                        let offset_mm_s = rng.random_range(NOISE_MIN_MM_S..=NOISE_MAX_MM_S);
                        self.set(
                            TargetMode::Noise {
                                offset_mm_s,
                                until_ns: t_ns + NOISE_DURATION_NS,
                            },
                            t_ns,
                        );
                    }
                    Profile::Paper => {
                        let angle = Normal::new(0.0, PAPER_HEADING_SIGMA)
                            .map(|n| n.sample(rng))
                            .unwrap_or(0.0);
                        self.spin(
                            SpinCause::HeadingNoise,
                            t_ns,
                            spin_duration_ns(angle),
                            angle < 0.0,
                        );
                    }
                }
            }
        }
        self.wheels()
    }

    /// The wheel speeds of the current mode.
    pub fn wheels(&self) -> WheelSpeeds {
        match self.mode {
            TargetMode::Waiting => WheelSpeeds::default(),
            TargetMode::Driving => WheelSpeeds {
                left: CRUISE_SPEED,
                right: CRUISE_SPEED,
            },
            TargetMode::Noise { offset_mm_s, .. } => {
                let o = offset_mm_s as f64 * 1e-3;
                WheelSpeeds {
                    left: CRUISE_SPEED + o,
                    right: CRUISE_SPEED - o,
                }
            }
            TargetMode::Spin { clockwise, .. } => {
                let s = if clockwise { 1.0 } else { -1.0 };
                WheelSpeeds {
                    left: s * SPIN_WHEEL_SPEED,
                    right: -s * SPIN_WHEEL_SPEED,
                }
            }
        }
    }
}

/// An obstacle robot's controller: clockwise along its circle, stopped while blocked.
#[derive(Debug, Clone)]
pub struct ObstacleFirmware {
    profile: Profile,
    circle_radius: f64,
    paused_until_ns: u64,
    blocked: bool,
}

impl ObstacleFirmware {
    /// An obstacle driving a circle of `circle_radius` `[m]`.
    pub fn new(profile: Profile, circle_radius: f64) -> Self {
        ObstacleFirmware {
            profile,
            circle_radius,
            paused_until_ns: 0,
            blocked: false,
        }
    }

    /// Whether it is stopped (bumper pressed, or pausing in the `paper` profile).
    pub fn is_stopped(&self) -> bool {
        self.blocked
    }

    /// Advances to `t_ns`; returns the wheel speeds until the next step.
    pub fn step(&mut self, t_ns: u64, front_bump: bool) -> WheelSpeeds {
        self.blocked = match self.profile {
            Profile::Firmware => front_bump,
            Profile::Paper => {
                if front_bump && t_ns >= self.paused_until_ns {
                    self.paused_until_ns = t_ns + PAPER_OBSTACLE_PAUSE_NS;
                }
                t_ns < self.paused_until_ns
            }
        };
        if self.blocked {
            return WheelSpeeds::default();
        }
        // Clockwise: yaw rate −v/R; v_r = v + ω b/2, v_l = v − ω b/2.
        let omega = -OBSTACLE_SPEED / self.circle_radius;
        WheelSpeeds {
            left: OBSTACLE_SPEED - omega * WHEEL_BASE / 2.0,
            right: OBSTACLE_SPEED + omega * WHEEL_BASE / 2.0,
        }
    }
}

/// A planar pose, world ENU: position `[m]` and heading (0 = east, CCW positive) `[rad]`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Pose2 {
    /// x `[m]`.
    pub x: f64,
    /// y `[m]`.
    pub y: f64,
    /// Heading `[rad]`.
    pub heading: f64,
}

/// Moves `pose` for `dt` `[s]` with constant wheel speeds, exactly (an arc, or a straight line
/// when the wheels are equal). The unobstructed motion of a differential drive.
pub fn drive(pose: Pose2, w: WheelSpeeds, dt: f64) -> Pose2 {
    drive_with(pose, pose.heading.sin_cos(), w, dt).0
}

/// [`drive`] given `(sin, cos)` of the pose's heading, returning those of the new heading too:
/// a robot driving straight needs no trigonometry.
pub fn drive_with(
    pose: Pose2,
    (s0, c0): (f64, f64),
    w: WheelSpeeds,
    dt: f64,
) -> (Pose2, (f64, f64)) {
    let v = w.forward();
    let omega = w.yaw_rate();
    if omega.abs() < 1e-12 {
        let p = Pose2 {
            x: pose.x + v * dt * c0,
            y: pose.y + v * dt * s0,
            heading: pose.heading,
        };
        return (p, (s0, c0));
    }
    let h1 = pose.heading + omega * dt;
    let (s1, c1) = h1.sin_cos();
    let r = v / omega;
    let p = Pose2 {
        x: pose.x + r * (s1 - s0),
        y: pose.y - r * (c1 - c0),
        heading: h1,
    };
    (p, (s1, c1))
}
