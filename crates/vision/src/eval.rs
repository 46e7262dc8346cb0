//! Scoring vision against truth (`m7 eval vision`, the tests): detections and the truth of each
//! frame in, the figures out. Pure; the caller renders (with the per-pixel id buffer)
//! and passes what each frame showed.
//!
//! # Plates
//! A frame's truth is every plate with pixels in its id buffer, with its visible fraction
//! (pixels over the whole disc's image area). Detections are matched to truth plates of their
//! colour, nearest first, within [`MATCH_RADIUS`]. A matched detection is a true positive
//! (whatever the plate's visible fraction), an unmatched one a false alarm.
//! - `plate_precision`: true positives over detections.
//! - `plate_recall`: truth plates at least half visible ([`RECALL_MIN_VISIBLE`]) within
//!   [`RECALL_RANGE`] of the camera that were matched, over all such plates.
//! - position errors: horizontal distance of matched detections from the plate's centre.
//!
//! # Obstacles
//! Truth is every pole with at least [`POLE_MIN_PIXELS`] pixels in each eye's id buffer of
//! the stereo pair (a pole only one eye sees cannot be triangulated); detections match poles within [`POLE_MATCH_RADIUS`] (horizontal, at floor level).
//! Recall is over poles within [`RECALL_RANGE`] (horizontal) of the camera.
//!
//! # Obstacles as published
//! The `vision` stage publishes the pair's poles and the colour cameras' poles of the same
//! instant merged ([`Scorer::merged_poles`], kind `merged_pole`): the same truth (the poles
//! both eyes see), matched against the union of both detectors' poles. Recall and the misses
//! within 3 m only: the colour cameras see poles outside the pair's view, so an unmatched
//! detection is no false alarm of this truth.

/// Largest distance of a detection from a truth plate it matches `[m]`.
pub const MATCH_RADIUS: f64 = 0.30;
/// Smallest visible fraction of a plate counted in the recall `[-]`.
pub const RECALL_MIN_VISIBLE: f64 = 0.5;
/// Range cut of the recall (plates: from the camera's centre; poles: horizontal) `[m]`.
pub const RECALL_RANGE: f64 = 6.0;
/// Largest distance of an obstacle detection from the pole it matches `[m]`.
pub const POLE_MATCH_RADIUS: f64 = 0.5;
/// Fewest pole pixels for a pole to count as seen `[px]`.
pub const POLE_MIN_PIXELS: u32 = 20;
/// Fewest pixels of a pole in a colour frame for it to count in the oblique recall `[px]`.
pub const OBLIQUE_MIN_PIXELS: u32 = 60;
/// Range bins of the per-distance breakdown `[m]`.
pub const RANGE_BINS: [f64; 5] = [2.0, 4.0, 6.0, 8.0, f64::INFINITY];

/// A truth plate of one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruthPlate {
    /// Robot id.
    pub robot: u32,
    /// `msgs::color`.
    pub color: u32,
    /// Plate centre, world ENU `[m]`.
    pub world: [f64; 3],
    /// Visible fraction `[-]`.
    pub visible: f64,
    /// Distance from the camera `[m]`.
    pub range: f64,
    /// Pixels in the id buffer `[px]`.
    pub pixels: u32,
}

/// A detection to score: colour and horizontal position.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scored {
    /// `msgs::color` (plates) or 0 (poles).
    pub color: u32,
    /// World ENU `[m]`.
    pub position: [f64; 2],
}

/// One truth object's outcome in one frame (the CSV's rows).
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    /// Frame time `[s]`.
    pub t: f64,
    /// Camera name.
    pub camera: String,
    /// `plate` or `pole`.
    pub kind: &'static str,
    /// Robot id (u32::MAX: a false alarm).
    pub robot: u32,
    /// Range `[m]` (NaN for a false alarm).
    pub range: f64,
    /// Visible fraction (plates; NaN for poles) `[-]`.
    pub visible: f64,
    /// Pixels of the object in the frame's id buffer (0 for a false alarm) `[px]`.
    pub pixels: u32,
    /// Counted in the recall.
    pub in_recall: bool,
    /// Matched by a detection.
    pub detected: bool,
    /// Horizontal error of the matching detection `[m]` (NaN when none).
    pub error: f64,
    /// The detection (matched or false), world ENU x, y `[m]`; NaN when none.
    pub position: [f64; 2],
}

impl Row {
    /// The row of a detection that matched nothing.
    fn false_alarm(t: f64, camera: &str, kind: &'static str, d: &Scored) -> Row {
        Row {
            t,
            camera: camera.to_string(),
            kind,
            robot: u32::MAX,
            range: f64::NAN,
            visible: f64::NAN,
            pixels: 0,
            in_recall: false,
            detected: false,
            error: f64::NAN,
            position: d.position,
        }
    }
}

