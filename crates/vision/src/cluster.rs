//! Obstacle poles from the stereo point cloud: ground removal, a voxel grid, Euclidean cluster
//! extraction on a k-d tree (the paper's Algorithm 1) and, per cluster, the pole.
//!
//! 1. The points (left camera's optical frame) go to the world (ENU) with the camera's pose;
//!    those below [`ClusterConfig::ground_cut`] (the floor, its lines and the robots' bodies,
//!    whose tops are at `arena_sim::world::ROBOT_TOP` = 0.10 m), above
//!    [`ClusterConfig::max_height`] or farther than [`ClusterConfig::max_range`] are dropped.
//! 2. A voxel grid of side [`ClusterConfig::voxel`] replaces the points of each voxel by their
//!    mean.
//! 3. Euclidean clustering: a breadth-first search over the voxels, neighbours being those
//!    within [`ClusterConfig::tolerance`] horizontally, [`ClusterConfig::vertical_tolerance`]
//!    vertically (an ellipsoid; a `kiddo` k-d tree on scaled heights answers the queries).
//! 4. A cluster is a pole when at least [`ClusterConfig::min_points`] of its voxels lie at or
//!    above [`ClusterConfig::min_pole_height`] (no target robot reaches there), spanning
//!    [`ClusterConfig::min_extent`] vertically, and they are thin across the line of sight
//!    (half-width at most [`ClusterConfig::max_radius`]).
//! 5. Phantoms go: a pole whose points lie mostly inside a nearer pole's silhouette (seen
//!    through it, [`ClusterConfig::occlusion_margin`]) is that pole's edges matched against
//!    the background.
//!
//! Deterministic: voxels are sorted by key, clusters visited in voxel order, poles sorted by
//! range.

use camera::CameraPose;
use kiddo::{ImmutableKdTree, SquaredEuclidean};

/// Knobs of the clustering.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClusterConfig {
    /// Side of the voxel grid's cells `[m]` (0.005 ..= 1).
    pub voxel: f32,
    /// Two voxels closer than this horizontally (at the same height) belong to one cluster
    /// `[m]` (> 0).
    pub tolerance: f32,
    /// The same vertically: voxels join within the ellipsoid of these half-axes `[m]` (> 0).
    /// Larger than `tolerance`: the matcher's points along a pole's edges come in streaks with
    /// gaps (where the background matches the pole's shade).
    pub vertical_tolerance: f32,
    /// Least number of voxels of a cluster at or above `min_pole_height` for a pole `[-]` (≥ 1),
    /// unless it has `dense_points`, 60 or more per voxel (a pole within a metre: its few
    /// edge voxels hold hundreds of points).
    pub min_points: usize,
    /// Least number of stereo points in those voxels `[-]`: a real pole's edge streaks fill
    /// their voxels (several points each even at 6 m), scattered mismatches do not.
    pub min_stereo_points: usize,
    /// Points at or above this height are pole points; no target robot (top 0.10 m) reaches
    /// it `[m]` (> `ground_cut`).
    pub min_pole_height: f32,
    /// Least vertical extent of a pole's points `[m]` (≥ 0), unless it has `dense_points`.
    pub min_extent: f32,
    /// A cluster with at least this many stereo points at or above `min_pole_height` needs
    /// neither `min_points` voxels nor vertical extent `[-]` (≥ 1): a near pole seen from above shows little more than its
    /// top, whose disc is textured while its edges may barely stand out from the floor.
    pub dense_points: usize,
    /// A cluster whose voxels all lie at or above this height needs neither `min_points`
    /// voxels (3 do) nor `min_extent` `[m]` (≥ `min_pole_height`): only a pole's top reaches
    /// there (poles stand 1-2 m; robots 0.1 m), and from above or close by the top is all
    /// the matcher finds of a pole whose shade is the floor's. The mismatches of `m7 eval
    /// vision` seeds 1-5 all lay below 1.1 m.
    pub top_height: f32,
    /// Points below this height (world ENU z) are the floor or robot bodies `[m]`.
    pub ground_cut: f32,
    /// Points above this height are dropped `[m]` (> `min_pole_height`). The arena's poles
    /// stand 1–2 m tall; with the stereo pair's `crop_rows`, a drone above this height matches
    /// no row over the horizon.
    pub max_height: f32,
    /// Points farther than this from the camera, horizontally, are dropped `[m]` (> 0).
    pub max_range: f32,
    /// Largest half-width of a pole across the line of sight `[m]` (> 0).
    pub max_radius: f32,
    /// Distance the centroid is moved away from the camera, horizontally `[m]` (≥ 0). The
    /// matcher finds a textureless pole by its silhouette edges, whose tangent points lie at
    /// the axis' range (0 fits); a textured pole seen over its near face would want about
    /// π/4 of its radius.
    pub surface_offset: f32,
    /// Standard deviation added in quadrature to each axis of a pole's position `[m]` (≥ 0).
    pub position_sigma: f32,
    /// Margin around a pole's silhouette (half-width across the line of sight, top) within
    /// which a farther cluster's points count as seen through it `[m]` (≥ 0). A cluster with
    /// at least half its points there is a phantom (the pole's edges matched against the
    /// background) and dropped.
    pub occlusion_margin: f32,
    /// Stereo baseline, left eye to right `[m]` (≥ 0): left of a near pole, a band of up to
    /// this width at the pole's range is seen by the left eye only; clusters mostly there are
    /// mismatches too.
    pub stereo_baseline: f32,
}

