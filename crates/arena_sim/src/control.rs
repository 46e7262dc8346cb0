//! The simulated autopilot's multicopter controller, in PX4's cascaded structure:
//! position P → velocity PID → acceleration / thrust vector → attitude P (quaternion error)
//! → body-rate PID → mixer for the X quad with motor saturation.
//!
//! Everything here is in m7's frames (world ENU, body FLU), SI units, `f64`. PX4's own
//! controllers run in NED/FRD; the structure and the gains' meaning are the same, only the
//! signs of the frame axes differ (the MAVLink face of the autopilot converts at its boundary).

use msgs::Airframe;

/// Gravity `[m/s^2]`: the physics' own ([`msgs::GRAVITY`]), so the hover
/// feed-forward balances the weight the simulator applies (it was 9.80665 against 9.81).
pub const G: f64 = msgs::GRAVITY;

/// Controller gains and limits (`[autopilot]` in `vehicle.toml`). PX4 parameter names in the
/// docs are the closest equivalents.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControlParams {
    /// Position P gain, horizontal and vertical (`MPC_XY_P`, `MPC_Z_P`) `[1/s]`.
    pub position_p: [f64; 2],
    /// Velocity P gain, horizontal and vertical (`MPC_XY_VEL_P_ACC`, `MPC_Z_VEL_P_ACC`) `[1/s]`.
    pub velocity_p: [f64; 2],
    /// Velocity I gain, horizontal and vertical (`MPC_*_VEL_I_ACC`) `[1/s^2]`.
    pub velocity_i: [f64; 2],
    /// Velocity D gain, horizontal and vertical (`MPC_*_VEL_D_ACC`) `[-]`.
    pub velocity_d: [f64; 2],
    /// Maximum horizontal speed (`MPC_XY_VEL_MAX`) `[m/s]`.
    pub max_speed_xy: f64,
    /// Maximum climb rate (`MPC_Z_VEL_MAX_UP`) `[m/s]`.
    pub max_speed_up: f64,
    /// Maximum descent rate (`MPC_Z_VEL_MAX_DN`) `[m/s]`.
    pub max_speed_down: f64,
    /// Maximum horizontal acceleration demand (`MPC_ACC_HOR_MAX`) `[m/s^2]`.
    pub max_accel_xy: f64,
    /// Maximum tilt of the thrust vector (`MPC_TILTMAX_AIR`) `[deg]`.
    pub max_tilt_deg: f64,
    /// Attitude P gain roll, pitch, yaw (`MC_ROLL_P`, `MC_PITCH_P`, `MC_YAW_P`) `[1/s]`.
    pub attitude_p: [f64; 3],
    /// Maximum body rate roll/pitch and yaw (`MC_ROLLRATE_MAX`, `MC_YAWRATE_MAX`) `[deg/s]`.
    pub max_rate_deg: [f64; 2],
    /// Rate P gain roll, pitch, yaw, as angular acceleration per rate error `[1/s]`.
    pub rate_p: [f64; 3],
    /// Rate I gain `[1/s^2]`.
    pub rate_i: [f64; 3],
    /// Rate D gain `[-]`.
    pub rate_d: [f64; 3],
    /// Limit of each rate integrator, as angular acceleration `[rad/s^2]`.
    pub rate_i_limit: f64,
}

impl ControlParams {
    /// The shipped `vehicle.toml` values.
    pub fn default_m7() -> Self {
        ControlParams {
            position_p: [1.5, 1.5],
            velocity_p: [3.0, 4.0],
            velocity_i: [0.4, 2.0],
            velocity_d: [0.05, 0.0],
            max_speed_xy: 5.0,
            max_speed_up: 3.0,
            max_speed_down: 1.5,
            max_accel_xy: 5.0,
            max_tilt_deg: 35.0,
            attitude_p: [6.5, 6.5, 2.8],
            max_rate_deg: [220.0, 200.0],
            rate_p: [18.0, 18.0, 8.0],
            rate_i: [10.0, 10.0, 4.0],
            rate_d: [0.15, 0.15, 0.0],
            rate_i_limit: 5.0,
        }
    }
}

