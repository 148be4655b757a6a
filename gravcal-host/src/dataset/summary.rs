//! `DATASET/summary.json`: how many frames each split has and what their IMU priors and tilts
//! look like (the paper's Table 1 "IMU prior" row and Table 2 bins), so a dataset can be
//! compared with the paper's before anything is trained on it.
use std::collections::BTreeMap;
use std::path::Path;

use serde::Serialize;

use super::format::{DatasetError, FrameRow, Split, write_json};
use crate::stats::ErrorStats;

/// Tilt bin edges, degrees (six 30° bins, as the paper's Figure 4).
pub const TILT_EDGES_DEG: [f64; 7] = [0.0, 30.0, 60.0, 90.0, 120.0, 150.0, 180.0];
/// Non-gravity-ratio bin edges (the paper's gate diagnostics).
pub const NONGRAVITY_EDGES: [f64; 6] = [0.0, 0.05, 0.10, 0.20, 0.50, f64::INFINITY];

/// Mean, median, P90, P95 in degrees.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Quantiles {
    /// Mean.
    pub mean: f64,
    /// Median.
    pub median: f64,
    /// 90th percentile.
    pub p90: f64,
    /// 95th percentile.
    pub p95: f64,
}

impl From<ErrorStats> for Quantiles {
    fn from(s: ErrorStats) -> Self {
        Self {
            mean: s.mean,
            median: s.median,
            p90: s.p90,
            p95: s.p95,
        }
    }
}

/// One histogram bin.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Bin {
    /// Lower edge.
    pub lo: f64,
    /// Upper edge (`null` in JSON when unbounded).
    pub hi: Option<f64>,
    /// Frames in the bin.
    pub frames: usize,
    /// Fraction of all frames.
    pub fraction: f64,
}

/// Statistics of a set of frames.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PartSummary {
    /// Frames.
    pub frames: usize,
    /// Sessions.
    pub sessions: usize,
    /// Prior error, degrees.
    pub prior_error_deg: Quantiles,
    /// Tilt histogram.
    pub tilt_histogram: Vec<Bin>,
    /// Histogram of `|r|`, the non-gravity ratio's magnitude.
    pub nongravity_ratio_histogram: Vec<Bin>,
}

/// The whole summary.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Summary {
    /// Frames in the dataset.
    pub frames: usize,
    /// Frames per split.
    pub frames_per_split: BTreeMap<String, usize>,
    /// Over all frames.
    pub prior_error_deg: Quantiles,
    /// Tilt histogram over all frames.
    pub tilt_histogram: Vec<Bin>,
    /// Non-gravity-ratio histogram over all frames.
    pub nongravity_ratio_histogram: Vec<Bin>,
    /// The same per split.
    pub splits: BTreeMap<String, PartSummary>,
}

fn histogram(values: impl Iterator<Item = f64>, edges: &[f64]) -> Vec<Bin> {
    let mut counts = vec![0usize; edges.len() - 1];
    let mut n = 0usize;
    for v in values {
        n += 1;
        // The last bin is closed on the right (180° belongs to 150-180°).
        let k = edges[1..]
            .iter()
            .position(|&hi| v < hi)
            .unwrap_or(edges.len() - 2);
        counts[k] += 1;
    }
    counts
        .into_iter()
        .enumerate()
        .map(|(k, c)| Bin {
            lo: edges[k],
            hi: edges[k + 1].is_finite().then_some(edges[k + 1]),
            frames: c,
            fraction: if n > 0 { c as f64 / n as f64 } else { 0.0 },
        })
        .collect()
}

/// Statistics of `rows`.
pub fn part_summary(rows: &[&FrameRow]) -> PartSummary {
    let errs: Vec<f64> = rows.iter().map(|r| r.prior_err_deg).collect();
    let sessions: std::collections::BTreeSet<&str> =
        rows.iter().map(|r| r.session.as_str()).collect();
    PartSummary {
        frames: rows.len(),
        sessions: sessions.len(),
        prior_error_deg: ErrorStats::of(&errs).into(),
        tilt_histogram: histogram(rows.iter().map(|r| r.tilt_deg), &TILT_EDGES_DEG),
        nongravity_ratio_histogram: histogram(
            rows.iter().map(|r| r.nongravity_ratio.abs()),
            &NONGRAVITY_EDGES,
        ),
    }
}

/// The summary of `rows` (the index).
pub fn summarize(rows: &[FrameRow]) -> Summary {
    let all: Vec<&FrameRow> = rows.iter().collect();
    let whole = part_summary(&all);
    let mut splits = BTreeMap::new();
    let mut frames_per_split = BTreeMap::new();
    for split in Split::ALL {
        let part: Vec<&FrameRow> = rows.iter().filter(|r| r.split == Some(split)).collect();
        frames_per_split.insert(split.name().to_string(), part.len());
        if !part.is_empty() {
            splits.insert(split.name().to_string(), part_summary(&part));
        }
    }
    Summary {
        frames: rows.len(),
        frames_per_split,
        prior_error_deg: whole.prior_error_deg,
        tilt_histogram: whole.tilt_histogram,
        nongravity_ratio_histogram: whole.nongravity_ratio_histogram,
        splits,
    }
}

/// File name of the dataset's figure (gravity directions, tilt and prior-error histograms).
pub const GRAVITY_FIGURE_PNG: &str = "gravity_distribution.png";

/// Writes `summary.json` and [`GRAVITY_FIGURE_PNG`] for `rows` (each atomically).
pub fn write_summary(dataset: &Path, rows: &[FrameRow]) -> Result<Summary, DatasetError> {
    let s = summarize(rows);
    let png_path = dataset.join(GRAVITY_FIGURE_PNG);
    let gravity: Vec<[f64; 3]> = rows.iter().map(|r| r.gt()).collect();
    let errs: Vec<f64> = rows.iter().map(|r| r.prior_err_deg).collect();
    let png = crate::figures::gravity_distribution_chart(&gravity, &errs)
        .and_then(|img| crate::figures::encode_png(&img))
        .map_err(|e| DatasetError::invalid(&png_path, e.to_string()))?;
    write_json(&dataset.join("summary.json"), &s)?;
    crate::atomic::write_atomic(&png_path, |w| std::io::Write::write_all(w, &png))
        .map_err(|e| DatasetError::io(&png_path, e))?;
    Ok(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_edges_are_half_open_and_last_bin_closed() {
        let h = histogram([0.0, 29.9, 30.0, 179.0, 180.0].into_iter(), &TILT_EDGES_DEG);
        let counts: Vec<usize> = h.iter().map(|b| b.frames).collect();
        assert_eq!(counts, vec![2, 1, 0, 0, 0, 2]);
        assert!((h[0].fraction - 0.4).abs() < 1e-12);
        let r = histogram([0.01, 0.7].into_iter(), &NONGRAVITY_EDGES);
        assert_eq!(r[4].hi, None);
        assert_eq!(r[4].frames, 1);
    }
}
