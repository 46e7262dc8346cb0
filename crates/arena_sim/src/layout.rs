//! Where the robots start (IARC Mission 7): targets on a 1 m circle about the centre facing
//! outward, plate colours alternating red/green; obstacles on a 5 m circle, 90° apart, facing
//! along the circle clockwise, with poles between 1 and 2 m tall.

use crate::firmware::Pose2;
use rand::RngExt;
use std::f64::consts::{FRAC_PI_2, TAU};

/// A robot's start.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Start {
    /// Pose at the start signal.
    pub pose: Pose2,
    /// `msgs::color` of the top plate (targets), `UNKNOWN` for obstacles.
    pub color: u32,
    /// Pole height `[m]` (obstacles), 0 for targets.
    pub pole_height: f64,
}

/// `count` targets evenly on a circle of `radius` about `centre`, facing outward, red first.
pub fn targets(centre: (f64, f64), radius: f64, count: u32) -> Vec<Start> {
    (0..count)
        .map(|i| {
            let a = TAU * i as f64 / count.max(1) as f64;
            Start {
                pose: Pose2 {
                    x: centre.0 + radius * a.cos(),
                    y: centre.1 + radius * a.sin(),
                    heading: a,
                },
                color: if i % 2 == 0 {
                    msgs::color::RED
                } else {
                    msgs::color::GREEN
                },
                pole_height: 0.0,
            }
        })
        .collect()
}

/// `count` obstacles 360°/count apart on a circle of `radius`, heading clockwise along it,
/// pole heights drawn uniformly in [1, 2] m from `rng`.
pub fn obstacles<R: rand::Rng + ?Sized>(
    centre: (f64, f64),
    radius: f64,
    count: u32,
    rng: &mut R,
) -> Vec<Start> {
    (0..count)
        .map(|i| {
            let a = TAU * i as f64 / count.max(1) as f64;
            Start {
                pose: Pose2 {
                    x: centre.0 + radius * a.cos(),
                    y: centre.1 + radius * a.sin(),
                    heading: a - FRAC_PI_2,
                },
                color: msgs::color::UNKNOWN,
                pole_height: rng.random_range(1.0..=2.0),
            }
        })
        .collect()
}