impl Default for ClusterConfig {
    fn default() -> Self {
        ClusterConfig {
            voxel: 0.05,
            tolerance: 0.15,
            vertical_tolerance: 0.45,
            min_points: 8,
            min_stereo_points: 40,
            min_pole_height: 0.5,
            min_extent: 0.25,
            dense_points: 120,
            top_height: 1.2,
            ground_cut: 0.2,
            max_height: 2.5,
            max_range: 6.5,
            max_radius: 0.25,
            surface_offset: 0.0,
            position_sigma: 0.03,
            occlusion_margin: 0.05,
            stereo_baseline: 0.10,
        }
    }
}

impl ClusterConfig {
    /// Where points are kept (heights `ground_cut ..= max_height` within `max_range`): the
    /// stereo rows worth matching ([`crate::stereo::StereoMatcher::rows_seeing`]).
    pub fn volume(&self) -> crate::stereo::Volume {
        crate::stereo::Volume {
            z_min: self.ground_cut as f64,
            z_max: self.max_height as f64,
            range: self.max_range as f64,
        }
    }

    /// Checks every field's range (the error names the field).
    pub fn validate(&self) -> Result<(), crate::VisionError> {
        let fin = |v: f32| v.is_finite();
        let checks: [(bool, &str, f32, &str); 16] = [
            (
                fin(self.voxel) && (0.005..=1.0).contains(&self.voxel),
                "voxel",
                self.voxel,
                "in [0.005, 1] m",
            ),
            (
                fin(self.tolerance) && self.tolerance > 0.0,
                "tolerance",
                self.tolerance,
                "> 0 m",
            ),
            (
                fin(self.vertical_tolerance) && self.vertical_tolerance > 0.0,
                "vertical_tolerance",
                self.vertical_tolerance,
                "> 0 m",
            ),
            (
                self.min_points >= 1,
                "min_points",
                self.min_points as f32,
                ">= 1",
            ),
            (
                fin(self.min_pole_height) && self.min_pole_height > self.ground_cut,
                "min_pole_height",
                self.min_pole_height,
                "> ground_cut",
            ),
            (
                fin(self.min_extent) && self.min_extent >= 0.0,
                "min_extent",
                self.min_extent,
                ">= 0 m",
            ),
            (
                fin(self.top_height) && self.top_height >= self.min_pole_height,
                "top_height",
                self.top_height,
                ">= min_pole_height",
            ),
            (
                fin(self.ground_cut),
                "ground_cut",
                self.ground_cut,
                "finite",
            ),
            (
                fin(self.max_height) && self.max_height > self.min_pole_height,
                "max_height",
                self.max_height,
                "> min_pole_height",
            ),
            (
                fin(self.max_range) && self.max_range > 0.0,
                "max_range",
                self.max_range,
                "> 0 m",
            ),
            (
                fin(self.max_radius) && self.max_radius > 0.0,
                "max_radius",
                self.max_radius,
                "> 0 m",
            ),
            (
                fin(self.surface_offset) && self.surface_offset >= 0.0,
                "surface_offset",
                self.surface_offset,
                ">= 0 m",
            ),
            (
                fin(self.position_sigma) && self.position_sigma >= 0.0,
                "position_sigma",
                self.position_sigma,
                ">= 0 m",
            ),
            (
                self.dense_points >= 1,
                "dense_points",
                self.dense_points as f32,
                ">= 1",
            ),
            (
                fin(self.stereo_baseline) && self.stereo_baseline >= 0.0,
                "stereo_baseline",
                self.stereo_baseline,
                ">= 0 m",
            ),
            (
                fin(self.occlusion_margin) && self.occlusion_margin >= 0.0,
                "occlusion_margin",
                self.occlusion_margin,
                ">= 0 m",
            ),
        ];
        for (ok, name, v, why) in checks {
            if !ok {
                return Err(crate::VisionError::Config(format!(
                    "cluster.{name} = {v} must be {why}"
                )));
            }
        }
        Ok(())
    }
}