/// Accumulates frames.
#[derive(Debug, Clone, Default)]
pub struct Scorer {
    /// Every row so far.
    pub rows: Vec<Row>,
    /// Plate frames scored, per camera name.
    pub plate_frames: Vec<(String, u64)>,
    /// Stereo pairs scored.
    pub stereo_frames: u64,
}

/// Greedy nearest matching of `dets` to `truth` (same colour, within `radius`): for each truth
/// object its detection's index and distance.
fn assign(truth: &[(u32, [f64; 2])], dets: &[Scored], radius: f64) -> Vec<Option<(usize, f64)>> {
    let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
    for (i, (c, p)) in truth.iter().enumerate() {
        for (j, d) in dets.iter().enumerate() {
            if d.color != *c {
                continue;
            }
            let e = (d.position[0] - p[0]).hypot(d.position[1] - p[1]);
            if e <= radius {
                pairs.push((e, i, j));
            }
        }
    }
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut out = vec![None; truth.len()];
    let mut used = vec![false; dets.len()];
    for (e, i, j) in pairs {
        if out[i].is_none() && !used[j] {
            out[i] = Some((j, e));
            used[j] = true;
        }
    }
    out
}

impl Scorer {
    /// Scores one colour frame of `camera` at `t` `[s]`.
    pub fn plates(&mut self, t: f64, camera: &str, truth: &[TruthPlate], dets: &[Scored]) {
        match self.plate_frames.iter_mut().find(|(c, _)| c == camera) {
            Some(c) => c.1 += 1,
            None => self.plate_frames.push((camera.to_string(), 1)),
        }
        let tp: Vec<_> = truth
            .iter()
            .map(|p| (p.color, [p.world[0], p.world[1]]))
            .collect();
        let m = assign(&tp, dets, MATCH_RADIUS);
        let mut used = vec![false; dets.len()];
        for (p, m) in truth.iter().zip(&m) {
            if let Some((j, _)) = m {
                used[*j] = true;
            }
            self.rows.push(Row {
                t,
                camera: camera.to_string(),
                kind: "plate",
                robot: p.robot,
                range: p.range,
                visible: p.visible,
                pixels: p.pixels,
                in_recall: p.visible >= RECALL_MIN_VISIBLE && p.range <= RECALL_RANGE,
                detected: m.is_some(),
                error: m.map_or(f64::NAN, |(_, e)| e),
                position: m.map_or([f64::NAN; 2], |(j, _)| dets[j].position),
            });
        }
        for (_, d) in dets.iter().enumerate().filter(|(j, _)| !used[*j]) {
            self.rows.push(Row::false_alarm(t, camera, "plate", d));
        }
    }

    /// Scores one stereo pair at `t` `[s]`: truth poles `(robot, floor xy [m], horizontal range
    /// [m], pixels [px], the fewer of the two eyes')` and the detections (colour 0).
    pub fn poles(&mut self, t: f64, truth: &[(u32, [f64; 2], f64, u32)], dets: &[Scored]) {
        self.stereo_frames += 1;
        self.pole_rows(t, "pole", truth, dets);
    }

    /// Scores the obstacles the stage publishes for one pair's instant: the pair's truth (as
    /// [`Self::poles`]) against the pair's and the colour cameras' poles together (kind
    /// `merged_pole`, no false alarms: see the module's notes).
    pub fn merged_poles(&mut self, t: f64, truth: &[(u32, [f64; 2], f64, u32)], dets: &[Scored]) {
        self.pole_rows(t, "merged_pole", truth, dets);
    }

    /// Scores another matcher's poles for one pair (kind `other_pole`: OpenCV's StereoBM
    /// through m7's points and clusters), exactly as [`Self::poles`] scores the pair's.
    pub fn other_poles(&mut self, t: f64, truth: &[(u32, [f64; 2], f64, u32)], dets: &[Scored]) {
        self.pole_rows(t, "other_pole", truth, dets);
    }

