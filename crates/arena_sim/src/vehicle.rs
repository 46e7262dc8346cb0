//! The quadrotor's actuation: four motors with a first-order thrust lag on an X frame.
//!
//! Motor order and spin directions follow PX4's quad-X: 1 front-right (CCW), 2 back-left
//! (CCW), 3 front-left (CW), 4 back-right (CW). Body frame FLU: motor positions are
//! (±L/√2, ±L/√2, 0). A rotor spinning counter-clockwise seen from above pushes the body
//! clockwise (−z in FLU) with a torque `yaw_moment_coefficient × thrust`.

pub use crate::params::VehicleParams;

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
            p.airframe.motor_min_thrust
                + u * (p.airframe.motor_max_thrust - p.airframe.motor_min_thrust)
        })
    }

    /// Advances the lag by `dt` `[s]` (exact for a constant command over the step).
    pub fn advance(&mut self, p: &VehicleParams, dt: f64) {
        let target = self.target(p);
        let a = if p.airframe.motor_time_constant > 0.0 {
            1.0 - (-dt / p.airframe.motor_time_constant).exp()
        } else {
            1.0
        };
        for (thrust, target) in self.thrust.iter_mut().zip(target) {
            *thrust += (target - *thrust) * a;
        }
    }

    /// The normalised command that gives `thrust` `[N]` once settled.
    pub fn command_for(p: &VehicleParams, thrust: f64) -> f64 {
        (thrust - p.airframe.motor_min_thrust)
            / (p.airframe.motor_max_thrust - p.airframe.motor_min_thrust)
    }
}