/// One obstacle pole.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pole {
    /// Centroid of the pole at floor level, world ENU `[m]` (z = 0).
    pub position: [f64; 3],
    /// Half-width of the pole's points across the line of sight `[m]` (an over-estimate by
    /// the block matcher's edge fattening, about half a block's footprint).
    pub radius: f64,
    /// Height of its highest point above the floor, world ENU z `[m]` (the highest one seen:
    /// a top above the view is cut off).
    pub height: f64,
    /// Covariance of `position`'s x, y, row-major `[xx, xy, yx, yy]` `[m²]`.
    pub covariance: [f64; 4],
    /// Number of stereo points of the pole (at or above `min_pole_height`) `[-]`.
    pub points: u32,
}

/// A voxel: mean point (world ENU `[m]`) and how many points it holds.
#[derive(Debug, Clone, Copy)]
struct Voxel {
    p: [f32; 3],
    n: u32,
}

/// Obstacle poles in a point cloud `points_cam` (the left camera's optical frame, as
/// [`crate::stereo::StereoMatcher::points`] returns it `[m]`); `camera_pose`: the left
/// camera's pose in the world (rotation optical → world ENU, position world ENU `[m]`).
/// Sorted by horizontal distance from the camera. An invalid `cfg` gives no poles (check it
/// with [`ClusterConfig::validate`]).
pub fn poles(points_cam: &[[f32; 3]], camera_pose: &CameraPose, cfg: &ClusterConfig) -> Vec<Pole> {
    poles_explained(points_cam, camera_pose, cfg, None)
}

/// Why a cluster of the point cloud is not a pole (see [`poles_explained`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Rejected {
    /// Fewer than `min_points` voxels or `min_stereo_points` points above `min_pole_height`.
    Sparse {
        /// Voxels at or above `min_pole_height` `[-]`.
        voxels: usize,
        /// Stereo points in them `[-]`.
        points: u32,
        /// Their vertical extent `[m]`.
        extent: f64,
    },
    /// Vertical extent under `min_extent` and fewer than `dense_points` points.
    Short {
        /// Extent of the voxels at or above `min_pole_height` `[m]`.
        extent: f64,
        /// Stereo points in them `[-]`.
        points: u32,
    },
    /// Half-width across the line of sight over `max_radius` `[m]`.
    Wide(f64),
    /// Mostly inside a nearer pole's silhouette.
    Phantom,
}

