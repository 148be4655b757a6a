//! Simulate → dataset build → summary, end to end on a small synthetic-panorama scene with the
//! real backbone (issue 4's tiny CI run), plus resumption and bad recordings.
mod common;

use std::path::Path;

use gravcal_host::backbone::runtime::{Backbone, RuntimeOptions};
use gravcal_host::dataset::build::{BuildOptions, build};
use gravcal_host::dataset::{Dataset, FeatureDtype, Split, SplitSpec};
use gravcal_host::recording::{Format, PoseFrame};
use gravcal_host::recording_sim::{MotionPreset, RecordingSpec, simulate_recordings};
use gravcal_nostd::mahony::MahonySettings;

/// A 512×256 sRGB panorama: sky gradient, ground, and vertical posts of varying colour.
fn write_panorama(path: &Path, seed: u32) {
    let (w, h) = (512u32, 256u32);
    let img = image::RgbImage::from_fn(w, h, |x, y| {
        let post = (x / 8 + seed).is_multiple_of(5) && y > h / 3;
        if post {
            image::Rgb([(x % 200) as u8 + 40, 60, 30])
        } else if y < h / 2 {
            let t = (y * 255 / (h / 2)) as u8;
            image::Rgb([120 + t / 3, 160 + t / 4, 230])
        } else {
            image::Rgb([90, 80 + ((x * 7 + y * 3) % 40) as u8, 50])
        }
    });
    img.save(path).unwrap();
}

fn options(recordings: &Path, out: &Path) -> BuildOptions {
    BuildOptions {
        recordings: recordings.to_path_buf(),
        out: out.to_path_buf(),
        split: SplitSpec::All(Split::Train),
        seed: 1,
        pose_frame: PoseFrame::Arkit,
        dtype: FeatureDtype::F16,
        mahony: MahonySettings::default(),
        keep_splits: false,
    }
}

#[test]
fn simulate_build_summarize_resume() {
    let Some(onnx) = common::backbone() else {
        return;
    };
    let backbone = Backbone::load(&onnx, RuntimeOptions::default()).unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let panos = tmp.path().join("panos");
    std::fs::create_dir_all(&panos).unwrap();
    let pano_paths: Vec<_> = (0..2)
        .map(|k| {
            let p = panos.join(format!("scene{k}.png"));
            write_panorama(&p, k);
            p
        })
        .collect();
    let recs = tmp.path().join("recs");
    for format in [Format::Stray, Format::Euroc] {
        let spec = RecordingSpec {
            preset: MotionPreset::Mixed,
            format,
            width: 160,
            height: 120,
            frames: 20,
            duration_s: Some(60.0),
            supersample: 1,
            ..RecordingSpec::default()
        };
        let out = simulate_recordings(
            &pano_paths,
            &recs.join(format!("{format:?}")),
            2,
            7,
            &spec,
            &|_| {},
        )
        .unwrap()
        .sessions;
        assert!(
            out.iter().all(|o| matches!(o.result, Ok(Some(_)))),
            "{out:?}"
        );
    }
    // A broken recording beside the good ones: odometry without IMU.
    let broken = recs.join("Stray/broken-s1");
    std::fs::create_dir_all(broken.join("rgb")).unwrap();
    std::fs::write(broken.join("odometry.csv"), "timestamp, frame\n").unwrap();

    for format in ["Stray", "Euroc"] {
        let ds = tmp.path().join(format!("ds-{format}"));
        let opts = options(&recs.join(format), &ds);
        let report = build(&opts, &backbone, &mut |_, _, _| {}).unwrap();
        assert_eq!(report.built.len(), 2, "{report:?}");
        assert_eq!(report.frames, 40);
        if format == "Stray" {
            assert_eq!(report.failed.len(), 1);
            assert!(report.failed[0].recording.contains("broken"));
        }
        // Labels equal the simulator's VIO orientation (checked in the reader tests to 0.01°);
        // here: unit vectors, plausible priors, consistent tilt.
        let data = Dataset::open(&ds, None).unwrap();
        assert_eq!(data.rows.len(), 40);
        assert_eq!(data.meta.feature_shape, vec![1280]);
        for r in &data.rows {
            let g = gravcal_nostd::nalgebra::Vector3::from(r.gt());
            assert!((g.norm() - 1.0).abs() < 1e-9);
            assert!((gravcal_host::labels::tilt_deg(&g) - r.tilt_deg).abs() < 1e-6);
            assert!((0.0..=180.0).contains(&r.prior_err_deg));
        }
        // Features: a real ReLU6 backbone output, non-negative, not constant.
        let f = &data.features;
        assert!(f.iter().all(|v| (0.0..=6.01).contains(v)));
        assert!(data.feature(0) != data.feature(1));
        let summary: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(ds.join("summary.json")).unwrap())
                .unwrap();
        let mean = summary["prior_error_deg"]["mean"].as_f64().unwrap();
        assert!(mean > 0.05 && mean < 90.0, "prior error mean {mean}");
        for k in ["median", "p90", "p95"] {
            assert!(summary["prior_error_deg"][k].as_f64().is_some());
        }
        let tilt_total: f64 = summary["tilt_histogram"]
            .as_array()
            .unwrap()
            .iter()
            .map(|b| b["fraction"].as_f64().unwrap())
            .sum();
        assert!((tilt_total - 1.0).abs() < 1e-9);
        // The Figure-3 picture: a PNG that decodes at its drawn size.
        let fig = image::open(ds.join("gravity_distribution.png")).unwrap();
        assert_eq!((fig.width(), fig.height()), (1280, 470));

        // Resume: nothing recomputed; a session whose features were lost is rebuilt.
        let again = build(&opts, &backbone, &mut |_, _, _| {}).unwrap();
        assert_eq!((again.built.len(), again.skipped.len()), (0, 2));
        let first = &data.rows[0].session;
        std::fs::remove_file(ds.join("sessions").join(first).join("features.safetensors")).unwrap();
        let third = build(&opts, &backbone, &mut |_, _, _| {}).unwrap();
        assert_eq!(third.built, vec![first.clone()]);
        let rebuilt = Dataset::open(&ds, None).unwrap();
        assert_eq!(rebuilt.features, data.features, "rebuild is deterministic");

        // Continuing with --keep-splits: every session keeps its split whatever `--split` says
        // (it applies to new sessions only); without it the index follows `--split`.
        let keep = BuildOptions {
            split: SplitSpec::All(Split::Val),
            keep_splits: true,
            ..opts.clone()
        };
        build(&keep, &backbone, &mut |_, _, _| {}).unwrap();
        let kept = Dataset::open(&ds, None).unwrap();
        assert!(kept.rows.iter().all(|r| r.split == Some(Split::Train)));
        build(
            &BuildOptions {
                keep_splits: false,
                ..keep
            },
            &backbone,
            &mut |_, _, _| {},
        )
        .unwrap();
        let moved = Dataset::open(&ds, None).unwrap();
        assert!(moved.rows.iter().all(|r| r.split == Some(Split::Val)));
    }
}