/// What the controller is asked to follow this step, world ENU. Per axis: a position makes
/// it a position loop (velocity and acceleration are feed-forward), else a velocity makes it
/// a velocity loop, else an acceleration is used directly. `None` everywhere = hold.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Target {
    /// Position `[m]`, per axis optional.
    pub position: [Option<f64>; 3],
    /// Velocity `[m/s]`, per axis optional.
    pub velocity: [Option<f64>; 3],
    /// Acceleration `[m/s^2]`, per axis optional.
    pub acceleration: [Option<f64>; 3],
    /// Yaw, ENU (0 = east, counter-clockwise) `[rad]`.
    pub yaw: f64,
    /// Yaw rate feed-forward `[rad/s]`.
    pub yaw_rate: f64,
}

/// The vehicle state the controller closes its loops on.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct State {
    /// Position, world ENU `[m]`.
    pub position: [f64; 3],
    /// Velocity, world ENU `[m/s]`.
    pub velocity: [f64; 3],
    /// Attitude, body FLU → world ENU, `[x, y, z, w]`.
    pub orientation: [f64; 4],
    /// Body rates, body FLU (the gyroscope) `[rad/s]`.
    pub rates: [f64; 3],
}

/// One step's output, with the intermediate setpoints for logs and tests.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Output {
    /// Normalised motor commands in [0, 1], PX4 quad-X order.
    pub commands: [f64; 4],
    /// Motor thrusts the mixer asked for `[N]`.
    pub thrust: [f64; 4],
    /// Velocity setpoint, world ENU `[m/s]`.
    pub velocity_sp: [f64; 3],
    /// Acceleration setpoint, world ENU `[m/s^2]`.
    pub acceleration_sp: [f64; 3],
    /// Collective thrust demand `[N]`.
    pub collective: f64,
    /// Body-rate setpoint, FLU `[rad/s]`.
    pub rates_sp: [f64; 3],
    /// True when the mixer had to clip (the demand exceeded what the motors can give).
    pub saturated: bool,
}

/// The cascaded controller with its integrator state.
#[derive(Debug, Clone)]
pub struct Controller {
    p: ControlParams,
    v: Airframe,
    vel_int: [f64; 3],
    rate_int: [f64; 3],
    prev_vel_err: Option<[f64; 3]>,
    prev_rates: Option<[f64; 3]>,
}

fn clamp(x: f64, lo: f64, hi: f64) -> f64 {
    x.max(lo).min(hi)
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn norm(a: [f64; 3]) -> f64 {
    dot(a, a).sqrt()
}

fn scale(a: [f64; 3], k: f64) -> [f64; 3] {
    [a[0] * k, a[1] * k, a[2] * k]
}

/// Hamilton product of `[x, y, z, w]` quaternions.
pub fn qmul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    let [ax, ay, az, aw] = a;
    let [bx, by, bz, bw] = b;
    [
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ]
}

/// Conjugate (inverse of a unit quaternion).
pub fn qconj(q: [f64; 4]) -> [f64; 4] {
    [-q[0], -q[1], -q[2], q[3]]
}

/// Rotates `v` by the unit quaternion `q`.
pub fn qrot(q: [f64; 4], v: [f64; 3]) -> [f64; 3] {
    let u = [q[0], q[1], q[2]];
    let t = scale(cross(u, v), 2.0);
    let c = cross(u, t);
    [
        v[0] + q[3] * t[0] + c[0],
        v[1] + q[3] * t[1] + c[1],
        v[2] + q[3] * t[2] + c[2],
    ]
}