/// A cluster that is not a pole: the mean of its voxels (world ENU) `[m]`, its voxels and why.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RejectedCluster {
    /// Mean of the cluster's voxels (all heights), world ENU `[m]`.
    pub centroid: [f64; 3],
    /// Voxels in the cluster `[-]`.
    pub voxels: usize,
    /// Why.
    pub reason: Rejected,
}

/// [`poles`], and when `rejected` is given, every cluster that did not become a pole with the
/// reason (the evaluation's diagnostics; the same code path).
pub fn poles_explained(
    points_cam: &[[f32; 3]],
    camera_pose: &CameraPose,
    cfg: &ClusterConfig,
    mut rejected: Option<&mut Vec<RejectedCluster>>,
) -> Vec<Pole> {
    if cfg.validate().is_err() {
        return Vec::new();
    }
    let rm = camera_pose.rotation.matrix();
    let mut r = [[0f32; 3]; 3];
    for (i, row) in r.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = rm[(i, j)] as f32;
        }
    }
    let c = [
        camera_pose.position.x as f32,
        camera_pose.position.y as f32,
        camera_pose.position.z as f32,
    ];
    // 1. World, ground removal, range.
    let inv = 1.0 / cfg.voxel;
    let range2 = cfg.max_range * cfg.max_range;
    let mut keyed: Vec<(u64, [f32; 3])> = Vec::new();
    for p in points_cam {
        let z = r[2][0] * p[0] + r[2][1] * p[1] + r[2][2] * p[2] + c[2];
        if !(z >= cfg.ground_cut && z <= cfg.max_height) {
            continue;
        }
        let x = r[0][0] * p[0] + r[0][1] * p[1] + r[0][2] * p[2] + c[0];
        let y = r[1][0] * p[0] + r[1][1] * p[1] + r[1][2] * p[2] + c[1];
        let (dx, dy) = (x - c[0], y - c[1]);
        if !(dx * dx + dy * dy <= range2) {
            continue;
        }
        let key = |v: f32| ((v * inv).floor() as i64 + (1 << 20)) as u64 & 0x1f_ffff;
        keyed.push(((key(x) << 42) | (key(y) << 21) | key(z), [x, y, z]));
    }
    // 2. Voxel grid.
    keyed.sort_unstable_by_key(|k| k.0);
    let mut voxels: Vec<Voxel> = Vec::new();
    let mut i = 0;
    while i < keyed.len() {
        let k = keyed[i].0;
        let mut s = [0f64; 3];
        let mut n = 0u32;
        while i < keyed.len() && keyed[i].0 == k {
            for (a, v) in s.iter_mut().zip(keyed[i].1) {
                *a += v as f64;
            }
            n += 1;
            i += 1;
        }
        let m = n as f64;
        voxels.push(Voxel {
            p: [(s[0] / m) as f32, (s[1] / m) as f32, (s[2] / m) as f32],
            n,
        });
    }
    if voxels.is_empty() {
        return Vec::new();
    }
    // 3. Euclidean cluster extraction.
    // Heights scaled by tolerance / vertical_tolerance: the neighbourhood is an ellipsoid,
    // tall enough to bridge the gaps along a pole's edge streaks.
    let zs = cfg.tolerance / cfg.vertical_tolerance;
    let pts: Vec<[f32; 3]> = voxels
        .iter()
        .map(|v| [v.p[0], v.p[1], v.p[2] * zs])
        .collect();
    let Ok(tree) = ImmutableKdTree::<f32, 3>::new_from_slice(&pts) else {
        return Vec::new();
    };
    let tol2 = cfg.tolerance * cfg.tolerance;
    let mut done = vec![false; voxels.len()];
    let mut queue: Vec<u32> = Vec::new();
    let mut out = Vec::new();
    for seed in 0..voxels.len() {
        if done[seed] {
            continue;
        }
        done[seed] = true;
        queue.clear();
        queue.push(seed as u32);
        let mut head = 0;
        while head < queue.len() {
            let q = pts[queue[head] as usize];
            head += 1;
            tree.query(&q)
                .within::<SquaredEuclidean<f32>>(tol2)
                .unsorted()
                .visit(|n| {
                    let j = n.item as usize;
                    if !done[j] {
                        done[j] = true;
                        queue.push(j as u32);
                    }
                });
        }
        match pole_of(&voxels, &queue, c, cfg) {
            Ok(p) => {
                let members: Vec<[f32; 3]> = queue
                    .iter()
                    .map(|&m| voxels[m as usize].p)
                    .filter(|p| p[2] >= cfg.min_pole_height)
                    .collect();
                out.push((p, members));
            }
            Err(reason) => {
                if let Some(r) = rejected.as_deref_mut() {
                    r.push(RejectedCluster {
                        centroid: centroid(&voxels, &queue),
                        voxels: queue.len(),
                        reason,
                    });
                }
            }
        }
    }
    // 4. Nearest first.
    let dist = |p: &Pole| {
        let (dx, dy) = (p.position[0] - c[0] as f64, p.position[1] - c[1] as f64);
        dx * dx + dy * dy
    };
    out.sort_by(|(a, _), (b, _)| {
        dist(a)
            .total_cmp(&dist(b))
            .then(a.position[0].total_cmp(&b.position[0]))
            .then(a.position[1].total_cmp(&b.position[1]))
    });
    // 5. Phantoms: a cluster seen mostly through a nearer pole (its points in that pole's
    //    silhouette) cannot be seen at all; it is the matcher pairing that pole's edges with
    //    the background behind.
    let mut kept: Vec<(Pole, Vec<[f32; 3]>)> = Vec::with_capacity(out.len());
    for (p, members) in out {
        let hidden = kept
            .iter()
            .any(|(q, _)| shadowed_share(q, &members, c, cfg) >= SHADOWED_SHARE);
        if !hidden {
            kept.push((p, members));
        } else if let Some(r) = rejected.as_deref_mut() {
            r.push(RejectedCluster {
                centroid: p.position,
                voxels: members.len(),
                reason: Rejected::Phantom,
            });
        }
    }
    kept.into_iter().map(|(p, _)| p).collect()
}

