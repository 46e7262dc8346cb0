//! Line evidence in a mono8 frame: ridges (the white grid lines) and valleys (the red and green
//! edge lines, darker than the floor in grey) along every `step`-th row and column.
//!
//! A pixel `c` is on a ridge when it is brighter by `min_contrast` than both samples `k`
//! pixels away along the scan (`c − max(a, b)`); a run of such pixels gives one point at its
//! contrast-weighted centre (sub-pixel across the line). `k` exceeds half the line's width
//! (from the height): a line crossing the scan at 30° or more has both samples on the floor;
//! flatter lines are the other scan's. Smooth glare and the floor's blotches change `a`, `b`
//! and `c` alike and do not fire; a robot body is wider than `2k` at the heights flown and
//! gives no ridge inside it; a run shorter than half the line's width is the floor's grain.

use vision::Frame;

/// Knobs of the scan.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScanConfig {
    /// Rows and columns scanned: every `step`-th `[px]` (1 ..= 32).
    pub step: usize,
    /// Least brightness of a ridge over both sides `[DN]` (1 ..= 255).
    pub min_contrast: u8,
    /// Least darkness of a valley under both sides `[DN]` (1 ..= 255).
    pub min_valley: u8,
    /// Longest run, in units of `k` (a bright area wider than this is no line) `[-]` (> 0).
    pub max_run: f32,
}

impl Default for ScanConfig {
    fn default() -> Self {
        ScanConfig {
            step: 4,
            min_contrast: 24,
            min_valley: 14,
            max_run: 3.0,
        }
    }
}

/// One point of line evidence.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinePoint {
    /// Pixel column `[px]` (sub-pixel along a row scan).
    pub u: f32,
    /// Pixel row `[px]` (sub-pixel along a column scan).
    pub v: f32,
    /// Peak contrast over the sides `[DN]`.
    pub contrast: f32,
    /// A valley (darker line: the red or green edge), not a ridge.
    pub valley: bool,
}

/// Scans `frame` (mono8) with half-window `k` `[px]`, appending the points to `out`.
pub fn scan(frame: &Frame<'_>, k: usize, cfg: &ScanConfig, out: &mut Vec<LinePoint>) {
    let (w, h, s) = (frame.width, frame.height, frame.stride);
    let px = frame.pixels;
    if frame.bpp != 1 || w <= 2 * k + 1 || h <= 2 * k + 1 || k == 0 {
        return;
    }
    let step = cfg.step.max(1);
    let max_run = (cfg.max_run * k as f32).max(2.0);
    let mut line = Vec::with_capacity(w.max(h));
    // Rows.
    for y in (step / 2..h).step_by(step) {
        line.clear();
        line.extend_from_slice(&px[y * s..y * s + w]);
        runs(&line, k, cfg, max_run, |t, c, valley| {
            out.push(LinePoint {
                u: t,
                v: y as f32,
                contrast: c,
                valley,
            })
        });
    }
    // Columns.
    for x in (step / 2..w).step_by(step) {
        line.clear();
        line.extend((0..h).map(|y| px[y * s + x]));
        runs(&line, k, cfg, max_run, |t, c, valley| {
            out.push(LinePoint {
                u: x as f32,
                v: t,
                contrast: c,
                valley,
            })
        });
    }
}

/// Ridge and valley runs of one scan line: `emit(centre [px], peak contrast [DN], valley)`.
fn runs(
    line: &[u8],
    k: usize,
    cfg: &ScanConfig,
    max_run: f32,
    mut emit: impl FnMut(f32, f32, bool),
) {
    let n = line.len();
    // (sum of d, sum of d·x, peak, length) of the open ridge and valley runs.
    let mut open = [(0f32, 0f32, 0f32, 0usize); 2];
    let thr = [cfg.min_contrast as i16, cfg.min_valley as i16];
    // A line is about k − 2 px wide (the half-window is its width plus 2): runs under half
    // that are the floor's grain (2 cm cells, 20 px at 0.35 m), not a line.
    let min_run = (k.saturating_sub(2) / 2).max(1);
    let mut close = |i: usize, open: &mut (f32, f32, f32, usize)| {
        if open.3 >= min_run && (open.3 as f32) <= max_run && open.0 > 0.0 {
            emit(open.1 / open.0, open.2, i == 1);
        }
        *open = (0.0, 0.0, 0.0, 0);
    };
    for x in k..n - k {
        let (a, b, c) = (line[x - k] as i16, line[x + k] as i16, line[x] as i16);
        let d = [c - a.max(b), a.min(b) - c];
        for i in 0..2 {
            if d[i] >= thr[i] {
                let o = &mut open[i];
                let v = (d[i] - thr[i] + 1) as f32;
                o.0 += v;
                o.1 += v * x as f32;
                o.2 = o.2.max(d[i] as f32);
                o.3 += 1;
            } else if open[i].3 > 0 {
                close(i, &mut open[i]);
            }
        }
    }
    for (i, o) in open.iter_mut().enumerate() {
        close(i, o);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_bright_band_gives_one_point_at_its_centre_and_a_dark_one_a_valley() {
        // 200 px: floor 100 DN, a white band 60..=69 (centre 64.5) at 200 DN, a dark band
        // 140..=145 (centre 142.5) at 70 DN, and a smooth ramp (glare) 20 DN over 40 px.
        let mut row: Vec<u8> = (0..200)
            .map(|x| (100.0 + 20.0 * ((x as f64 - 100.0) / 40.0).clamp(0.0, 1.0)) as u8)
            .collect();
        row[60..70].fill(200);
        row[140..146].fill(70);
        let mut got = Vec::new();
        runs(&row, 8, &ScanConfig::default(), 24.0, |t, c, v| {
            got.push((t, c, v))
        });
        assert_eq!(got.len(), 2, "{got:?}");
        let ridge = got.iter().find(|g| !g.2).unwrap();
        let valley = got.iter().find(|g| g.2).unwrap();
        assert!((ridge.0 - 64.5).abs() < 0.01, "{ridge:?}");
        assert!((valley.0 - 142.5).abs() < 0.6, "{valley:?}");
    }

    #[test]
    fn a_band_wider_than_the_run_limit_is_no_line() {
        let mut row = vec![100u8; 300];
        row[100..200].fill(200);
        let mut got = Vec::new();
        runs(&row, 8, &ScanConfig::default(), 24.0, |t, c, v| {
            got.push((t, c, v))
        });
        assert!(got.is_empty(), "{got:?}");
    }
}
