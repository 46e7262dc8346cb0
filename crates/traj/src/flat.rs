//! Differential flatness of the quadrotor: from position, yaw and their derivatives to the
//! attitude, body rates, angular accelerations, collective thrust, body torque and the four
//! motor forces that fly them.
//!
//! The model is the simulator's (`arena_sim::world` and `arena_sim::vehicle`):
//! `m a = F z_b − m g e_z − c v` (isotropic linear drag, world frame) and
//! `τ = J ω̇ + ω × J ω + c_ω ω` (body frame, principal inertia, angular drag). Motor lag is not
//! modelled: the forces are what the motors must produce at each instant.
//!
//! With `t = a + g e_z + (c/m) v`, `u = |t|`, `z = t/u` (the body z axis):
//! - `ṫ = j + (c/m) a`, `ẗ = s + (c/m) j`; `u̇ = z·ṫ`;
//! - `ż = (ṫ − z u̇)/u`;
//! - `z̈ = (P ẗ − z (ż·ṫ))/u − 2 ż u̇/u` with `P = I − z zᵀ`. (The public code of the seed paper
//!   got this term wrong; a finite-difference test pins it.)
//!
//! Attitude (Mellinger & Kumar): `x_c = (cos ψ, sin ψ, 0)`, `y_b = z × x_c / |z × x_c|`,
//! `x_b = y_b × z`. From `Ṙ = R [ω]×`: `ω_x = −y_b·ż`, `ω_y = x_b·ż`, and, differentiating the
//! construction's invariant `y_b·x_c = 0`, `ω_z = (ω_x z·x_c + ψ̇ y_b·y_c)/(x_b·x_c)` with
//! `y_c = (−sin ψ, cos ψ, 0)`. Differentiating once more gives `ω̇`.

use crate::{GRAVITY, PlanError};
use nalgebra::{
    Matrix3, Matrix4, Rotation3, SimdRealField, SimdValue, UnitQuaternion, Vector3, Vector4,
};
use simba::simd::WideF64x4;

/// The quadrotor's parameters the planner needs: the airframe of `vehicle.toml`
/// ([`msgs::Airframe`], the simulator's own; `Vehicle::m7()` is the shipped one).
pub use msgs::Airframe as Vehicle;

/// The trajectory at one instant: the flat outputs and their derivatives, and the feed-forward
/// the flatness map gives.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Time since the trajectory's start `[s]`.
    pub t: f64,
    /// Position, world ENU `[m]`.
    pub position: [f64; 3],
    /// Velocity, world ENU `[m/s]`.
    pub velocity: [f64; 3],
    /// Acceleration, world ENU `[m/s^2]`.
    pub acceleration: [f64; 3],
    /// Jerk, world ENU `[m/s^3]`.
    pub jerk: [f64; 3],
    /// Snap, world ENU `[m/s^4]`.
    pub snap: [f64; 3],
    /// Yaw, ENU (0 = east, CCW positive) `[rad]`.
    pub yaw: f64,
    /// Yaw rate `[rad/s]`.
    pub yaw_rate: f64,
    /// Yaw acceleration `[rad/s^2]`.
    pub yaw_acceleration: f64,
}

/// The mixer of `v`'s X frame: `[collective N, τx, τy, τz N m] = A · f` (the geometry of
/// [`msgs::Airframe::wrench`], as a matrix).
pub fn mixer(v: &Vehicle) -> Matrix4<f64> {
    let p = v.motor_positions();
    let mut a = Matrix4::zeros();
    for i in 0..4 {
        a[(0, i)] = 1.0;
        a[(1, i)] = p[i][1];
        a[(2, i)] = -p[i][0];
        a[(3, i)] = Vehicle::MOTOR_YAW_SIGN[i] * v.yaw_moment_coefficient;
    }
    a
}

/// The planner's model of a vehicle: its parameters and the mixer's inverse.
#[derive(Debug, Clone, PartialEq)]
pub struct Model {
    /// The parameters.
    pub vehicle: Vehicle,
    inv_mixer: Matrix4<f64>,
    inertia: Vector3<f64>,
    drag_per_mass: f64,
}