/// Share of its points at which a cluster counts as seen through a nearer pole `[-]`.
const SHADOWED_SHARE: f64 = 0.5;

/// Share of `points` (world ENU `[m]`) behind pole `q` as the camera at `cam` sees them: farther,
/// within `q`'s half-width plus [`ClusterConfig::occlusion_margin`] of its axis across the
/// line of sight (on its left, plus the band the right eye cannot see behind it,
/// [`ClusterConfig::stereo_baseline`]), and below its top (plus the margin) where the ray
/// passes it `[-]`.
fn shadowed_share(q: &Pole, points: &[[f32; 3]], cam: [f32; 3], cfg: &ClusterConfig) -> f64 {
    if points.is_empty() {
        return 0.0;
    }
    let (qx, qy) = (q.position[0] - cam[0] as f64, q.position[1] - cam[1] as f64);
    let rq = qx.hypot(qy).max(1e-6);
    let (ux, uy) = (qx / rq, qy / rq);
    let m = cfg.occlusion_margin as f64;
    let half = q.radius + m;
    let mut n = 0usize;
    for p in points {
        let (px, py) = (p[0] as f64 - cam[0] as f64, p[1] as f64 - cam[1] as f64);
        let along = px * ux + py * uy;
        if along <= rq {
            continue;
        }
        // Across the line of sight where the ray to p passes the pole's range.
        let across = (-uy * px + ux * py) * rq / along;
        let z = cam[2] as f64 + (p[2] as f64 - cam[2] as f64) * rq / along;
        // Left of the pole (+across) the right eye cannot see behind it over a band that
        // widens to the baseline far behind: matches there are the left eye's occlusion.
        let band = cfg.stereo_baseline as f64 * (1.0 - rq / along);
        if across >= -half && across <= half + band && z <= q.height + m {
            n += 1;
        }
    }
    n as f64 / points.len() as f64
}

