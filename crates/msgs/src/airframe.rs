//! The quadrotor's airframe: the one definition the simulator's physics, its autopilot's
//! controller and the trajectory planner (`traj::Vehicle`) share, read from `vehicle.toml
//! [airframe]`. Body frame FLU, motors in PX4 quad-X order (1 front-right, 2 back-left,
//! 3 front-left, 4 back-right).

/// Mass, geometry, motors and drag of the vehicle.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(deny_unknown_fields)
)]
pub struct Airframe {
    /// Take-off mass `[kg]`.
    pub mass: f64,
    /// Centre-to-motor distance, X frame `[m]`.
    pub arm_length: f64,
    /// Principal inertia about body x, y, z (FLU) `[kg m^2]`.
    pub inertia: [f64; 3],
    /// Maximum thrust of one motor `[N]`.
    pub motor_max_thrust: f64,
    /// Thrust of one motor at command 0 while armed (idle), the least while flying `[N]`.
    pub motor_min_thrust: f64,
    /// First-order time constant of a motor's thrust `[s]` (the simulator's; the planner
    /// ignores it).
    pub motor_time_constant: f64,
    /// Yaw torque per newton of a motor's thrust `[m]`.
    pub yaw_moment_coefficient: f64,
    /// Linear drag per axis, force = −c v, world frame `[N s/m]`.
    pub linear_drag: f64,
    /// Angular drag per axis, torque = −c ω `[N m s/rad]`.
    pub angular_drag: f64,
}

impl Airframe {
    /// The shipped `assets/vehicle.toml [airframe]` values (the seed paper's 4.5 kg vehicle
    /// with 25 N motors).
    pub fn m7() -> Airframe {
        Airframe {
            mass: 4.5,
            arm_length: 0.33,
            inertia: [0.09, 0.09, 0.16],
            motor_max_thrust: 25.0,
            motor_min_thrust: 0.5,
            motor_time_constant: 0.035,
            yaw_moment_coefficient: 0.016,
            linear_drag: 0.35,
            angular_drag: 0.02,
        }
    }

    /// Motor positions in the body frame (FLU) `[m]`, PX4 quad-X order.
    pub fn motor_positions(&self) -> [[f64; 2]; 4] {
        let d = self.arm_length / std::f64::consts::SQRT_2;
        [[d, -d], [-d, d], [d, d], [-d, -d]]
    }

    /// Yaw reaction sign of each motor (+1: pushes the body counter-clockwise): motors 1 and 2
    /// spin counter-clockwise and push the body clockwise.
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
