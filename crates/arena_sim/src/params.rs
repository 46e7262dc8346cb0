//! The vehicle's parameters as `vehicle.toml` states them: the airframe (shared with the
//! planner, [`msgs::Airframe`]), the sensors, and the simulated autopilot with its controller
//! gains. Its own module so that the physics (`vehicle`, `world`), the autopilot and its
//! controller all read it without depending on each other.

use crate::control::ControlParams;
use crate::estimator::{EkfParams, EstimatorKind};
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
    /// Which state estimate the autopilot acts on: `"truth"` (the simulator's true state)
    /// or `"ekf2"` (IMU + external-vision ODOMETRY + rangefinder, [`crate::estimator`]);
    /// default `"truth"`.
    pub estimator: EstimatorKind,
    /// The cascaded controller.
    pub control: ControlParams,
    /// The EKF2-like estimator's parameters (`[autopilot.ekf2]`), used when `estimator` is
    /// `"ekf2"`.
    pub ekf2: EkfParams,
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
            // PX4's default is 2 s; the mission stands on the floor for up to about 3 s in a
            // block (vehicle.toml says the same).
            disarm_after_land: 4.0,
            disarm_preflight: 10.0,
            battery_cells: 6,
            battery_capacity: 10.0,
            battery_current_per_newton: 0.6,
            estimator: EstimatorKind::Truth,
            control: ControlParams::default_m7(),
            ekf2: EkfParams::default_m7(),
        }
    }
}

/// A `vehicle.toml` value outside its allowed range, as [`VehicleParams::check`] reports it.
#[derive(Debug, Clone, PartialEq)]
pub struct OutOfRange {
    /// The key in `vehicle.toml` (`airframe.mass`, `imu.rate`, `autopilot.control.max_tilt_deg`).
    pub key: String,
    /// The value found.
    pub value: f64,
    /// Smallest allowed.
    pub min: f64,
    /// Largest allowed.
    pub max: f64,
    /// Unit (`""`: none).
    pub unit: &'static str,
}

/// Collects [`OutOfRange`]s.
struct Checks(Vec<OutOfRange>);

impl Checks {
    fn range(&mut self, key: &str, value: f64, min: f64, max: f64, unit: &'static str) {
        if !(value.is_finite() && value >= min && value <= max) {
            self.0.push(OutOfRange {
                key: key.to_string(),
                value,
                min,
                max,
                unit,
            });
        }
    }
}