/// The pole of one cluster (voxel indices `members`), if it is one.
/// Stereo points per voxel above which a cluster of `dense_points` needs fewer than
/// `min_points` voxels `[-]`: a pole within a metre (a 5 cm voxel spans 18 px or more) puts
/// 75-92 points in each of its 5-7 voxels in `m7 eval vision` seed 5 at 22.2 s; the densest
/// mismatch seen (the floor grid aliased, 0.7 m ahead, tests/stereo.rs) 51.
const NEAR_POINTS_PER_VOXEL: f64 = 60.0;

/// …or that spans this much vertically `[m]` (a near pole's edge: 0.21 m, 33 points per voxel
/// in tests/stereo.rs at 0.5 m with 11 px blocks; the aliased mismatch 0.04 m).
const NEAR_MIN_EXTENT: f64 = 0.15;

/// Fewest voxels of a pole's top seen alone (`top_height`) `[-]`.
const TOP_MIN_VOXELS: usize = 3;

fn centroid(voxels: &[Voxel], members: &[u32]) -> [f64; 3] {
    let mut s = [0f64; 3];
    for &m in members {
        for (a, v) in s.iter_mut().zip(voxels[m as usize].p) {
            *a += v as f64;
        }
    }
    s.map(|v| v / members.len().max(1) as f64)
}

