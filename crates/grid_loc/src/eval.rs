//! Scoring fixes against the truth (`m7 eval grid_loc`).
//!
//! - `availability`: share of `down` frames with the body above [`AVAILABILITY_HEIGHT`] that
//!   gave a fix.
//! - position and yaw errors of the fixes (horizontal distance `[m]`, `[deg]`).
//! - `wrong_cell_fixes`: fixes farther than [`WRONG_CELL`] from the truth: the failure that
//!   matters most (a fix in the neighbouring cell).
//! - `coverage_95`: share of fixes whose 95 % ellipse (x, y) holds the truth.
//! - fused: the filter's horizontal error at every prediction step.

/// Frames with the body at least this high count in the availability `[m]`.
pub const AVAILABILITY_HEIGHT: f64 = 0.5;
/// A fix farther than this from the truth is in the wrong cell `[m]`.
pub const WRONG_CELL: f64 = 0.5;
/// χ² of 2 degrees of freedom at 95 % `[-]`.
pub const CHI2_2_95: f64 = 5.991_464_547_107_979;

/// One scored frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Row {
    /// Time `[s]`.
    pub t: f64,
    /// True body height above the floor `[m]`.
    pub height: f64,
    /// Whether a fix came (the rest NaN when not).
    pub fixed: bool,
    /// Reason code when not (`NoFix::code`), 0 with a fix.
    pub reason: u32,
    /// Horizontal error `[m]`.
    pub error: f64,
    /// Yaw error `[deg]`.
    pub yaw_error_deg: f64,
    /// Height error `[m]`.
    pub z_error: f64,
    /// Mahalanobis² of the horizontal error under the fix's covariance `[-]`.
    pub mahalanobis2: f64,
    /// The fix's horizontal standard deviation (largest axis) `[m]`.
    pub sigma: f64,
    /// The filter's horizontal error after the frame `[m]`.
    pub fused_error: f64,
    /// The filter's horizontal standard deviation (largest axis) after it `[m]`.
    pub fused_sigma: f64,
}

/// The scorer.
#[derive(Debug, Clone, Default)]
pub struct Scorer {
    /// Frames.
    pub rows: Vec<Row>,
    /// Fused horizontal errors `[m]`.
    pub fused: Vec<f64>,
}

/// The figures.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Figures {
    /// Frames scored `[-]`.
    pub frames: usize,
    /// Frames above [`AVAILABILITY_HEIGHT`] `[-]`.
    pub frames_above: usize,
    /// Fixes `[-]`.
    pub fixes: usize,
    /// Share of the frames above with a fix `[-]`.
    pub availability: f64,
    /// Median horizontal error of the fixes `[m]`.
    pub position_error_median_m: f64,
    /// 99th percentile `[m]`.
    pub position_error_p99_m: f64,
    /// Median absolute yaw error `[deg]`.
    pub yaw_error_median_deg: f64,
    /// Median absolute height error `[m]`.
    pub z_error_median_m: f64,
    /// Fixes farther than [`WRONG_CELL`] `[-]`.
    pub wrong_cell_fixes: usize,
    /// Share of fixes whose 95 % ellipse holds the truth `[-]`.
    pub coverage_95: f64,
    /// Median fused error `[m]`.
    pub fused_error_median_m: f64,
    /// 99th percentile of it `[m]`.
    pub fused_error_p99_m: f64,
    /// Largest fused error `[m]`.
    pub fused_error_max_m: f64,
    /// Fused samples `[-]`.
    pub fused_samples: usize,
}

fn quantile(v: &mut [f64], p: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    v[((v.len() - 1) as f64 * p).round() as usize]
}

impl Scorer {
    /// The figures over the rows with `lo < height ≤ hi` (all with `None`).
    pub fn figures(&self, band: Option<(f64, f64)>) -> Figures {
        let rows: Vec<&Row> = self
            .rows
            .iter()
            .filter(|r| band.is_none_or(|(lo, hi)| r.height > lo && r.height <= hi))
            .collect();
        let above: Vec<&&Row> = rows
            .iter()
            .filter(|r| r.height >= AVAILABILITY_HEIGHT)
            .collect();
        let fixes: Vec<&&Row> = rows.iter().filter(|r| r.fixed).collect();
        let mut e: Vec<f64> = fixes.iter().map(|r| r.error).collect();
        let mut y: Vec<f64> = fixes.iter().map(|r| r.yaw_error_deg.abs()).collect();
        let mut z: Vec<f64> = fixes.iter().map(|r| r.z_error.abs()).collect();
        let mut f = self.fused.clone();
        let covered = fixes.iter().filter(|r| r.mahalanobis2 <= CHI2_2_95).count();
        Figures {
            frames: rows.len(),
            frames_above: above.len(),
            fixes: fixes.len(),
            availability: if above.is_empty() {
                f64::NAN
            } else {
                above.iter().filter(|r| r.fixed).count() as f64 / above.len() as f64
            },
            position_error_median_m: quantile(&mut e, 0.5),
            position_error_p99_m: quantile(&mut e, 0.99),
            yaw_error_median_deg: quantile(&mut y, 0.5),
            z_error_median_m: quantile(&mut z, 0.5),
            wrong_cell_fixes: fixes.iter().filter(|r| r.error > WRONG_CELL).count(),
            coverage_95: if fixes.is_empty() {
                f64::NAN
            } else {
                covered as f64 / fixes.len() as f64
            },
            fused_error_median_m: quantile(&mut f, 0.5),
            fused_error_p99_m: quantile(&mut f, 0.99),
            fused_error_max_m: f.last().copied().unwrap_or(f64::NAN),
            fused_samples: f.len(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(height: f64, fixed: bool, error: f64, m2: f64) -> Row {
        Row {
            t: 0.0,
            height,
            fixed,
            reason: if fixed { 0 } else { 5 },
            error,
            yaw_error_deg: 0.1,
            z_error: 0.0,
            mahalanobis2: m2,
            sigma: 0.01,
            fused_error: 0.0,
            fused_sigma: 0.0,
        }
    }

    #[test]
    fn figures_count_what_they_say() {
        let s = Scorer {
            rows: vec![
                row(0.3, false, f64::NAN, f64::NAN), // below: not in the availability
                row(1.0, true, 0.01, 1.0),
                row(1.0, true, 0.02, 7.0),  // outside its 95 % ellipse
                row(2.0, true, 0.9, 900.0), // wrong cell
                row(2.0, false, f64::NAN, f64::NAN),
            ],
            fused: vec![0.01, 0.03, 0.02],
        };
        let f = s.figures(None);
        assert_eq!((f.frames, f.frames_above, f.fixes), (5, 4, 3));
        assert!((f.availability - 0.75).abs() < 1e-12);
        assert_eq!(f.wrong_cell_fixes, 1);
        assert!((f.coverage_95 - 1.0 / 3.0).abs() < 1e-12);
        assert_eq!(f.position_error_median_m, 0.02);
        assert_eq!(f.fused_error_median_m, 0.02);
        assert_eq!(f.fused_error_max_m, 0.03);
        let b = s.figures(Some((1.5, 3.0)));
        assert_eq!((b.frames, b.fixes, b.wrong_cell_fixes), (2, 1, 1));
    }
}