    fn pole_rows(
        &mut self,
        t: f64,
        kind: &'static str,
        truth: &[(u32, [f64; 2], f64, u32)],
        dets: &[Scored],
    ) {
        let seen: Vec<_> = truth.iter().filter(|p| p.3 >= POLE_MIN_PIXELS).collect();
        let tp: Vec<_> = seen.iter().map(|p| (0, p.1)).collect();
        let m = assign(&tp, dets, POLE_MATCH_RADIUS);
        let mut used = vec![false; dets.len()];
        for (p, m) in seen.iter().zip(&m) {
            if let Some((j, _)) = m {
                used[*j] = true;
            }
            self.rows.push(Row {
                t,
                camera: "stereo".into(),
                kind,
                robot: p.0,
                range: p.2,
                visible: f64::NAN,
                pixels: p.3,
                in_recall: p.2 <= RECALL_RANGE,
                detected: m.is_some(),
                error: m.map_or(f64::NAN, |(_, e)| e),
                position: m.map_or([f64::NAN; 2], |(j, _)| dets[j].position),
            });
        }
        // A detection near a pole too thin in the image to count is not a false alarm.
        for (j, d) in dets.iter().enumerate() {
            if used[j] || kind == "merged_pole" {
                continue;
            }
            let near_any = truth.iter().any(|p| {
                (d.position[0] - p.1[0]).hypot(d.position[1] - p.1[1]) <= POLE_MATCH_RADIUS
            });
            if !near_any {
                self.rows.push(Row::false_alarm(t, "stereo", kind, d));
            }
        }
    }

    /// Scores one colour frame's poles ([`crate::oblique`]) at `t` `[s]`: truth poles `(robot,
    /// floor xy [m], horizontal range [m], pole pixels [px], whether its foot is in view)`
    /// (kind `oblique_pole`; in the recall within [`RECALL_RANGE`] with the foot in view and
    /// at least [`OBLIQUE_MIN_PIXELS`]).
    pub fn oblique_poles(
        &mut self,
        t: f64,
        camera: &str,
        truth: &[(u32, [f64; 2], f64, u32, bool)],
        dets: &[Scored],
    ) {
        let tp: Vec<_> = truth.iter().map(|p| (0, p.1)).collect();
        let m = assign(&tp, dets, POLE_MATCH_RADIUS);
        let mut used = vec![false; dets.len()];
        for (p, m) in truth.iter().zip(&m) {
            if let Some((j, _)) = m {
                used[*j] = true;
            }
            self.rows.push(Row {
                t,
                camera: camera.to_string(),
                kind: "oblique_pole",
                robot: p.0,
                range: p.2,
                visible: if p.4 { 1.0 } else { 0.0 },
                pixels: p.3,
                in_recall: p.4 && p.3 >= OBLIQUE_MIN_PIXELS && p.2 <= RECALL_RANGE,
                detected: m.is_some(),
                error: m.map_or(f64::NAN, |(_, e)| e),
                position: m.map_or([f64::NAN; 2], |(j, _)| dets[j].position),
            });
        }
        for (_, d) in dets.iter().enumerate().filter(|(j, _)| !used[*j]) {
            self.rows
                .push(Row::false_alarm(t, camera, "oblique_pole", d));
        }
    }

    /// The figures over `rows` of one kind, optionally one camera.
    pub fn figures(&self, kind: &str, camera: Option<&str>, range: Option<(f64, f64)>) -> Figures {
        let rows: Vec<&Row> = self
            .rows
            .iter()
            .filter(|r| r.kind == kind && camera.is_none_or(|c| r.camera == c))
            .filter(|r| {
                range.is_none_or(|(lo, hi)| r.robot == u32::MAX || (r.range > lo && r.range <= hi))
            })
            .collect();
        let tp = rows.iter().filter(|r| r.detected).count();
        let fa = rows.iter().filter(|r| r.robot == u32::MAX).count();
        let rec: Vec<_> = rows.iter().filter(|r| r.in_recall).collect();
        let hit = rec.iter().filter(|r| r.detected).count();
        let mut err: Vec<f64> = rows
            .iter()
            .filter(|r| r.detected)
            .map(|r| r.error)
            .collect();
        err.sort_by(|a, b| a.total_cmp(b));
        let q = |p: f64| {
            if err.is_empty() {
                f64::NAN
            } else {
                err[((err.len() - 1) as f64 * p).round() as usize]
            }
        };
        let frames = if kind.ends_with("pole") && kind != "oblique_pole" {
            self.stereo_frames
        } else {
            self.plate_frames
                .iter()
                .filter(|(c, _)| camera.is_none_or(|x| x == c))
                .map(|(_, n)| n)
                .sum()
        };
        let inside3 = rows.iter().filter(|r| r.in_recall && r.range <= 3.0);
        let missed_inside_3m = inside3.filter(|r| !r.detected).count();
        Figures {
            detections: tp + fa,
            true_positives: tp,
            false_alarms: fa,
            frames,
            precision: if tp + fa > 0 {
                tp as f64 / (tp + fa) as f64
            } else {
                f64::NAN
            },
            recall_count: rec.len(),
            recall: if rec.is_empty() {
                f64::NAN
            } else {
                hit as f64 / rec.len() as f64
            },
            error_median: q(0.5),
            error_p95: q(0.95),
            false_alarms_per_frame: if frames > 0 {
                fa as f64 / frames as f64
            } else {
                f64::NAN
            },
            missed_inside_3m,
        }
    }
}