/// What the flatness map gives at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FlatState {
    /// Collective thrust along body z `[N]`.
    pub collective_thrust: f64,
    /// Attitude, body FLU → world ENU, quaternion `[w, x, y, z]`.
    pub attitude: [f64; 4],
    /// Body z axis in the world (the thrust direction), ENU `[-]`.
    pub thrust_direction: [f64; 3],
    /// Body rates, body FLU `[rad/s]`.
    pub body_rate: [f64; 3],
    /// Angular acceleration, body FLU `[rad/s^2]`.
    pub angular_acceleration: [f64; 3],
    /// Body torque, FLU `[N m]`.
    pub torque: [f64; 3],
    /// Thrust of motors 1–4 (PX4 quad-X order) `[N]`.
    pub motor_forces: [f64; 4],
}

/// The map's results per lane, before the validity checks.
struct Lanes<T: nalgebra::Scalar> {
    collective: T,
    xb: Vector3<T>,
    yb: Vector3<T>,
    z: Vector3<T>,
    w: Vector3<T>,
    wd: Vector3<T>,
    torque: Vector3<T>,
    /// |t| `[m/s^2]`, |z × x_c| `[-]` and x_b·x_c `[-]`: the attitude exists where
    /// [`valid`].
    u: T,
    n: T,
    den: T,
}

/// Where the attitude is defined: thrust not (nearly) zero and the body not pitched through
/// 90° relative to the yaw direction.
#[inline]
fn valid(u: f64, n: f64, den: f64) -> bool {
    u > 1e-6 && n > 1e-6 && den.abs() >= 1e-6
}

/// The flatness map's intermediate results.
struct Core {
    collective: f64,
    xb: Vector3<f64>,
    yb: Vector3<f64>,
    z: Vector3<f64>,
    w: Vector3<f64>,
    wd: Vector3<f64>,
    torque: Vector3<f64>,
}

impl Model {
    /// The model of `vehicle`; an error when it cannot hover or its mixer is singular.
    pub fn new(vehicle: &Vehicle) -> Result<Model, PlanError> {
        let v = vehicle;
        let finite = [
            v.mass,
            v.arm_length,
            v.inertia[0],
            v.inertia[1],
            v.inertia[2],
            v.motor_min_thrust,
            v.motor_max_thrust,
            v.yaw_moment_coefficient,
            v.linear_drag,
            v.angular_drag,
        ];
        if finite.iter().any(|x| !x.is_finite()) {
            return Err(PlanError::BadVehicle("a parameter is not finite".into()));
        }
        if v.mass <= 0.0 || v.inertia.iter().any(|&j| j <= 0.0) || v.arm_length <= 0.0 {
            return Err(PlanError::BadVehicle(
                "mass, inertia and arm length must be positive".into(),
            ));
        }
        if !(0.0..v.motor_max_thrust).contains(&v.motor_min_thrust) {
            return Err(PlanError::BadVehicle(format!(
                "motor thrust range [{}, {}] N is empty",
                v.motor_min_thrust, v.motor_max_thrust
            )));
        }
        let hover = v.mass * GRAVITY;
        if 4.0 * v.motor_max_thrust <= hover || 4.0 * v.motor_min_thrust >= hover {
            return Err(PlanError::BadVehicle(format!(
                "cannot hover: {hover:.2} N needed, the motors give {:.2}..{:.2} N",
                4.0 * v.motor_min_thrust,
                4.0 * v.motor_max_thrust
            )));
        }
        let inv_mixer = mixer(v)
            .try_inverse()
            .ok_or_else(|| PlanError::BadVehicle("the mixer matrix is singular".into()))?;
        Ok(Model {
            vehicle: v.clone(),
            inv_mixer,
            inertia: Vector3::from(v.inertia),
            drag_per_mass: v.linear_drag / v.mass,
        })
    }

    /// The motor forces for a collective thrust `[N]` and body torque `[N m]`.
    pub fn motor_forces(&self, collective: f64, torque: [f64; 3]) -> [f64; 4] {
        let f = self.inv_mixer * Vector4::new(collective, torque[0], torque[1], torque[2]);
        [f[0], f[1], f[2], f[3]]
    }

