//! The quadrotor's actuation: four motors with a first-order thrust lag on an X frame.
//!
//! Motor order and spin directions follow PX4's quad-X: 1 front-right (CCW), 2 back-left
//! (CCW), 3 front-left (CW), 4 back-right (CW). Body frame FLU: motor positions are
//! (±L/√2, ±L/√2, 0). A rotor spinning counter-clockwise seen from above pushes the body
//! clockwise (−z in FLU) with a torque `yaw_moment_coefficient × thrust`.

use crate::autopilot::AutopilotParams;
use crate::sensors::{ImuParams, RangefinderParams};

/// The vehicle's parameters: exactly `vehicle.toml` (unknown keys are rejected).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleParams {
    /// Mass `[kg]`.
    pub mass: f64,
    /// Centre-to-motor distance `[m]`.
    pub arm_length: f64,
    /// Principal inertia about body x, y, z `[kg m^2]`.
    pub inertia: [f64; 3],
    /// Maximum thrust of one motor `[N]`.
    pub motor_max_thrust: f64,
    /// Thrust of one motor at command 0 while armed `[N]`.
    pub motor_min_thrust: f64,
    /// First-order time constant of a motor's thrust `[s]`.
    pub motor_time_constant: f64,
    /// Yaw torque per newton of thrust `[m]`.
    pub yaw_moment_coefficient: f64,
    /// Linear drag per axis, force = −c v `[N s/m]`.
    pub linear_drag: f64,
    /// Angular drag per axis, torque = −c ω `[N m s/rad]`.
    pub angular_drag: f64,
    /// The autopilot's IMU (`[imu]`).
    pub imu: ImuParams,
    /// The downward rangefinder (`[rangefinder]`).
    pub rangefinder: RangefinderParams,
    /// The simulated autopilot and its controller gains (`[autopilot]`, `[autopilot.control]`).
    pub autopilot: AutopilotParams,
}

impl VehicleParams {
    /// The shipped `vehicle.toml` values.
    pub fn default_m7() -> Self {
        VehicleParams {
            mass: 4.5,
            arm_length: 0.33,
            inertia: [0.09, 0.09, 0.16],
            motor_max_thrust: 25.0,
            motor_min_thrust: 0.5,
            motor_time_constant: 0.035,
            yaw_moment_coefficient: 0.016,
            linear_drag: 0.35,
            angular_drag: 0.02,
            imu: ImuParams::default_m7(),
            rangefinder: RangefinderParams::default_m7(),
            autopilot: AutopilotParams::default_m7(),
        }
    }

    /// Motor positions in the body frame (FLU) `[m]`, PX4 quad-X order.
    pub fn motor_positions(&self) -> [[f64; 2]; 4] {
        let d = self.arm_length / std::f64::consts::SQRT_2;
        [[d, -d], [-d, d], [d, d], [-d, -d]]
    }

    /// Yaw reaction sign of each motor (+1: pushes the body counter-clockwise).
    pub const MOTOR_YAW_SIGN: [f64; 4] = [-1.0, -1.0, 1.0, 1.0];

    /// Collective thrust `[N]` and body torque (FLU) `[N m]` of four motor thrusts `[N]`.
    pub fn wrench(&self, thrust: [f64; 4]) -> (f64, [f64; 3]) {
        let p = self.motor_positions();
        let mut tau = [0.0; 3];
        for i in 0..4 {
            tau[0] += p[i][1] * thrust[i];
            tau[1] -= p[i][0] * thrust[i];
            tau[2] += Self::MOTOR_YAW_SIGN[i] * self.yaw_moment_coefficient * thrust[i];
        }
        (thrust.iter().sum(), tau)
    }
}

/// The four motors' thrust state.
#[derive(Debug, Clone, PartialEq)]
pub struct Motors {
    /// Actual thrust of each motor `[N]`.
    pub thrust: [f64; 4],
    /// Normalised commands in [0, 1] (clamped; NaN counts as 0).
    pub command: [f64; 4],
    /// Armed: commands drive the motors; disarmed: thrust decays to 0.
    pub armed: bool,
}

impl Default for Motors {
    fn default() -> Self {
        Motors {
            thrust: [0.0; 4],
            command: [0.0; 4],
            armed: false,
        }
    }
}

impl Motors {
    /// The thrust each motor tends to `[N]`.
    pub fn target(&self, p: &VehicleParams) -> [f64; 4] {
        self.command.map(|u| {
            if !self.armed {
                return 0.0;
            }
            let u = if u.is_nan() { 0.0 } else { u.clamp(0.0, 1.0) };
            p.motor_min_thrust + u * (p.motor_max_thrust - p.motor_min_thrust)
        })
    }

    /// Advances the lag by `dt` `[s]` (exact for a constant command over the step).
    pub fn advance(&mut self, p: &VehicleParams, dt: f64) {
        let target = self.target(p);
        let a = if p.motor_time_constant > 0.0 {
            1.0 - (-dt / p.motor_time_constant).exp()
        } else {
            1.0
        };
        for (thrust, target) in self.thrust.iter_mut().zip(target) {
            *thrust += (target - *thrust) * a;
        }
    }

    /// The normalised command that gives `thrust` `[N]` once settled.
    pub fn command_for(p: &VehicleParams, thrust: f64) -> f64 {
        (thrust - p.motor_min_thrust) / (p.motor_max_thrust - p.motor_min_thrust)
    }
}