fn pole_of(
    voxels: &[Voxel],
    members: &[u32],
    cam: [f32; 3],
    cfg: &ClusterConfig,
) -> Result<Pole, Rejected> {
    let mut top = f64::MIN;
    let (mut zlo, mut zhi) = (f64::MAX, f64::MIN);
    let (mut sx, mut sy, mut sw) = (0f64, 0f64, 0f64);
    let mut count = 0usize;
    let mut points = 0u32;
    for &m in members {
        let v = &voxels[m as usize];
        top = top.max(v.p[2] as f64);
        if v.p[2] >= cfg.min_pole_height {
            count += 1;
            points += v.n;
            zlo = zlo.min(v.p[2] as f64);
            zhi = zhi.max(v.p[2] as f64);
            sx += v.p[0] as f64;
            sy += v.p[1] as f64;
            sw += 1.0;
        }
    }
    // A pole within a metre fills few voxels with many points each; a cluster wholly above
    // `top_height` is a pole's top (nothing else in the arena reaches there).
    let near = (points as usize) >= cfg.dense_points
        && (points as f64 >= NEAR_POINTS_PER_VOXEL * count as f64 || zhi - zlo >= NEAR_MIN_EXTENT);
    let high = zlo >= cfg.top_height as f64 && count >= TOP_MIN_VOXELS;
    if (points as usize) < cfg.min_stereo_points || (count < cfg.min_points && !near && !high) {
        return Err(Rejected::Sparse {
            voxels: count,
            points,
            extent: zhi - zlo,
        });
    }
    let (mx, my) = (sx / sw, sy / sw);
    if zhi - zlo < cfg.min_extent as f64 && (points as usize) < cfg.dense_points && !high {
        return Err(Rejected::Short {
            extent: zhi - zlo,
            points,
        });
    }
    // Line of sight (horizontal) and across it.
    let (dx, dy) = (mx - cam[0] as f64, my - cam[1] as f64);
    let dl = (dx * dx + dy * dy).sqrt().max(1e-6);
    let (ux, uy) = (dx / dl, dy / dl);
    let (mut lo, mut hi) = (f64::MAX, f64::MIN);
    let (mut cxx, mut cxy, mut cyy) = (0f64, 0f64, 0f64);
    for &m in members {
        let v = &voxels[m as usize];
        if v.p[2] < cfg.min_pole_height {
            continue;
        }
        let (ex, ey) = (v.p[0] as f64 - mx, v.p[1] as f64 - my);
        let across = -uy * ex + ux * ey;
        lo = lo.min(across);
        hi = hi.max(across);
        cxx += ex * ex;
        cxy += ex * ey;
        cyy += ey * ey;
    }
    let radius = 0.5 * (hi - lo);
    if radius > cfg.max_radius as f64 {
        return Err(Rejected::Wide(radius));
    }
    let n = sw;
    let s2 = (cfg.position_sigma as f64).powi(2);
    // Sample covariance of the voxels over their number (the mean's), plus the floor.
    let k = 1.0 / (n * (n - 1.0).max(1.0));
    let covariance = [cxx * k + s2, cxy * k, cxy * k, cyy * k + s2];
    let off = cfg.surface_offset as f64;
    Ok(Pole {
        position: [mx + ux * off, my + uy * off, 0.0],
        radius,
        height: top,
        covariance,
        points,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, Vector3};

    /// A camera at the origin whose optical frame is the world's (so points are world points).
    fn identity_pose() -> CameraPose {
        CameraPose {
            rotation: Rotation3::identity(),
            position: Vector3::zeros(),
        }
    }

    /// Points along the two silhouette edges of a vertical pole at (x, y), radius 0.05,
    /// 0.1 ..= h, as the camera at the origin sees them (a few px of each edge, like stereo).
    fn pole_points(x: f32, y: f32, h: f32, out: &mut Vec<[f32; 3]>) {
        let d = (x * x + y * y).sqrt();
        let (px, py) = (-y / d, x / d);
        let mut z = 0.1;
        while z <= h {
            for side in [-1.0f32, 1.0] {
                for k in 0..3 {
                    let off = side * (0.05 - 0.01 * k as f32);
                    out.push([x + off * px, y + off * py, z]);
                }
            }
            z += 0.02;
        }
    }

    #[test]
    fn two_poles_one_metre_apart_are_two_clusters() {
        let mut pts = Vec::new();
        pole_points(3.0, 0.0, 1.6, &mut pts);
        pole_points(3.0, 1.0, 1.2, &mut pts);
        let poles = poles(&pts, &identity_pose(), &ClusterConfig::default());
        assert_eq!(poles.len(), 2, "{poles:?}");
        // Nearest first: (3, 0) at 3 m, then (3, 1) at 3.16 m.
        for (p, (x, y, h)) in poles.iter().zip([(3.0, 0.0, 1.6), (3.0, 1.0, 1.2)]) {
            let e = ((p.position[0] - x).powi(2) + (p.position[1] - y).powi(2)).sqrt();
            assert!(e < 0.03, "{p:?}");
            assert!((p.height - h).abs() < 0.05, "{p:?}");
            assert!(p.radius > 0.03 && p.radius < 0.12, "{p:?}");
            assert_eq!(p.position[2], 0.0);
            assert!(p.covariance[0] > 0.0 && p.covariance[3] > 0.0);
            assert!(p.points > 50);
        }
    }

    #[test]
    fn a_flat_floor_and_robot_bodies_give_no_pole() {
        let mut pts = Vec::new();
        for i in 0..200 {
            for j in 0..200 {
                let (x, y) = (0.5 + i as f32 * 0.03, -3.0 + j as f32 * 0.03);
                // Floor with a little noise, plus a target body (top 0.10 m) every metre.
                let z = 0.01 * ((i * 7 + j * 13) % 5) as f32 - 0.02;
                pts.push([x, y, z]);
                if (x.fract() - 0.5).abs() < 0.17 && (y.fract() - 0.5).abs() < 0.17 {
                    pts.push([x, y, 0.1]);
                }
            }
        }
        assert!(poles(&pts, &identity_pose(), &ClusterConfig::default()).is_empty());
    }

    #[test]
    fn a_wide_wall_or_sparse_noise_is_no_pole() {
        let mut pts = Vec::new();
        // A 1 m wide panel, 1.5 m tall, 4 m ahead: not thin.
        for i in 0..50 {
            for k in 0..60 {
                pts.push([4.0, -0.5 + i as f32 * 0.02, 0.3 + k as f32 * 0.02]);
            }
        }
        // Scattered points, each alone.
        for i in 0..40 {
            pts.push([
                1.0 + i as f32 * 0.37,
                2.0 + (i % 3) as f32,
                0.6 + (i % 7) as f32 * 0.2,
            ]);
        }
        assert!(poles(&pts, &identity_pose(), &ClusterConfig::default()).is_empty());
    }

    #[test]
    fn a_phantom_behind_a_near_pole_is_dropped_but_a_pole_beside_it_stays() {
        // A near pole at 1.2 m; behind it, inside its silhouette, a streak at 1.8 m (its edges
        // matched against the background); a real pole at 3 m, 0.6 m to the side.
        let cam = CameraPose {
            rotation: Rotation3::identity(),
            position: Vector3::new(0.0, 0.0, 1.2),
        };
        let mut pts = Vec::new();
        pole_points(1.2, 0.0, 1.5, &mut pts);
        let mut z = 0.5;
        while z <= 0.95 {
            for k in 0..3 {
                // Through the near pole's left edge: across = 0.04 · 1.8 / 1.2.
                pts.push([1.8, 0.06 - 0.005 * k as f32, z]);
            }
            z += 0.02;
        }
        pole_points(3.0, 0.6, 1.3, &mut pts);
        let world = |p: &[f32; 3]| [p[0], p[1], p[2] - 1.2];
        let cam_pts: Vec<[f32; 3]> = pts.iter().map(world).collect();
        let found = poles(&cam_pts, &cam, &ClusterConfig::default());
        assert_eq!(found.len(), 2, "{found:?}");
        assert!((found[0].position[0] - 1.2).abs() < 0.03, "{found:?}");
        assert!((found[1].position[0] - 3.0).abs() < 0.05, "{found:?}");
    }

    #[test]
    fn a_dense_short_cluster_is_a_pole_a_sparse_one_is_not() {
        // A near pole's top disc seen from above: 0.06 m of extent, dense (270 points); the
        // same shape thinned to 90 points is no pole.
        let mut dense = Vec::new();
        let mut z = 1.0;
        while z <= 1.06 {
            for i in 0..9 {
                for j in 0..9 {
                    dense.push([1.0 - 0.04 + 0.01 * i as f32, -0.04 + 0.01 * j as f32, z]);
                }
            }
            z += 0.02;
        }
        assert!(dense.len() >= 250);
        let sparse: Vec<[f32; 3]> = dense.iter().copied().step_by(3).collect();
        let cfg = ClusterConfig {
            min_points: 1,
            ..Default::default()
        };
        assert_eq!(poles(&dense, &identity_pose(), &cfg).len(), 1);
        assert!(poles(&sparse, &identity_pose(), &cfg).is_empty());
    }

    #[test]
    fn kiddo_radius_is_squared() {
        let pts = [[0f32, 0.0, 0.0], [0.1, 0.0, 0.0], [0.3, 0.0, 0.0]];
        let tree = ImmutableKdTree::<f32, 3>::new_from_slice(&pts).unwrap();
        let mut n = 0;
        tree.query(&pts[0])
            .within::<SquaredEuclidean<f32>>(0.15 * 0.15)
            .unsorted()
            .visit(|_| n += 1);
        assert_eq!(n, 2);
    }

    #[test]
    fn configs_are_validated() {
        assert!(ClusterConfig::default().validate().is_ok());
        let bad = ClusterConfig {
            voxel: 0.0,
            ..Default::default()
        };
        assert!(
            matches!(bad.validate(), Err(crate::VisionError::Config(s)) if s.contains("voxel"))
        );
        let bad = ClusterConfig {
            min_pole_height: 0.1,
            ..Default::default()
        };
        assert!(bad.validate().is_err());
        for bad in [
            ClusterConfig {
                dense_points: 0,
                ..Default::default()
            },
            ClusterConfig {
                occlusion_margin: -0.1,
                ..Default::default()
            },
        ] {
            assert!(bad.validate().is_err());
        }
    }
}
