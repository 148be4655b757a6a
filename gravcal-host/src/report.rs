//! An evaluation report directory: `metrics.json`, `predictions.csv`, `report.md` and two PNG
//! figures, each written atomically (temporary file, then rename; [`crate::atomic`]).
//!
//! Vectors in `predictions.csv` are gravity directions in the output camera frame (X right,
//! Y forward, Z up), as in [`FramePrediction`]; angles are degrees. A cell is empty where a
//! method gave no answer for the frame.
use std::fmt::Write as _;
use std::io;
use std::path::{Path, PathBuf};

use crate::eval_metrics::{
    FramePrediction, GateBin, Latency, Method, MethodMetrics, Metrics, MetricsError,
};
use crate::figures::{FigureError, encode_png, tau_vs_prior_error_chart, tilt_bin_chart};

/// Header of `predictions.csv`.
pub const PREDICTIONS_HEADER: [&str; 32] = [
    "frame_id",
    "session",
    "tilt_deg",
    "prior_err_deg",
    "nongravity_ratio",
    "tau",
    "gt_x",
    "gt_y",
    "gt_z",
    "prior_x",
    "prior_y",
    "prior_z",
    "fused_x",
    "fused_y",
    "fused_z",
    "img_x",
    "img_y",
    "img_z",
    "corr_x",
    "corr_y",
    "corr_z",
    "fused_int8_x",
    "fused_int8_y",
    "fused_int8_z",
    "vp_x",
    "vp_y",
    "vp_z",
    "img_spread_deg",
    "fused_vp_x",
    "fused_vp_y",
    "fused_vp_z",
    "vp_refined",
];

/// File names inside the report directory.
pub const METRICS_JSON: &str = "metrics.json";
/// Per-frame predictions.
pub const PREDICTIONS_CSV: &str = "predictions.csv";
/// The human-readable report.
pub const REPORT_MD: &str = "report.md";
/// Mean error per tilt bin per method (paper Figure 4).
pub const TILT_FIGURE_PNG: &str = "tilt_bins.png";
/// τ against the prior error.
pub const TAU_FIGURE_PNG: &str = "tau_vs_prior_error.png";