/// Scores of a set of rows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Figures {
    /// Detections scored `[-]`.
    pub detections: usize,
    /// Detections that matched `[-]`.
    pub true_positives: usize,
    /// Detections that did not `[-]`.
    pub false_alarms: usize,
    /// Frames `[-]`.
    pub frames: u64,
    /// `true_positives / detections` `[-]`.
    pub precision: f64,
    /// Truth objects counted in the recall `[-]`.
    pub recall_count: usize,
    /// Matched share of them `[-]`.
    pub recall: f64,
    /// Median horizontal error of matches `[m]`.
    pub error_median: f64,
    /// 95th percentile `[m]`.
    pub error_p95: f64,
    /// `false_alarms / frames` `[-]`.
    pub false_alarms_per_frame: f64,
    /// Objects in the recall within 3 m that were missed `[-]`.
    pub missed_inside_3m: usize,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn precision_recall_and_errors_count_what_they_say() {
        let mut s = Scorer::default();
        let truth = [
            TruthPlate {
                robot: 1,
                color: 1,
                world: [1.0, 1.0, 0.1],
                visible: 1.0,
                range: 3.0,
                pixels: 900,
            },
            TruthPlate {
                robot: 2,
                color: 2,
                world: [2.0, 1.0, 0.1],
                visible: 0.6,
                range: 5.0,
                pixels: 300,
            },
            // Hidden mostly: not in the recall, but a hit on it is no false alarm.
            TruthPlate {
                robot: 3,
                color: 1,
                world: [3.0, 1.0, 0.1],
                visible: 0.2,
                range: 3.0,
                pixels: 100,
            },
        ];
        let dets = [
            Scored {
                color: 1,
                position: [1.03, 1.04],
            },
            // Wrong colour near plate 2: a false alarm; plate 2 is missed.
            Scored {
                color: 1,
                position: [2.0, 1.0],
            },
            Scored {
                color: 1,
                position: [3.1, 1.0],
            },
        ];
        s.plates(0.0, "front", &truth, &dets);
        let f = s.figures("plate", None, None);
        assert_eq!(
            (f.true_positives, f.false_alarms, f.recall_count),
            (2, 1, 2)
        );
        assert!((f.precision - 2.0 / 3.0).abs() < 1e-12);
        assert!((f.recall - 0.5).abs() < 1e-12);
        assert!((f.error_median - 0.05).abs() < 1e-9 || (f.error_median - 0.1).abs() < 1e-9);
        assert_eq!(f.false_alarms_per_frame, 1.0);
    }

    /// The published obstacles: a pole the pair missed and a colour camera found counts as
    /// found; a colour camera's pole away from the pair's truth is no false alarm there, while
    /// the pair's own figures stay the pair's.
    #[test]
    fn published_poles_count_either_detector() {
        let mut s = Scorer::default();
        // (robot, floor xy, range, pixels): two poles inside 3 m, one far.
        let truth = [
            (1, [1.0, 1.0], 2.0, 200),
            (2, [3.0, 1.0], 2.5, 150),
            (3, [6.0, 1.0], 5.0, 80),
        ];
        let stereo = [Scored {
            color: 0,
            position: [1.1, 1.0],
        }];
        s.poles(0.0, &truth, &stereo);
        let mut all = stereo.to_vec();
        all.extend([
            Scored {
                color: 0,
                position: [3.05, 0.9],
            },
            Scored {
                color: 0,
                position: [-4.0, 9.0],
            },
        ]);
        s.merged_poles(0.0, &truth, &all);
        let p = s.figures("pole", None, None);
        assert_eq!(
            (p.true_positives, p.false_alarms, p.missed_inside_3m),
            (1, 0, 1)
        );
        assert!((p.recall - 1.0 / 3.0).abs() < 1e-12);
        let m = s.figures("merged_pole", None, None);
        assert_eq!(
            (m.true_positives, m.false_alarms, m.missed_inside_3m),
            (2, 0, 0)
        );
        assert!((m.recall - 2.0 / 3.0).abs() < 1e-12);
        assert_eq!((p.frames, m.frames), (1, 1));
        // Another matcher's false pole is its own, not the pair's.
        s.other_poles(
            0.0,
            &truth,
            &[Scored {
                color: 0,
                position: [-4.0, 9.0],
            }],
        );
        let o = s.figures("other_pole", None, None);
        assert_eq!((o.true_positives, o.false_alarms), (0, 1));
        assert_eq!(s.figures("pole", None, None).false_alarms, 0);
    }
}