    /// The collective thrust `[N]` a specific-thrust vector `a + g e_z + (c/m) v` needs.
    pub fn collective_for(&self, velocity: [f64; 3], acceleration: [f64; 3]) -> f64 {
        let t = Vector3::from(acceleration)
            + Vector3::new(0.0, 0.0, GRAVITY)
            + Vector3::from(velocity) * self.drag_per_mass;
        self.vehicle.mass * t.norm()
    }

    /// The flatness map at one sample; `None` where the thrust (nearly) vanishes or the body
    /// would pitch through 90° relative to the yaw direction, where attitude is undefined.
    pub fn flat_state(&self, s: &Sample) -> Option<FlatState> {
        let c = self.core(s)?;
        let rot = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[c.xb, c.yb, c.z]));
        let q = UnitQuaternion::from_rotation_matrix(&rot);
        let tau = [c.torque.x, c.torque.y, c.torque.z];
        Some(FlatState {
            collective_thrust: c.collective,
            attitude: [q.w, q.i, q.j, q.k],
            thrust_direction: [c.z.x, c.z.y, c.z.z],
            body_rate: [c.w.x, c.w.y, c.w.z],
            angular_acceleration: [c.wd.x, c.wd.y, c.wd.z],
            torque: tau,
            motor_forces: self.motor_forces(c.collective, tau),
        })
    }

    fn core(&self, s: &Sample) -> Option<Core> {
        self.core_with(s, s.yaw.sin_cos())
    }

    /// [`Model::core`] with `(sin ψ, cos ψ)` given (constant-yaw segments compute it once).
    fn core_with(&self, s: &Sample, sin_cos: (f64, f64)) -> Option<Core> {
        let k = self.drag_per_mass;
        let v = Vector3::from(s.velocity);
        let a = Vector3::from(s.acceleration);
        let j = Vector3::from(s.jerk);
        let sn = Vector3::from(s.snap);
        let t = a + Vector3::new(0.0, 0.0, GRAVITY) + v * k;
        let td = j + a * k;
        let tdd = sn + j * k;
        self.core_thrust([t, td, tdd], [s.yaw_rate, s.yaw_acceleration], sin_cos)
    }

    /// The map from the specific-thrust vector `t = a + g e_z + (c/m) v` and its first two
    /// derivatives, the yaw rate and acceleration, and `(sin ψ, cos ψ)`.
    fn core_thrust(
        &self,
        t: [Vector3<f64>; 3],
        psi: [f64; 2],
        sin_cos: (f64, f64),
    ) -> Option<Core> {
        let c = self.core_lanes(t, psi, sin_cos);
        valid(c.u, c.n, c.den).then_some(Core {
            collective: c.collective,
            xb: c.xb,
            yb: c.yb,
            z: c.z,
            w: c.w,
            wd: c.wd,
            torque: c.torque,
        })
    }

    /// The map itself, generic over SIMD lanes (`f64`, or four samples at once as
    /// `WideF64x4` in the verification), without the validity checks (see [`valid`]).
    #[inline(always)]
    fn core_lanes<T: SimdRealField<Element = f64> + Copy>(
        &self,
        [t, td, tdd]: [Vector3<T>; 3],
        [psi_d, psi_dd]: [T; 2],
        (sy, cy): (T, T),
    ) -> Lanes<T> {
        let two = T::splat(2.0);
        let zero = T::splat(0.0);
        let u = t.norm();
        let iu = T::splat(1.0) / u;
        let z = t * iu;
        let ud = z.dot(&td);
        let zd = (td - z * ud) * iu;
        let p_tdd = tdd - z * z.dot(&tdd);
        let zdd = (p_tdd - z * zd.dot(&td)) * iu - zd * (two * ud * iu);

        let xc = Vector3::new(cy, sy, zero);
        let yc = Vector3::new(-sy, cy, zero);
        let yb_raw = z.cross(&xc);
        let n = yb_raw.norm();
        let yb = yb_raw * (T::splat(1.0) / n);
        let xb = yb.cross(&z);
        let den = xb.dot(&xc);
        let iden = T::splat(1.0) / den;
        let wx = -yb.dot(&zd);
        let wy = xb.dot(&zd);
        let num = wx * z.dot(&xc) + psi_d * yb.dot(&yc);
        let wz = num * iden;
        // Angular acceleration.
        let wxd = wz * wy - yb.dot(&zdd);
        let wyd = xb.dot(&zdd) - wz * wx;
        let xbd = yb * wz - z * wy;
        let ybd = -xb * wz + z * wx;
        let xcd = yc * psi_d;
        let ycd = -xc * psi_d;
        let num_d = wxd * z.dot(&xc)
            + wx * (zd.dot(&xc) + z.dot(&xcd))
            + psi_dd * yb.dot(&yc)
            + psi_d * (ybd.dot(&yc) + yb.dot(&ycd));
        let den_d = xbd.dot(&xc) + xb.dot(&xcd);
        let wzd = (num_d - wz * den_d) * iden;

        let w = Vector3::new(wx, wy, wz);
        let wd = Vector3::new(wxd, wyd, wzd);
        let inertia = self.inertia.map(T::splat);
        let jw = inertia.component_mul(&w);
        let torque =
            inertia.component_mul(&wd) + w.cross(&jw) + w * T::splat(self.vehicle.angular_drag);
        Lanes {
            collective: T::splat(self.vehicle.mass) * u,
            xb,
            yb,
            z,
            w,
            wd,
            torque,
            u,
            n,
            den,
        }
    }

    /// Motor forces of four instants at once (lanes of `WideF64x4`): `[t, ṫ, ẗ]` per lane,
    /// `[ψ̇, ψ̈]` and `(sin ψ, cos ψ)`; a lane where the attitude is undefined is `None`.
    #[inline(always)]
    pub fn motor_forces_x4(
        &self,
        t: [Vector3<WideF64x4>; 3],
        yaw_rates: [WideF64x4; 2],
        sin_cos_yaw: (WideF64x4, WideF64x4),
    ) -> [Option<[f64; 4]>; 4] {
        let c = self.core_lanes(t, yaw_rates, sin_cos_yaw);
        let m = self.inv_mixer.map(WideF64x4::splat);
        let f = m * Vector4::new(c.collective, c.torque.x, c.torque.y, c.torque.z);
        std::array::from_fn(|l| {
            valid(c.u.extract(l), c.n.extract(l), c.den.extract(l)).then(|| {
                [
                    f[0].extract(l),
                    f[1].extract(l),
                    f[2].extract(l),
                    f[3].extract(l),
                ]
            })
        })
    }

    /// Only the motor forces at one sample (the verification's inner loop, without the
    /// quaternion); `None` as in [`Model::flat_state`].
    #[inline]
    pub fn motor_forces_at(&self, s: &Sample) -> Option<[f64; 4]> {
        let c = self.core(s)?;
        let f = self.inv_mixer * Vector4::new(c.collective, c.torque.x, c.torque.y, c.torque.z);
        Some([f[0], f[1], f[2], f[3]])
    }

    /// Motor forces from the specific-thrust vector and its first two derivatives
    /// (`[t, ṫ, ẗ]`, world ENU), `[ψ̇, ψ̈]` and `(sin ψ, cos ψ)`: the verification's inner loop,
    /// fed by `poly::ForceEval`.
    #[inline]
    pub fn motor_forces_thrust(
        &self,
        t: [[f64; 3]; 3],
        yaw_rates: [f64; 2],
        sin_cos_yaw: (f64, f64),
    ) -> Option<[f64; 4]> {
        let c = self.core_thrust(t.map(Vector3::from), yaw_rates, sin_cos_yaw)?;
        let f = self.inv_mixer * Vector4::new(c.collective, c.torque.x, c.torque.y, c.torque.z);
        Some([f[0], f[1], f[2], f[3]])
    }

    /// Linear drag per mass `c/m` `[1/s]`.
    pub fn drag_per_mass(&self) -> f64 {
        self.drag_per_mass
    }

    /// Hover thrust of one motor `[N]`.
    pub fn hover_motor_force(&self) -> f64 {
        self.vehicle.mass * GRAVITY / 4.0
    }
}