impl VehicleParams {
    /// Every value against its allowed range and unit, beside the types they belong to (as
    /// PX4's parameter files state them; the defaults are [`VehicleParams::default_m7`]).
    /// `tick_rate`: the simulation's tick rate `[Hz]`, which the IMU cannot sample above.
    pub fn check(&self, tick_rate: f64) -> Vec<OutOfRange> {
        let mut c = Checks(Vec::new());
        let v = self;
        c.range("airframe.mass", v.airframe.mass, 0.1, 50.0, "kg");
        c.range("airframe.arm_length", v.airframe.arm_length, 0.05, 2.0, "m");
        for (i, m) in v.airframe.inertia.iter().enumerate() {
            c.range(&format!("airframe.inertia[{i}]"), *m, 1e-4, 10.0, "kg m^2");
        }
        c.range(
            "airframe.motor_max_thrust",
            v.airframe.motor_max_thrust,
            1.0,
            200.0,
            "N",
        );
        c.range(
            "airframe.motor_min_thrust",
            v.airframe.motor_min_thrust,
            0.0,
            v.airframe.motor_max_thrust,
            "N",
        );
        c.range(
            "airframe.motor_time_constant",
            v.airframe.motor_time_constant,
            0.0,
            1.0,
            "s",
        );
        c.range(
            "airframe.yaw_moment_coefficient",
            v.airframe.yaw_moment_coefficient,
            0.0,
            1.0,
            "m",
        );
        c.range(
            "airframe.linear_drag",
            v.airframe.linear_drag,
            0.0,
            100.0,
            "N s/m",
        );
        c.range(
            "airframe.angular_drag",
            v.airframe.angular_drag,
            0.0,
            10.0,
            "N m s/rad",
        );
        let i = &v.imu;
        let tick = tick_rate;
        c.range(
            "imu.rate",
            i.rate,
            1.0,
            tick.min(1000.0),
            "Hz (and at most mission.tick_rate)",
        );
        c.range(
            "imu.accel_noise_density",
            i.accel_noise_density,
            0.0,
            1.0,
            "m/s^2/sqrt(Hz)",
        );
        c.range(
            "imu.gyro_noise_density",
            i.gyro_noise_density,
            0.0,
            1.0,
            "rad/s/sqrt(Hz)",
        );
        c.range(
            "imu.accel_random_walk",
            i.accel_random_walk,
            0.0,
            1.0,
            "m/s^3/sqrt(Hz)",
        );
        c.range(
            "imu.gyro_random_walk",
            i.gyro_random_walk,
            0.0,
            1.0,
            "rad/s^2/sqrt(Hz)",
        );
        c.range("imu.accel_bias", i.accel_bias, 0.0, 5.0, "m/s^2");
        c.range("imu.gyro_bias", i.gyro_bias, 0.0, 1.0, "rad/s");
        c.range("imu.scale_error", i.scale_error, 0.0, 0.2, "");
        let r = &v.rangefinder;
        c.range(
            "rangefinder.rate",
            r.rate,
            1.0,
            tick,
            "Hz (at most mission.tick_rate)",
        );
        c.range("rangefinder.sigma", r.sigma, 0.0, 1.0, "m");
        c.range("rangefinder.max_range", r.max_range, 0.5, 200.0, "m");
        c.range("rangefinder.min_range", r.min_range, 0.0, r.max_range, "m");
        let ap = &self.autopilot;
        c.range(
            "autopilot.estimator_init",
            ap.estimator_init,
            0.0,
            60.0,
            "s",
        );
        c.range(
            "autopilot.offboard_loss_timeout",
            ap.offboard_loss_timeout,
            0.05,
            10.0,
            "s",
        );
        c.range(
            "autopilot.offboard_loss_land_delay",
            ap.offboard_loss_land_delay,
            0.0,
            120.0,
            "s",
        );
        c.range(
            "autopilot.geofence_margin",
            ap.geofence_margin,
            0.0,
            50.0,
            "m",
        );
        c.range(
            "autopilot.takeoff_altitude",
            ap.takeoff_altitude,
            0.3,
            20.0,
            "m",
        );
        c.range("autopilot.land_speed", ap.land_speed, 0.1, 3.0, "m/s");
        c.range(
            "autopilot.max_arm_tilt_deg",
            ap.max_arm_tilt_deg,
            1.0,
            90.0,
            "deg",
        );
        c.range(
            "autopilot.disarm_after_land",
            ap.disarm_after_land,
            0.0,
            60.0,
            "s",
        );
        c.range(
            "autopilot.disarm_preflight",
            ap.disarm_preflight,
            1.0,
            600.0,
            "s",
        );
        c.range(
            "autopilot.battery_cells",
            ap.battery_cells as f64,
            1.0,
            14.0,
            "",
        );
        c.range(
            "autopilot.battery_capacity",
            ap.battery_capacity,
            0.1,
            100.0,
            "A h",
        );
        c.range(
            "autopilot.battery_current_per_newton",
            ap.battery_current_per_newton,
            0.0,
            10.0,
            "A/N",
        );
        for (key, value, min, max, unit) in ap.ekf2.ranges() {
            c.range(&format!("autopilot.ekf2.{key}"), value, min, max, unit);
        }
        let g = &ap.control;
        for (name, vals, hi) in [
            ("position_p", &g.position_p[..], 20.0),
            ("velocity_p", &g.velocity_p[..], 50.0),
            ("velocity_i", &g.velocity_i[..], 50.0),
            ("velocity_d", &g.velocity_d[..], 10.0),
            ("attitude_p", &g.attitude_p[..], 50.0),
            ("rate_p", &g.rate_p[..], 200.0),
            ("rate_i", &g.rate_i[..], 500.0),
            ("rate_d", &g.rate_d[..], 10.0),
        ] {
            for (i, v) in vals.iter().enumerate() {
                c.range(&format!("autopilot.control.{name}[{i}]"), *v, 0.0, hi, "");
            }
        }
        c.range(
            "autopilot.control.max_speed_xy",
            g.max_speed_xy,
            0.1,
            30.0,
            "m/s",
        );
        c.range(
            "autopilot.control.max_speed_up",
            g.max_speed_up,
            0.1,
            20.0,
            "m/s",
        );
        c.range(
            "autopilot.control.max_speed_down",
            g.max_speed_down,
            0.1,
            20.0,
            "m/s",
        );
        c.range(
            "autopilot.control.max_accel_xy",
            g.max_accel_xy,
            0.1,
            30.0,
            "m/s^2",
        );
        c.range(
            "autopilot.control.max_tilt_deg",
            g.max_tilt_deg,
            5.0,
            80.0,
            "deg",
        );
        c.range(
            "autopilot.control.max_rate_deg[0]",
            g.max_rate_deg[0],
            10.0,
            2000.0,
            "deg/s",
        );
        c.range(
            "autopilot.control.max_rate_deg[1]",
            g.max_rate_deg[1],
            10.0,
            2000.0,
            "deg/s",
        );
        c.range(
            "autopilot.control.rate_i_limit",
            g.rate_i_limit,
            0.0,
            100.0,
            "rad/s^2",
        );
        c.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_vehicle_passes_and_bad_values_are_named_with_their_range() {
        let v = VehicleParams::default_m7();
        assert_eq!(v.check(200.0), vec![]);
        let mut bad = v.clone();
        bad.airframe.mass = -1.0;
        bad.autopilot.control.max_tilt_deg = f64::NAN;
        let e = bad.check(200.0);
        assert_eq!(e.len(), 2, "{e:?}");
        assert_eq!(
            (e[0].key.as_str(), e[0].value, e[0].min, e[0].max, e[0].unit),
            ("airframe.mass", -1.0, 0.1, 50.0, "kg")
        );
        assert_eq!(e[1].key, "autopilot.control.max_tilt_deg");
        let mut bad = v.clone();
        bad.autopilot.ekf2.ev_gate = 0.5;
        let e = bad.check(200.0);
        assert_eq!(e.len(), 1, "{e:?}");
        assert_eq!(
            (e[0].key.as_str(), e[0].min, e[0].max, e[0].unit),
            ("autopilot.ekf2.ev_gate", 1.0, 100.0, "sigma")
        );
        // The IMU cannot sample faster than the simulation ticks.
        assert!(v.check(100.0).iter().any(|e| e.key == "imu.rate"));
    }
}