/// `dataset build --features-at 14`: the activation after block 14 of Lite0, `[192, 7, 7]` per
/// frame, cached instead of the pooled feature (what fine-tuning blocks 15.. starts from).
#[test]
fn block_activations_are_cached_with_their_shape() {
    if common::backbone().is_none() {
        return;
    }
    let assets = gravcal_host::backbone::assets::Assets::from_env().unwrap();
    let onnx = assets.ensure_block_backbone(14, &mut |_| {}).unwrap();
    let backbone = Backbone::load(&onnx, RuntimeOptions::default()).unwrap();
    assert_eq!(backbone.feature_shape(), &[192, 7, 7]);
    let tmp = tempfile::tempdir().unwrap();
    let pano = tmp.path().join("scene.png");
    write_panorama(&pano, 3);
    let recs = tmp.path().join("recs");
    let spec = RecordingSpec {
        preset: MotionPreset::Handheld,
        format: Format::Stray,
        width: 160,
        height: 120,
        frames: 4,
        duration_s: Some(20.0),
        supersample: 1,
        ..RecordingSpec::default()
    };
    simulate_recordings(&[pano], &recs, 1, 2, &spec, &|_| {}).unwrap();
    let ds = tmp.path().join("ds");
    build(&options(&recs, &ds), &backbone, &mut |_, _, _| {}).unwrap();
    let data = Dataset::open(&ds, None).unwrap();
    assert_eq!(data.meta.feature_shape, vec![192, 7, 7]);
    assert_eq!(data.meta.feature_output, "block_14");
    assert_eq!(data.rows.len(), 4);
    let f = data.feature(0);
    assert_eq!(f.len(), 192 * 7 * 7);
    // A projection output (no activation): finite, signed, not constant.
    assert!(f.iter().all(|v| v.is_finite()));
    assert!(f.iter().any(|v| *v < 0.0) && f.iter().any(|v| *v > 0.0));
    // Asking again finds the written graph.
    assert_eq!(assets.ensure_block_backbone(14, &mut |_| {}).unwrap(), onnx);
}