/// Why a report could not be written.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// The predictions are not valid.
    #[error(transparent)]
    Metrics(#[from] MetricsError),
    /// A latency that is negative or not finite.
    #[error("latency `{0}` must be finite and ≥ 0 ms")]
    Latency(&'static str),
    /// A figure could not be drawn.
    #[error(transparent)]
    Figure(#[from] FigureError),
    /// A file could not be written.
    #[error("{path}: {source}")]
    Io {
        /// The file (or directory).
        path: PathBuf,
        /// The cause.
        source: io::Error,
    },
}

fn io_at(path: &Path) -> impl FnOnce(io::Error) -> ReportError + '_ {
    move |source| ReportError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Computes the metrics of `frames` and writes the report into `dir` (created if missing).
/// `latency` is passed through to `metrics.json` and `report.md`. Returns the metrics.
pub fn write_report(
    dir: &Path,
    frames: &[FramePrediction],
    latency: Option<Latency>,
) -> Result<Metrics, ReportError> {
    let latency = latency.unwrap_or_default();
    for (name, v) in [("remap", latency.remap), ("backbone", latency.backbone)] {
        if v.is_some_and(|v| !(v.is_finite() && v >= 0.0)) {
            return Err(ReportError::Latency(name));
        }
    }
    let mut metrics = Metrics::compute(frames)?;
    metrics.latency_ms = latency;
    // Figures first: a drawing failure leaves no partial report behind.
    let tilt_png = encode_png(&tilt_bin_chart(&metrics)?)?;
    let tau_png = encode_png(&tau_vs_prior_error_chart(frames, &metrics)?)?;

    std::fs::create_dir_all(dir).map_err(io_at(dir))?;
    let path = dir.join(METRICS_JSON);
    crate::atomic::write_atomic(&path, |w| {
        serde_json::to_writer_pretty(&mut *w, &metrics)?;
        io::Write::write_all(w, b"\n")
    })
    .map_err(io_at(&path))?;
    let path = dir.join(PREDICTIONS_CSV);
    crate::atomic::write_atomic(&path, |w| write_predictions_csv(w, frames))
        .map_err(io_at(&path))?;
    let path = dir.join(REPORT_MD);
    let md = render_markdown(&metrics, frames);
    crate::atomic::write_atomic(&path, |w| io::Write::write_all(w, md.as_bytes()))
        .map_err(io_at(&path))?;
    for (name, bytes) in [(TILT_FIGURE_PNG, &tilt_png), (TAU_FIGURE_PNG, &tau_png)] {
        let path = dir.join(name);
        crate::atomic::write_atomic(&path, |w| io::Write::write_all(w, bytes))
            .map_err(io_at(&path))?;
    }
    Ok(metrics)
}

/// Writes `frames` as CSV with [`PREDICTIONS_HEADER`]; empty cells where a value is `None`.
pub fn write_predictions_csv<W: io::Write>(w: W, frames: &[FramePrediction]) -> io::Result<()> {
    let mut csv = csv::Writer::from_writer(w);
    csv.write_record(PREDICTIONS_HEADER)?;
    let num = |v: f64| v.to_string();
    let opt = |v: Option<f64>| v.map_or_else(String::new, num);
    for f in frames {
        let mut row = vec![
            f.frame_id.clone(),
            f.session.clone(),
            num(f.tilt_deg),
            num(f.prior_err_deg),
            num(f.nongravity_ratio),
            opt(f.tau),
        ];
        for v in [
            Some(f.gt),
            Some(f.prior),
            f.fused,
            f.img,
            f.corr,
            f.fused_int8,
            f.vp,
        ] {
            row.extend((0..3).map(|k| opt(v.map(|v| v[k]))));
        }
        row.push(opt(f.img_spread_deg));
        row.extend((0..3).map(|k| opt(f.fused_vp.map(|v| v[k]))));
        row.push(if f.fused_vp.is_some() {
            u8::from(f.vp_refined).to_string()
        } else {
            String::new()
        });
        csv.write_record(&row)?;
    }
    csv.flush()
}

fn cell(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "—".into(), |v| format!("{v:.digits$}"))
}

fn vs_prior_table(out: &mut String, name: &str, bins: &[crate::eval_metrics::FusedVsPriorBin]) {
    let _ = writeln!(
        out,
        "| Prior error (°) | Frames | Scenes | Prior | {name} | {name} − prior | SE (scenes) |"
    );
    let _ = writeln!(out, "|---|---:|---:|---:|---:|---:|---:|");
    for b in bins {
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} | {} | {} | {} |",
            b.label,
            b.count,
            b.scenes,
            cell(b.prior_mean, 2),
            cell(b.fused_mean, 2),
            cell(b.diff_mean, 2),
            cell(b.diff_se, 2)
        );
    }
    out.push('\n');
}

fn gate_table(out: &mut String, title: &str, first: &str, bins: &[GateBin]) {
    let _ = writeln!(out, "## {title}\n");
    let _ = writeln!(out, "| {first} | Frames | Frames with τ | Mean τ |");
    let _ = writeln!(out, "|---|---:|---:|---:|");
    for b in bins {
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} |",
            b.label,
            b.count,
            b.n_tau,
            cell(b.mean_tau, 3)
        );
    }
    out.push('\n');
}

