//! The vehicle's parameters as `vehicle.toml` states them: the airframe (shared with the
//! planner, [`msgs::Airframe`]), the sensors, and the simulated autopilot with its controller
//! gains. Its own module so that the physics (`vehicle`, `world`), the autopilot and its
//! controller all read it without depending on each other.

use crate::control::ControlParams;
use crate::sensors::{ImuParams, RangefinderParams};

/// The vehicle's parameters: exactly `vehicle.toml` (unknown keys are rejected).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleParams {
    /// Mass, geometry, motors and drag (`[airframe]`), shared with the planner.
    pub airframe: msgs::Airframe,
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
            airframe: msgs::Airframe::m7(),
            imu: ImuParams::default_m7(),
            rangefinder: RangefinderParams::default_m7(),
            autopilot: AutopilotParams::default_m7(),
        }
    }

    /// Motor positions in the body frame (FLU) `[m]`, PX4 quad-X order
    /// ([`msgs::Airframe::motor_positions`]).
    pub fn motor_positions(&self) -> [[f64; 2]; 4] {
        self.airframe.motor_positions()
    }

    /// Yaw reaction sign of each motor ([`msgs::Airframe::MOTOR_YAW_SIGN`]).
    pub const MOTOR_YAW_SIGN: [f64; 4] = msgs::Airframe::MOTOR_YAW_SIGN;

    /// Collective thrust `[N]` and body torque (FLU) `[N m]` of four motor thrusts `[N]`
    /// ([`msgs::Airframe::wrench`]).
    pub fn wrench(&self, thrust: [f64; 4]) -> (f64, [f64; 3]) {
        self.airframe.wrench(thrust)
    }
}

/// The autopilot's parameters (`[autopilot]` in `vehicle.toml`).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AutopilotParams {
    /// MAVLink system id of the vehicle `[-]`.
    pub system_id: u8,
    /// Time after boot until the state estimate is valid (EKF2 initialisation) `[s]`.
    pub estimator_init: f64,
    /// Setpoint timeout of OFFBOARD (PX4 `COM_OF_LOSS_T`) `[s]`.
    pub offboard_loss_timeout: f64,
    /// Time in the failsafe hold after an offboard loss before landing `[s]`.
    pub offboard_loss_land_delay: f64,
    /// Distance outside the field that triggers the geofence (land) `[m]`.
    pub geofence_margin: f64,
    /// Take-off altitude above the home position (PX4 `MIS_TAKEOFF_ALT`) `[m]`.
    pub takeoff_altitude: f64,
    /// Descent speed in LAND (PX4 `MPC_LAND_SPEED`) `[m/s]`.
    pub land_speed: f64,
    /// Largest tilt at which arming is allowed `[deg]`.
    pub max_arm_tilt_deg: f64,
    /// Disarm this long after landing (PX4 `COM_DISARM_LAND`) `[s]`.
    pub disarm_after_land: f64,
    /// Disarm this long after arming if the vehicle did not take off (`COM_DISARM_PRFLT`) `[s]`.
    pub disarm_preflight: f64,
    /// Battery cells in series `[-]`.
    pub battery_cells: u32,
    /// Battery capacity `[A h]`.
    pub battery_capacity: f64,
    /// Battery current per newton of total thrust `[A/N]`.
    pub battery_current_per_newton: f64,
    /// The cascaded controller.
    pub control: ControlParams,
}

impl AutopilotParams {
    /// The shipped `vehicle.toml` values.
    pub fn default_m7() -> Self {
        AutopilotParams {
            system_id: 1,
            estimator_init: 1.0,
            offboard_loss_timeout: 0.5,
            offboard_loss_land_delay: 3.0,
            geofence_margin: 1.0,
            takeoff_altitude: 2.5,
            land_speed: 0.7,
            max_arm_tilt_deg: 20.0,
            disarm_after_land: 2.0,
            disarm_preflight: 10.0,
            battery_cells: 6,
            battery_capacity: 10.0,
            battery_current_per_newton: 0.6,
            control: ControlParams::default_m7(),
        }
    }
}