/// Yaw (ENU, about world z) of an attitude `[rad]`.
pub fn yaw_of(q: [f64; 4]) -> f64 {
    let [x, y, z, w] = q;
    (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
}

/// `a` wrapped to (−π, π] `[rad]`.
pub fn wrap_pi(a: f64) -> f64 {
    let t = (a + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI);
    if t == 0.0 {
        std::f64::consts::PI
    } else {
        t - std::f64::consts::PI
    }
}

/// Tilt of the body z axis from the world vertical `[rad]`.
pub fn tilt_of(q: [f64; 4]) -> f64 {
    clamp(qrot(q, [0.0, 0.0, 1.0])[2], -1.0, 1.0).acos()
}

/// Quaternion of the rotation matrix with columns `x`, `y`, `z` (Shepperd's method).
fn quat_from_axes(x: [f64; 3], y: [f64; 3], z: [f64; 3]) -> [f64; 4] {
    let (m00, m11, m22) = (x[0], y[1], z[2]);
    let tr = m00 + m11 + m22;
    let q = if tr > 0.0 {
        let s = (tr + 1.0).sqrt() * 2.0;
        [
            (y[2] - z[1]) / s,
            (z[0] - x[2]) / s,
            (x[1] - y[0]) / s,
            0.25 * s,
        ]
    } else if m00 > m11 && m00 > m22 {
        let s = (1.0 + m00 - m11 - m22).sqrt() * 2.0;
        [
            0.25 * s,
            (y[0] + x[1]) / s,
            (z[0] + x[2]) / s,
            (y[2] - z[1]) / s,
        ]
    } else if m11 > m22 {
        let s = (1.0 + m11 - m00 - m22).sqrt() * 2.0;
        [
            (y[0] + x[1]) / s,
            0.25 * s,
            (z[1] + y[2]) / s,
            (z[0] - x[2]) / s,
        ]
    } else {
        let s = (1.0 + m22 - m00 - m11).sqrt() * 2.0;
        [
            (z[0] + x[2]) / s,
            (z[1] + y[2]) / s,
            0.25 * s,
            (x[1] - y[0]) / s,
        ]
    };
    let n = (q.iter().map(|c| c * c).sum::<f64>()).sqrt();
    q.map(|c| c / n)
}

impl Controller {
    /// A controller for `vehicle` with gains `params`, integrators at zero.
    pub fn new(params: ControlParams, vehicle: &Airframe) -> Controller {
        Controller {
            p: params,
            v: vehicle.clone(),
            vel_int: [0.0; 3],
            rate_int: [0.0; 3],
            prev_vel_err: None,
            prev_rates: None,
        }
    }

    /// The gains.
    pub fn params(&self) -> &ControlParams {
        &self.p
    }

    /// Clears the integrators and derivative memory (on the ground, at arming).
    pub fn reset(&mut self) {
        self.vel_int = [0.0; 3];
        self.rate_int = [0.0; 3];
        self.prev_vel_err = None;
        self.prev_rates = None;
    }

    /// Every motor at its idle command (armed on the ground).
    pub fn idle(&mut self) -> Output {
        self.reset();
        Output {
            thrust: [self.v.motor_min_thrust; 4],
            ..Default::default()
        }
    }

    /// One control step of `dt` `[s]`.
    pub fn step(&mut self, target: &Target, s: &State, dt: f64) -> Output {
        let p = &self.p;
        let m = self.v.mass;
        // Position P → velocity setpoint (plus feed-forward), limited.
        let mut vsp = [0.0; 3];
        #[allow(clippy::needless_range_loop)] // i picks the axis in four arrays
        for i in 0..3 {
            let kp = if i < 2 {
                p.position_p[0]
            } else {
                p.position_p[1]
            };
            vsp[i] = match (target.position[i], target.velocity[i]) {
                (Some(x), ff) => kp * (x - s.position[i]) + ff.unwrap_or(0.0),
                (None, Some(v)) => v,
                (None, None) => {
                    if target.acceleration[i].is_some() {
                        s.velocity[i]
                    } else {
                        0.0
                    }
                }
            };
        }
        let hs = (vsp[0] * vsp[0] + vsp[1] * vsp[1]).sqrt();
        if hs > p.max_speed_xy {
            vsp[0] *= p.max_speed_xy / hs;
            vsp[1] *= p.max_speed_xy / hs;
        }
        vsp[2] = clamp(vsp[2], -p.max_speed_down, p.max_speed_up);
        // Velocity PID → acceleration setpoint.
        let err = [
            vsp[0] - s.velocity[0],
            vsp[1] - s.velocity[1],
            vsp[2] - s.velocity[2],
        ];
        let derr = match self.prev_vel_err {
            Some(prev) if dt > 0.0 => [
                (err[0] - prev[0]) / dt,
                (err[1] - prev[1]) / dt,
                (err[2] - prev[2]) / dt,
            ],
            _ => [0.0; 3],
        };
        self.prev_vel_err = Some(err);
        let mut asp = [0.0; 3];
        for i in 0..3 {
            let k = if i < 2 { 0 } else { 1 };
            let direct = target.position[i].is_none()
                && target.velocity[i].is_none()
                && target.acceleration[i].is_some();
            if direct {
                asp[i] = target.acceleration[i].unwrap_or(0.0);
                continue;
            }
            asp[i] = p.velocity_p[k] * err[i]
                + p.velocity_i[k] * self.vel_int[i]
                + p.velocity_d[k] * derr[i]
                + target.acceleration[i].unwrap_or(0.0);
        }
        let ha = (asp[0] * asp[0] + asp[1] * asp[1]).sqrt();
        if ha > p.max_accel_xy {
            asp[0] *= p.max_accel_xy / ha;
            asp[1] *= p.max_accel_xy / ha;
        }
        // Thrust vector with tilt limit; the collective is its projection on the body z axis.
        let mut f = [m * asp[0], m * asp[1], m * (asp[2] + G)];
        f[2] = f[2].max(0.1 * m * G);
        let max_h = f[2] * p.max_tilt_deg.to_radians().tan();
        let fh = (f[0] * f[0] + f[1] * f[1]).sqrt();
        let tilt_limited = fh > max_h;
        if tilt_limited {
            f[0] *= max_h / fh;
            f[1] *= max_h / fh;
        }
        let fmax_total = 4.0 * self.v.motor_max_thrust;
        let zb = qrot(s.orientation, [0.0, 0.0, 1.0]);
        let collective = clamp(dot(f, zb), 0.0, fmax_total);
        // Integrate the velocity error unless the output is limited in that direction.
        for (i, (int, e)) in self.vel_int.iter_mut().zip(err).enumerate() {
            let limited = if i < 2 {
                tilt_limited
            } else {
                collective >= fmax_total
            };
            if !limited {
                *int = clamp(*int + e * dt, -5.0, 5.0);
            }
        }
        // Desired attitude: body z along the thrust vector, heading from the yaw setpoint.
        let zd = scale(f, 1.0 / norm(f));
        let xc = [target.yaw.cos(), target.yaw.sin(), 0.0];
        let mut yd = cross(zd, xc);
        let ny = norm(yd);
        yd = if ny > 1e-6 {
            scale(yd, 1.0 / ny)
        } else {
            [0.0, 1.0, 0.0]
        };
        let xd = cross(yd, zd);
        let qd = quat_from_axes(xd, yd, zd);
        // Attitude P on the quaternion error (body frame).
        let mut qe = qmul(qconj(s.orientation), qd);
        if qe[3] < 0.0 {
            qe = qe.map(|c| -c);
        }
        let max_rp = p.max_rate_deg[0].to_radians();
        let max_y = p.max_rate_deg[1].to_radians();
        let yaw_ff = qrot(qconj(s.orientation), [0.0, 0.0, target.yaw_rate]);
        let mut wsp = [
            clamp(2.0 * p.attitude_p[0] * qe[0] + yaw_ff[0], -max_rp, max_rp),
            clamp(2.0 * p.attitude_p[1] * qe[1] + yaw_ff[1], -max_rp, max_rp),
            clamp(2.0 * p.attitude_p[2] * qe[2] + yaw_ff[2], -max_y, max_y),
        ];
        for w in &mut wsp {
            if !w.is_finite() {
                *w = 0.0;
            }
        }
        // Body-rate PID → angular acceleration → torque.
        let dw = match self.prev_rates {
            Some(prev) if dt > 0.0 => [
                (s.rates[0] - prev[0]) / dt,
                (s.rates[1] - prev[1]) / dt,
                (s.rates[2] - prev[2]) / dt,
            ],
            _ => [0.0; 3],
        };
        self.prev_rates = Some(s.rates);
        let mut tau = [0.0; 3];
        for i in 0..3 {
            let e = wsp[i] - s.rates[i];
            let alpha = p.rate_p[i] * e + self.rate_int[i] - p.rate_d[i] * dw[i];
            tau[i] = self.v.inertia[i] * alpha;
            self.rate_int[i] = clamp(
                self.rate_int[i] + p.rate_i[i] * e * dt,
                -p.rate_i_limit,
                p.rate_i_limit,
            );
        }
        let (thrust, saturated) = self.mix(collective, tau);
        let span = self.v.motor_max_thrust - self.v.motor_min_thrust;
        Output {
            commands: thrust.map(|t| clamp((t - self.v.motor_min_thrust) / span, 0.0, 1.0)),
            thrust,
            velocity_sp: vsp,
            acceleration_sp: asp,
            collective,
            rates_sp: wsp,
            saturated,
        }
    }

    /// The X-quad mixer: motor thrusts `[N]` for a collective `[N]` and body torque (FLU)
    /// `[N m]`, within [min, max] thrust. Roll and pitch come first (the collective moves to
    /// make room, as PX4's airmode-less mixer does); yaw gets what is left.
    pub fn mix(&self, collective: f64, tau: [f64; 3]) -> ([f64; 4], bool) {
        let v = &self.v;
        let d = v.arm_length / std::f64::consts::SQRT_2;
        let k = v.yaw_moment_coefficient;
        let pos = v.motor_positions();
        let (lo, hi) = (v.motor_min_thrust, v.motor_max_thrust);
        let mut rp = [0.0; 4];
        let mut yaw = [0.0; 4];
        for i in 0..4 {
            // Inverse of `Airframe::wrench` for the symmetric X frame.
            rp[i] = (pos[i][1].signum() * tau[0] - pos[i][0].signum() * tau[1]) / (4.0 * d);
            yaw[i] = Airframe::MOTOR_YAW_SIGN[i] * tau[2] / (4.0 * k);
        }
        let mut saturated = false;
        // Roll/pitch spread larger than the motors' range: scale it down.
        let (rmin, rmax) = rp
            .iter()
            .fold((f64::MAX, f64::MIN), |(a, b), &x| (a.min(x), b.max(x)));
        if rmax - rmin > hi - lo {
            let s = (hi - lo) / (rmax - rmin);
            rp = rp.map(|x| x * s);
            saturated = true;
        }
        let mut base = collective / 4.0;
        let (rmin, rmax) = rp
            .iter()
            .fold((f64::MAX, f64::MIN), |(a, b), &x| (a.min(x), b.max(x)));
        if base + rmax > hi {
            base = hi - rmax;
            saturated = true;
        }
        if base + rmin < lo {
            base = lo - rmin;
            saturated = true;
        }
        let mut f = [0.0; 4];
        for i in 0..4 {
            f[i] = base + rp[i];
        }
        // Yaw: the largest fraction of the demand that keeps every motor within range.
        let mut frac: f64 = 1.0;
        for i in 0..4 {
            let y = yaw[i];
            if y > 0.0 && f[i] + y > hi {
                frac = frac.min(((hi - f[i]) / y).max(0.0));
            } else if y < 0.0 && f[i] + y < lo {
                frac = frac.min(((lo - f[i]) / y).max(0.0));
            }
        }
        if frac < 1.0 {
            saturated = true;
        }
        for i in 0..4 {
            f[i] = clamp(f[i] + frac * yaw[i], lo, hi);
        }
        (f, saturated)
    }
}