/// The report as Markdown: Table 1, the tilt table, the gate tables, Spearman's ρ, int8 vs
/// f32, latency and the figures.
pub fn render_markdown(m: &Metrics, frames: &[FramePrediction]) -> String {
    let mut sessions: Vec<&str> = frames.iter().map(|f| f.session.as_str()).collect();
    sessions.sort_unstable();
    sessions.dedup();
    let mut out = String::new();
    let _ = writeln!(out, "# GravCal evaluation\n");
    let _ = writeln!(
        out,
        "{} frames from {} sessions. Angular errors in degrees, `atan2(|a×b|, a·b)` against \
         the gravity label, in the camera frame (X right, Y forward, Z up).\n",
        m.frames,
        sessions.len()
    );
    let _ = writeln!(out, "## Table 1: angular error (degrees)\n");
    let _ = writeln!(
        out,
        "| Method | Mean | Median | P90 | P95 | Frames | No answer |"
    );
    let _ = writeln!(out, "|---|---:|---:|---:|---:|---:|---:|");
    for method in Method::ALL {
        let s: &MethodMetrics = m.methods.get(method);
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} | {} | {} | {} |",
            method.label(),
            cell(s.mean, 2),
            cell(s.median, 2),
            cell(s.p90, 2),
            cell(s.p95, 2),
            s.n,
            s.missing
        );
    }
    out.push('\n');

    let _ = writeln!(out, "## Mean error (degrees) by tilt\n");
    let mut head = String::from("| Tilt | Frames |");
    let mut rule = String::from("|---|---:|");
    for method in Method::ALL {
        let _ = write!(head, " {} |", method.label());
        rule.push_str("---:|");
    }
    let _ = writeln!(out, "{head}\n{rule}");
    for b in &m.tilt_bins {
        let _ = write!(out, "| {:.0}-{:.0}° | {} |", b.lo_deg, b.hi_deg, b.count);
        for method in Method::ALL {
            let _ = write!(out, " {} |", cell(b.methods.get(method).mean, 2));
        }
        out.push('\n');
    }
    out.push('\n');

    let _ = writeln!(out, "## Fused vs IMU prior by prior error\n");
    let _ = writeln!(
        out,
        "Mean errors (°) of the frames with a fused answer; fused − prior with its standard error clustered by scene (frames of a scene are not independent).\n"
    );
    vs_prior_table(&mut out, "Fused", &m.fused_vs_prior_by_prior_error);
    if !m.fused_vp_vs_prior_by_prior_error.is_empty() {
        let ran = frames.iter().filter(|f| f.fused_vp.is_some()).count();
        let _ = writeln!(
            out,
            "## Fused + VP refinement vs IMU prior by prior error\n\nThe fused answer refined by \
             the vertical vanishing point searched near it (`gravcal_host::vp_refinement`); the \
             refinement answered on {} of {ran} frames and left the fused answer on the others.\n",
            m.vp_refined_frames
        );
        vs_prior_table(&mut out, "Fused + VP", &m.fused_vp_vs_prior_by_prior_error);
    }

    gate_table(
        &mut out,
        "Gate τ by IMU prior error",
        "Prior error (°)",
        &m.gate_by_prior_error,
    );
    gate_table(
        &mut out,
        "Gate τ by non-gravity ratio",
        "Non-gravity ratio r",
        &m.gate_by_nongravity_ratio,
    );
    let n_tau = frames.iter().filter(|f| f.tau.is_some()).count();
    let _ = writeln!(
        out,
        "Spearman rank correlation of τ with the prior error: {} ({} frames with τ).\n",
        cell(m.spearman_tau_prior_error, 3),
        n_tau
    );
    if let Some(rho) = m.spearman_img_spread_img_error {
        let n = frames.iter().filter(|f| f.img_spread_deg.is_some()).count();
        let _ = writeln!(
            out,
            "Spearman rank correlation of the image estimates' test-time augmentation spread \
             with the image-only error: {rho:.3} ({n} frames).\n"
        );
    }
    let q = &m.int8_vs_f32_deg;
    let _ = writeln!(out, "## int8 vs f32 heads\n");
    let _ = writeln!(
        out,
        "Angle between the fused outputs: mean {}°, P99 {}°, max {}° ({} frames with both).\n",
        cell(q.mean, 3),
        cell(q.p99, 3),
        cell(q.max, 3),
        q.n
    );
    let _ = writeln!(out, "## Latency per frame (ms)\n");
    let _ = writeln!(
        out,
        "Remap {}, backbone {}{}.\n",
        cell(m.latency_ms.remap, 2),
        cell(m.latency_ms.backbone, 2),
        if m.latency_ms.remap.is_none() && m.latency_ms.backbone.is_none() {
            " (not measured)"
        } else {
            ""
        }
    );
    let _ = writeln!(out, "## Figures\n");
    let _ = writeln!(out, "![Mean error by tilt]({TILT_FIGURE_PNG})\n");
    let _ = writeln!(out, "![Gate τ vs prior error]({TAU_FIGURE_PNG})");
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval_metrics::tests::tiny_set;

    #[test]
    fn report_round_trips() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("report");
        let latency = Latency {
            remap: Some(1.5),
            backbone: Some(12.25),
        };
        let m = write_report(&out, &tiny_set(), Some(latency)).unwrap();
        assert_eq!(m.frames, 5);
        // To look at the figures: GRAVCAL_KEEP_REPORT=/some/dir cargo test report_round_trips
        if let Some(keep) = std::env::var_os("GRAVCAL_KEEP_REPORT") {
            write_report(Path::new(&keep), &tiny_set(), Some(latency)).unwrap();
        }

        let json: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join(METRICS_JSON)).unwrap()).unwrap();
        assert_eq!(json["frames"], 5);
        for method in Method::ALL {
            for key in ["mean", "median", "p90", "p95", "n", "missing"] {
                assert!(
                    json["methods"][method.key()].get(key).is_some(),
                    "{} {key}",
                    method.key()
                );
            }
        }
        let close = |v: &serde_json::Value, x: f64| (v.as_f64().unwrap() - x).abs() < 1e-9;
        assert!(close(&json["methods"]["assume_upright"]["mean"], 64.0));
        assert!(close(&json["methods"]["assume_upright"]["p90"], 142.0));
        assert_eq!(json["methods"]["vp_estimator"]["missing"], 3);
        assert_eq!(json["tilt_bins"].as_array().unwrap().len(), 6);
        assert!(json["tilt_bins"][2]["methods"]["fused"]["mean"].is_null());
        assert_eq!(json["gate_by_prior_error"].as_array().unwrap().len(), 6);
        assert_eq!(
            json["gate_by_nongravity_ratio"].as_array().unwrap().len(),
            5
        );
        assert_eq!(json["gate_by_prior_error"][5]["label"], ">60");
        assert!(close(&json["spearman_tau_prior_error"], 0.4));
        assert!(close(&json["int8_vs_f32_deg"]["p99"], 0.99));
        assert!(json["int8_vs_f32_deg"].get("mean").is_some());
        assert!(close(&json["latency_ms"]["remap"], 1.5));
        assert!(close(&json["latency_ms"]["backbone"], 12.25));

        let mut rd = csv::Reader::from_path(out.join(PREDICTIONS_CSV)).unwrap();
        let header: Vec<String> = rd.headers().unwrap().iter().map(String::from).collect();
        assert_eq!(header, PREDICTIONS_HEADER);
        let rows: Vec<csv::StringRecord> = rd.records().map(Result::unwrap).collect();
        assert_eq!(rows.len(), 5);
        let col = |name: &str| PREDICTIONS_HEADER.iter().position(|h| *h == name).unwrap();
        assert_eq!(&rows[0][col("frame_id")], "a");
        assert_eq!(&rows[1][col("vp_x")], "", "frame b has no VP answer");
        assert_eq!(&rows[4][col("tau")], "");
        assert_eq!(&rows[4][col("fused_z")], "");
        let tilt: f64 = rows[2][col("tilt_deg")].parse().unwrap();
        assert!((tilt - 100.0).abs() < 1e-9);
        let gt_z: f64 = rows[4][col("gt_z")].parse().unwrap();
        assert_eq!(gt_z, -1.0);

        let md = std::fs::read_to_string(out.join(REPORT_MD)).unwrap();
        assert!(md.contains("| Assume Upright | 64.00 | 40.00 | 142.00 | 156.00 | 5 | 0 |"));
        assert!(md.contains("| VP estimator | 5.50 |"));
        assert!(md.contains("Spearman rank correlation of τ with the prior error: 0.400"));
        assert!(md.contains("Remap 1.50, backbone 12.25."));
        // Frame a: prior 5°, fused 2°, alone in its bin.
        assert!(
            md.contains("| <10 | 1 | 1 | 5.00 | 2.00 | -3.00 | — |"),
            "{md}"
        );
        assert_eq!(
            json["fused_vs_prior_by_prior_error"]
                .as_array()
                .unwrap()
                .len(),
            6
        );

        for name in [TILT_FIGURE_PNG, TAU_FIGURE_PNG] {
            let img = image::open(out.join(name)).unwrap().into_rgb8();
            assert!(img.width() > 500 && img.height() > 300);
            // Something besides the white background was drawn.
            let ink = img.pixels().filter(|p| p.0 != [255, 255, 255]).count();
            assert!(ink > 1000, "{name}: {ink} pixels drawn");
        }
        // No temporary files are left behind.
        let names: Vec<String> = std::fs::read_dir(&out)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names.len(), 5, "{names:?}");
    }

    #[test]
    fn the_tta_spread_is_written_and_ranked_against_the_image_error() {
        let mut frames = tiny_set();
        assert!(!render_markdown(&Metrics::compute(&frames).unwrap(), &frames).contains("spread"));
        // Spreads in the order of the frames' image-only errors: ρ = 1 over those with both.
        let mut by_err: Vec<(f64, usize)> = frames
            .iter()
            .enumerate()
            .filter_map(|(i, f)| Some((crate::predict::angle_deg(&f.img?, &f.gt), i)))
            .collect();
        by_err.sort_by(|a, b| a.0.total_cmp(&b.0));
        for (rank, (_, i)) in by_err.iter().enumerate() {
            frames[*i].img_spread_deg = Some(1.0 + rank as f64);
        }
        let m = Metrics::compute(&frames).unwrap();
        assert_eq!(m.spearman_img_spread_img_error, Some(1.0));
        let md = render_markdown(&m, &frames);
        assert!(
            md.contains("test-time augmentation spread with the image-only error: 1.000"),
            "{md}"
        );
        let mut csv = Vec::new();
        write_predictions_csv(&mut csv, &frames).unwrap();
        let text = String::from_utf8(csv).unwrap();
        let mut rd = csv::Reader::from_reader(text.as_bytes());
        let first = rd.records().next().unwrap().unwrap();
        let col = PREDICTIONS_HEADER
            .iter()
            .position(|h| *h == "img_spread_deg")
            .unwrap();
        assert_eq!(
            first[col],
            frames[0].img_spread_deg.unwrap().to_string(),
            "{first:?}"
        );
    }

    #[test]
    fn the_vp_refinement_is_scored_and_written() {
        use crate::eval_metrics::tests::at;
        let mut frames = tiny_set();
        // Without the refinement: no row of its own in the bins, empty cells.
        let m = Metrics::compute(&frames).unwrap();
        assert!(m.fused_vp_vs_prior_by_prior_error.is_empty());
        assert_eq!(m.methods.fused_vp_refined.n, 0);
        assert!(!render_markdown(&m, &frames).contains("VP refinement vs"));
        // With it on frames a-d: a refined to 1° (prior 5°), b-d keep their fused answer.
        for (i, f) in frames.iter_mut().enumerate().take(4) {
            f.fused_vp = f.fused;
            if i == 0 {
                f.fused_vp = Some(at(f.tilt_deg + 1.0));
                f.vp_refined = true;
            }
        }
        let m = Metrics::compute(&frames).unwrap();
        assert_eq!(m.vp_refined_frames, 1);
        let fv = &m.methods.fused_vp_refined;
        assert_eq!((fv.n, fv.missing), (4, 1));
        assert!(
            fv.mean
                .is_some_and(|v| (v - (1.0 + 4.0 + 6.0 + 1.0) / 4.0).abs() < 1e-9)
        );
        let b = &m.fused_vp_vs_prior_by_prior_error[0];
        assert_eq!(b.count, 1);
        assert!(b.diff_mean.is_some_and(|d| (d + 4.0).abs() < 1e-9), "{b:?}");
        let md = render_markdown(&m, &frames);
        assert!(
            md.contains("| Ours, fused + VP refinement | 3.00 |"),
            "{md}"
        );
        assert!(md.contains("answered on 1 of 4 frames"), "{md}");
        assert!(
            md.contains("| <10 | 1 | 1 | 5.00 | 1.00 | -4.00 | — |"),
            "{md}"
        );
        let mut csv = Vec::new();
        write_predictions_csv(&mut csv, &frames).unwrap();
        let mut rd = csv::Reader::from_reader(csv.as_slice());
        let rows: Vec<csv::StringRecord> = rd.records().map(Result::unwrap).collect();
        let col = |name: &str| PREDICTIONS_HEADER.iter().position(|h| *h == name).unwrap();
        assert_eq!(&rows[0][col("vp_refined")], "1");
        assert_eq!(&rows[1][col("vp_refined")], "0");
        assert_eq!(&rows[4][col("vp_refined")], "", "no refinement ran on e");
        assert_eq!(&rows[4][col("fused_vp_x")], "");
        // A non-finite refined vector is refused like any other.
        frames[1].fused_vp = Some([f64::NAN, 0.0, 1.0]);
        assert!(matches!(
            Metrics::compute(&frames),
            Err(MetricsError::BadVector {
                field: "fused_vp",
                ..
            })
        ));
    }

    #[test]
    fn bad_input_writes_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("r");
        assert!(matches!(
            write_report(&out, &[], None),
            Err(ReportError::Metrics(MetricsError::Empty))
        ));
        let bad = Latency {
            remap: Some(f64::NAN),
            backbone: None,
        };
        assert!(matches!(
            write_report(&out, &tiny_set(), Some(bad)),
            Err(ReportError::Latency("remap"))
        ));
        assert!(!out.exists());
        // Without latency: nulls in JSON, "not measured" in the report.
        let m = write_report(&out, &tiny_set(), None).unwrap();
        assert_eq!(m.latency_ms, Latency::default());
        let json: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join(METRICS_JSON)).unwrap()).unwrap();
        assert!(json["latency_ms"]["remap"].is_null());
        let md = std::fs::read_to_string(out.join(REPORT_MD)).unwrap();
        assert!(md.contains("(not measured)"));
    }
}
