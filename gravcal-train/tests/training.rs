//! Training on synthetic datasets: the loss goes down, the seed fixes the weights, int8 tracks
//! f32 on a trained model, and a whole run writes a loadable model directory.

use gravcal_host::dataset::{Dataset, Split};
use gravcal_train::data::Frames;
use gravcal_train::export::{
    calibration_samples, deployable_weights, int8_parity, load_model_dir, quantize_int8,
};
use gravcal_train::recalibrate::recalibrate;
use gravcal_train::requantize::requantize;
use gravcal_train::run::{RunArgs, run};
use gravcal_train::train::{TrainConfig, TrainOutcome, train};

fn cfg(epochs: usize, seed: u64, hidden: (usize, usize, usize)) -> TrainConfig {
    TrainConfig {
        epochs,
        lr_heads: 1e-3,
        seed,
        hidden: Some(hidden),
        ..TrainConfig::default()
    }
}

/// The synthetic dataset of the short runs (10 sessions of 40 frames, 64 features); the
/// folder lives as long as the returned guard.
fn tiny_dataset() -> (tempfile::TempDir, Dataset) {
    let dir = tempfile::tempdir().unwrap();
    gravcal_train::synthetic::make_dataset(dir.path(), 10, 40, 64, 1).unwrap();
    let ds = Dataset::open(dir.path(), None).unwrap();
    (dir, ds)
}

fn assert_val_loss_lowered(out: &TrainOutcome, what: &str) {
    let last = out.history.last().unwrap();
    assert!(
        last.val_loss < out.initial_val_loss,
        "{what}: val loss {} -> {}",
        out.initial_val_loss,
        last.val_loss
    );
}

#[test]
fn short_run_lowers_validation_loss_and_is_deterministic() {
    let (_dir, ds) = tiny_dataset();
    let c = cfg(2, 7, (16, 32, 32));
    let mut log = Vec::new();
    let a = train(&ds, &c, &mut log).unwrap();
    assert_val_loss_lowered(&a, "raw weights");
    let b = train(&ds, &c, &mut Vec::new()).unwrap();
    assert_eq!(a.weights.weights, b.weights.weights);
    assert_eq!(a.weights.bias, b.weights.bias);
    let d = train(&ds, &cfg(2, 8, (16, 32, 32)), &mut Vec::new()).unwrap();
    assert_ne!(a.weights.weights, d.weights.weights);
}

/// A short run with raw weights, then twice with `average` applied to its config: returns the
/// config, the raw run and the averaged one, having checked that the averaged run is
/// deterministic and finite.
fn raw_and_averaged(
    ds: &Dataset,
    epochs: usize,
    average: impl Fn(&mut TrainConfig),
) -> (TrainConfig, TrainOutcome, TrainOutcome) {
    let mut c = cfg(epochs, 7, (16, 32, 32));
    c.calibrate_gate = false;
    let raw = train(ds, &c, &mut Vec::new()).unwrap();
    average(&mut c);
    let a = train(ds, &c, &mut Vec::new()).unwrap();
    let b = train(ds, &c, &mut Vec::new()).unwrap();
    assert_eq!(a.weights.weights, b.weights.weights);
    assert!(a.weights.weights.iter().flatten().all(|w| w.is_finite()));
    (c, raw, a)
}

#[test]
fn weight_average_trains_deterministically_and_differs_from_the_raw_weights() {
    let (_dir, ds) = tiny_dataset();
    let (mut c, raw, a) = raw_and_averaged(&ds, 2, |c| c.ema = Some(0.99));
    assert_ne!(a.weights.weights, raw.weights.weights);
    assert_val_loss_lowered(&a, "averaged weights");
    for bad in [0.0, 1.0, -0.5, f64::NAN] {
        c.ema = Some(bad);
        let e = train(&ds, &c, &mut Vec::new()).unwrap_err().to_string();
        assert!(e.contains("ema decay"), "{e}");
    }
    c.ema = None;
    c.lambda_img = -1.0;
    let e = train(&ds, &c, &mut Vec::new()).unwrap_err().to_string();
    assert!(e.contains("lambda-img"), "{e}");
}

#[test]
fn swa_averages_from_its_epoch_on_and_leaves_training_itself_unchanged() {
    let (_dir, ds) = tiny_dataset();
    let (mut c, raw, a) = raw_and_averaged(&ds, 3, |c| c.swa_from = Some(2));
    assert_eq!(a.history.len(), 3);
    for (e, (s, r)) in a.history.iter().zip(&raw.history).enumerate() {
        // Training goes on from the raw weights: the same training loss at every epoch.
        assert_eq!(s.train_loss, r.train_loss, "epoch {}", e + 1);
        // Epoch 1 is judged with the raw weights, epochs 2-3 with the average.
        if e == 0 {
            assert_eq!(s.val_loss, r.val_loss);
        } else {
            assert_ne!(s.val_loss, r.val_loss, "epoch {}", e + 1);
        }
    }
    assert_val_loss_lowered(&a, "uniformly averaged weights");
    for (bad, ema) in [(0, None), (4, None), (2, Some(0.99))] {
        c.swa_from = Some(bad);
        c.ema = ema;
        let e = train(&ds, &c, &mut Vec::new()).unwrap_err().to_string();
        assert!(e.contains("swa-from"), "{e}");
    }
}

#[test]
fn stop_after_trains_the_first_epochs_of_the_full_schedule() {
    let (_dir, ds) = tiny_dataset();
    let mut c = cfg(4, 7, (16, 32, 32));
    c.calibrate_gate = false;
    let full = train(&ds, &c, &mut Vec::new()).unwrap();
    c.stop_after = Some(2);
    let stopped = train(&ds, &c, &mut Vec::new()).unwrap();
    assert_eq!(stopped.history.len(), 2);
    // The same learning rates and losses as the first two epochs of the 4-epoch run (not a
    // 2-epoch schedule, whose second epoch would start at a lower rate).
    for (a, b) in stopped.history.iter().zip(&full.history) {
        assert_eq!(
            (a.lr, a.train_loss, a.val_loss),
            (b.lr, b.train_loss, b.val_loss)
        );
    }
    let two = train(&ds, &cfg(2, 7, (16, 32, 32)), &mut Vec::new()).unwrap();
    assert_ne!(two.history[1].lr, stopped.history[1].lr);
    assert!(stopped.best_epoch <= 2);
    for bad in [0, 5] {
        c.stop_after = Some(bad);
        let e = train(&ds, &c, &mut Vec::new()).unwrap_err().to_string();
        assert!(e.contains("stop-after"), "{e}");
    }
    c.stop_after = None;
    for bad in [-1.0, f64::NAN, f64::INFINITY] {
        c.gate_margin_z = bad;
        let e = train(&ds, &c, &mut Vec::new()).unwrap_err().to_string();
        assert!(e.contains("gate-margin"), "{e}");
    }
}

#[test]
fn int8_tracks_f32_on_a_trained_model() {
    let dir = tempfile::tempdir().unwrap();
    gravcal_train::synthetic::make_dataset(dir.path(), 10, 150, 512, 2).unwrap();
    let ds = Dataset::open(dir.path(), None).unwrap();
    let mut c = cfg(4, 3, (32, 128, 256));
    c.calibrate_gate = false;
    let out = train(&ds, &c, &mut Vec::new()).unwrap();
    let w = deployable_weights(
        &out.weights,
        out.standardization.as_ref(),
        &out.calibration.chosen,
    );
    let raw_train = Frames::from_dataset(&ds, &ds.split_indices(Split::Train)).unwrap();
    let mut held = ds.split_indices(Split::Val);
    held.extend(ds.split_indices(Split::Test));
    let raw_held = Frames::from_dataset(&ds, &held).unwrap();
    // The export's quantization: FiLM equalization chosen on training frames, then scales.
    let (qb, q) = quantize_int8(&w, &calibration_samples(&raw_train, 512, 3)).unwrap();
    let fb = w.to_f32_blob().unwrap();
    let none = q.film_equalization.candidates[0];
    assert_eq!(none.alpha, 0.0);
    assert!(q.film_equalization.candidates.iter().all(|c| {
        c.int8_vs_f32.p99_deg
            >= q.film_equalization
                .candidates
                .iter()
                .find(|c| c.alpha == q.film_equalization.alpha)
                .unwrap()
                .int8_vs_f32
                .p99_deg
    }));
    let p = int8_parity(&fb, &qb, &calibration_samples(&raw_held, usize::MAX, 0)).unwrap();
    eprintln!("int8 vs f32 on {} held-out frames: {p:?}", p.n);
    assert!(p.n == raw_held.len());
    assert!(
        p.mean_deg <= 0.2 && p.p99_deg <= 1.0 && p.mean_abs_dtau <= 0.02,
        "{p:?}"
    );
    // The model learned something: far better than the prior on validation.
    let st = out.val.stats();
    assert!(st.fused.mean < st.prior.mean, "{st:?}");
}

/// A quiet 2-epoch run of small heads on `data` into `out`, 64 int8 calibration frames.
fn short_run(data: &std::path::Path, out: &std::path::Path, seed: u64) -> RunArgs {
    RunArgs {
        dataset: data.to_path_buf(),
        out: out.to_path_buf(),
        init: None,
        config: cfg(2, seed, (8, 16, 16)),
        calibration_frames: 64,
        command_line: "gravcal-train test".into(),
        echo: false,
        gate_from: Vec::new(),
        fusion_from: Vec::new(),
    }
}

#[test]
fn a_run_writes_a_model_dir_that_loads_and_fine_tunes() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    gravcal_train::synthetic::make_dataset(&data, 8, 30, 48, 4).unwrap();
    let out = dir.path().join("model");
    let args = short_run(&data, &out, 1);
    let m = run(&args).unwrap();
    assert!(
        !out.join("heads_f32.gchd").exists(),
        "derived from the weights on load"
    );
    for f in [
        "weights.safetensors",
        "heads_int8.gchd",
        "manifest.json",
        "train_log.csv",
        "train.log",
        "curves.png",
    ] {
        assert!(out.join(f).is_file(), "{f}");
    }
    assert_eq!(
        m.data.train_frames + m.data.val_frames + m.data.test_frames,
        240
    );
    let csv = std::fs::read_to_string(out.join("train_log.csv")).unwrap();
    assert_eq!(csv.lines().count(), 3);
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(json["backbone"]["id"], "synthetic");
    // The scenes of each split are recorded, and no scene is in two splits.
    let scenes =
        |k: &str| -> Vec<String> { serde_json::from_value(json["data"][k].clone()).unwrap() };
    let (tr, va, te) = (
        scenes("train_scenes"),
        scenes("val_scenes"),
        scenes("test_scenes"),
    );
    assert!(!tr.is_empty() && !va.is_empty(), "{:?}", json["data"]);
    for s in &tr {
        assert!(!va.contains(s) && !te.contains(s), "{s} in two splits");
    }
    assert_eq!(json["dims"]["features"], 48);
    assert_eq!(
        json["validation"]["by_prior_error"]
            .as_array()
            .unwrap()
            .len(),
        6
    );
    // The gate calibration's good-prior bins meet its margin, and the leave-one-scene-out
    // check, when there are enough validation scenes, scores every validation frame once.
    let cal = &json["gate_calibration"];
    for b in cal["good_prior_bins"].as_array().unwrap() {
        assert!(b["upper_deg"].as_f64().unwrap() <= 1e-3, "{b}");
        assert!(
            b["upper_deg"].as_f64() >= b["mean_diff_deg"].as_f64(),
            "{b}"
        );
    }
    match va.len() {
        n if n >= 3 => {
            let o = &cal["out_of_scene"];
            assert_eq!(o["scenes"], n);
            let frames: u64 = o["bins"]
                .as_array()
                .unwrap()
                .iter()
                .map(|b| b["n"].as_u64().unwrap())
                .sum();
            assert_eq!(frames as usize, m.data.val_frames);
        }
        _ => assert!(cal["out_of_scene"].is_null(), "{cal}"),
    }
    let loaded = load_model_dir(&out).unwrap();
    assert_eq!(loaded.weights.dims.features, 48);

    // Group II: start from it, 2 epochs on the first 50 training frames.
    let ft = dir.path().join("ft");
    let mut a2 = args.clone();
    a2.out = ft.clone();
    a2.init = Some(out.clone());
    a2.config.finetune_frames = Some(50);
    let m2 = run(&a2).unwrap();
    assert_eq!(m2.data.train_frames, 50);
    assert!(!m2.standardization_folded);
    load_model_dir(&ft).unwrap();

    // Requantizing from the same dataset reproduces the export's int8 blob exactly.
    let rq = dir.path().join("rq");
    let r = requantize(&out, &data, &rq, 64, "gravcal-train --requantize test").unwrap();
    assert_eq!(
        r.int8_blob,
        std::fs::read(out.join("heads_int8.gchd")).unwrap()
    );
    let rq_json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(rq.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(rq_json["quantization"], json["quantization"]);
    assert_eq!(rq_json["int8_vs_f32"], json["int8_vs_f32"]);
    assert_eq!(r.manifest["requantized"]["calibration_frames"], 64);
    for f in ["weights.safetensors", "train_log.csv", "curves.png"] {
        assert_eq!(
            std::fs::read(rq.join(f)).unwrap(),
            std::fs::read(out.join(f)).unwrap(),
            "{f} copied"
        );
    }
    load_model_dir(&rq).unwrap();
    // Features of another backbone are refused, naming the command that builds the right ones,
    // and nothing is written.
    let other = dir.path().join("other");
    gravcal_train::synthetic::make_dataset(&other, 8, 30, 32, 4).unwrap();
    let e = requantize(&out, &other, &dir.path().join("rq2"), 64, "x")
        .unwrap_err()
        .to_string();
    assert!(e.contains("gravcal dataset build --backbone"), "{e}");
    assert!(!dir.path().join("rq2").exists());

    // Broken inputs: typed errors naming the file.
    std::fs::write(out.join("weights.safetensors"), b"junk").unwrap();
    let e = load_model_dir(&out).unwrap_err().to_string();
    assert!(e.contains("weights.safetensors"), "{e}");
    let mut a3 = args.clone();
    a3.dataset = dir.path().join("nope");
    let e = run(&a3).unwrap_err().to_string();
    assert!(e.contains("dataset.json"), "{e}");
}

fn read_manifest(dir: &std::path::Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("manifest.json")).unwrap()).unwrap()
}

#[test]
fn recalibrating_a_model_refits_its_gate_on_top_of_the_folded_one() {
    use gravcal_nostd::blob::LayerId;
    use gravcal_train::gate_calibration::{GateCalibration, SLACK_DEG};
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    gravcal_train::synthetic::make_dataset(&data, 15, 30, 32, 6).unwrap();
    let out = dir.path().join("model");
    run(&short_run(&data, &out, 3)).unwrap();
    let json = read_manifest(&out);
    let old = load_model_dir(&out).unwrap().weights;
    let previous: GateCalibration =
        serde_json::from_value(json["gate_calibration"]["chosen"].clone()).unwrap();

    let mut fits = Vec::new();
    for (name, z) in [("loose", 0.0), ("strict", 1e6)] {
        let to = dir.path().join(name);
        let r = recalibrate(&out, &data, &to, z, 64, "gravcal-train --recalibrate test").unwrap();
        let m = read_manifest(&to);
        assert_eq!(m, r.manifest);
        // Before refitting, the folded model scores on the validation split what its export
        // said it scored there.
        let before = m["recalibrated"]["validation_before"]["variants"]["fused"]["mean"]
            .as_f64()
            .unwrap();
        let exported = json["validation"]["variants"]["fused"]["mean"]
            .as_f64()
            .unwrap();
        assert!((before - exported).abs() < 1e-3, "{before} vs {exported}");
        assert!((r.fit.before_mean_deg - before).abs() < 1e-9);
        assert_eq!(
            m["recalibrated"]["previous"]["validation"],
            json["validation"]
        );
        assert_eq!(m["recalibrated"]["previous"]["test"], json["test"]);
        // The chosen setting meets the margin, is what the manifest's validation now shows, and
        // composes with the earlier one.
        if r.fit.chosen != GateCalibration::PRIOR_ONLY {
            for b in r.fit.good_prior_bins.iter() {
                assert!(b.upper_deg <= SLACK_DEG, "{b:?}");
            }
        }
        assert!(r.fit.after_mean_deg.is_finite());
        let after = m["validation"]["variants"]["fused"]["mean"]
            .as_f64()
            .unwrap();
        assert!((after - r.fit.after_mean_deg).abs() < 1e-9);
        assert!(r.fit.after_mean_deg <= r.fit.before_mean_deg || !r.fit.identity_feasible);
        let composed: GateCalibration =
            serde_json::from_value(m["gate_calibration"]["chosen"].clone()).unwrap();
        assert_eq!(composed, previous.then(&r.fit.chosen));
        // The weights on disk are the old ones with the new setting folded into Corr2, and
        // nothing else changed.
        let new = load_model_dir(&to).unwrap().weights;
        assert_eq!(new, r.weights);
        let i = LayerId::Corr2 as usize;
        for l in 0..6 {
            if l != i {
                assert_eq!(new.weights[l], old.weights[l]);
                assert_eq!(new.bias[l], old.bias[l]);
            }
        }
        assert_eq!(new, r.fit.chosen.fold(&old));
        assert_eq!(
            std::fs::read(to.join("heads_int8.gchd")).unwrap(),
            r.int8_blob
        );
        assert!(
            m["int8_vs_f32"]["p99_deg"].is_number(),
            "{}",
            m["int8_vs_f32"]
        );
        assert!(m["test"]["variants"]["fused"]["n"].as_u64().unwrap() > 0);
        assert_eq!(m["recalibrated"]["int8_scales_from"], "train");
        if name == "strict" {
            // Only the prior itself meets a margin that large: fused is the prior.
            assert_eq!(r.fit.chosen, GateCalibration::PRIOR_ONLY);
            let prior = m["validation"]["variants"]["prior"]["mean"]
                .as_f64()
                .unwrap();
            assert!((after - prior).abs() < 1e-3, "{after} vs {prior}");
        }
        fits.push(r.fit);
    }
    // A stricter margin can only keep the gate as closed or more: not lower on validation.
    assert!(
        fits[0].after_mean_deg <= fits[1].after_mean_deg + 1e-9,
        "{fits:?}"
    );

    // A platform's own recordings, every session in the validation split: the int8 scales come
    // from those frames, there is no test split to score; --requantize needs training frames.
    let own = dir.path().join("own");
    gravcal_train::synthetic::make_dataset_split(
        &own,
        6,
        30,
        "pooled",
        &[32],
        9,
        gravcal_host::dataset::SplitSpec::All(Split::Val),
    )
    .unwrap();
    let r = recalibrate(&out, &own, &dir.path().join("own-model"), 1.645, 64, "x").unwrap();
    assert_eq!(r.manifest["recalibrated"]["int8_scales_from"], "validation");
    assert_eq!(r.manifest["recalibrated"]["validation_frames"], 180);
    assert!(r.manifest["test"].is_null());
    assert_eq!(r.manifest["recalibrated"]["previous"]["test"], json["test"]);
    load_model_dir(&dir.path().join("own-model")).unwrap();
    let e = requantize(&out, &own, &dir.path().join("rq-own"), 64, "x")
        .unwrap_err()
        .to_string();
    assert!(e.contains("no training frames"), "{e}");

    // In place; then bad inputs: typed errors, and nothing is written.
    let copy = dir.path().join("copy");
    recalibrate(&out, &data, &copy, 0.0, 64, "x").unwrap();
    std::fs::write(copy.join("README.md"), "# card\n").unwrap();
    recalibrate(&copy, &data, &copy, 1.645, 64, "x").unwrap();
    let twice = read_manifest(&copy);
    assert!(twice["recalibrated"]["previous"]["gate_calibration"].is_object());
    assert_eq!(twice["recalibrated"]["margin_z"], 1.645);
    assert_eq!(
        twice["recalibrated"]["previous"]["recalibrated"]["margin_z"],
        0.0
    );
    let card = std::fs::read_to_string(copy.join("README.md")).unwrap();
    assert!(
        card.starts_with("> **Gate recalibrated**") && card.ends_with("# card\n"),
        "{card}"
    );
    let e = recalibrate(&out, &data, &dir.path().join("nan"), f64::NAN, 64, "x")
        .unwrap_err()
        .to_string();
    assert!(e.contains("gate-margin"), "{e}");
    let other = dir.path().join("other");
    gravcal_train::synthetic::make_dataset(&other, 8, 30, 16, 4).unwrap();
    let e = recalibrate(&out, &other, &dir.path().join("bad"), 0.0, 64, "x")
        .unwrap_err()
        .to_string();
    assert!(e.contains("gravcal dataset build --backbone"), "{e}");
    assert!(!dir.path().join("nan").exists() && !dir.path().join("bad").exists());
}

#[test]
fn out_of_fold_runs_predict_each_training_scene_once_and_the_gate_is_fitted_on_them() {
    use gravcal_train::gate_calibration::{MARGIN_Z, fit_with_margin};
    use gravcal_train::out_of_fold::{Fold, PREDICTIONS_FILE, read_predictions};
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    gravcal_train::synthetic::make_dataset(&data, 15, 20, 32, 4).unwrap();
    let ds = Dataset::open(&data, None).unwrap();
    let sessions_of = |split: Split| -> std::collections::BTreeSet<String> {
        ds.split_indices(split)
            .into_iter()
            .map(|i| ds.rows[i].session.clone())
            .collect()
    };
    let train_frames = ds.split_indices(Split::Train).len();
    let args = |out: &str, config: TrainConfig, gate_from: Vec<std::path::PathBuf>| RunArgs {
        dataset: data.clone(),
        out: dir.path().join(out),
        init: None,
        config,
        calibration_frames: 64,
        command_line: "gravcal-train test".into(),
        echo: false,
        gate_from,
        fusion_from: Vec::new(),
    };
    let mut files = Vec::new();
    for k in 1..=3 {
        let config = TrainConfig {
            hold_out_fold: Some(Fold { k, n: 3 }),
            ..cfg(2, 1, (8, 16, 16))
        };
        let m = run(&args(&format!("fold{k}"), config, Vec::new())).unwrap();
        let file = dir.path().join(format!("fold{k}")).join(PREDICTIONS_FILE);
        let p = read_predictions(std::slice::from_ref(&file)).unwrap();
        // The held-out fold took the test split's place and was not trained on.
        assert_eq!(m.data.train_frames + p.frames.len(), train_frames);
        assert_eq!(m.data.test_frames, p.frames.len());
        files.push(file);
    }
    // Together the folds predict every training frame once, and nothing else.
    let p = read_predictions(&files).unwrap();
    assert_eq!(p.frames.len(), train_frames);
    let predicted: std::collections::BTreeSet<String> = p.frames.session.iter().cloned().collect();
    assert_eq!(predicted, sessions_of(Split::Train));

    // The final model trains on every training scene and fits its gate on the predictions.
    let m = run(&args("final", cfg(2, 1, (8, 16, 16)), files.clone())).unwrap();
    assert_eq!(m.data.train_frames, train_frames);
    let want = fit_with_margin(&p.frames, &p.raw, MARGIN_Z);
    assert_eq!(m.gate_calibration.chosen, want.chosen);
    assert_eq!(m.gate_calibration.before_mean_deg, want.before_mean_deg);
    let json: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("final/manifest.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(json["training"]["gate_from"]["frames"], train_frames);
    assert_eq!(
        json["training"]["gate_from"]["files"]
            .as_array()
            .unwrap()
            .len(),
        3
    );

    // Predictions of a validation scene are refused: the gate would be judged where it was fitted.
    let val = sessions_of(Split::Val).into_iter().next().unwrap();
    let first = p.frames.session[0].clone();
    let text = std::fs::read_to_string(&files[0]).unwrap();
    let leaked = dir.path().join("leaked.csv");
    std::fs::write(
        &leaked,
        text.replace(&format!("\n{first},"), &format!("\n{val},")),
    )
    .unwrap();
    let e = run(&args("leak", cfg(1, 1, (8, 16, 16)), vec![leaked])).unwrap_err();
    assert!(e.to_string().contains("validation scenes"), "{e}");
    assert!(!dir.path().join("leak").exists(), "nothing written");

    // Second stage: the final model's gate and correction trained on the out-of-fold image
    // estimates; its image head is not touched, the correction side is.
    use gravcal_nostd::blob::LayerId;
    let fusion = |out: &str, files: Vec<std::path::PathBuf>| RunArgs {
        init: Some(dir.path().join("final")),
        fusion_from: files,
        ..args(out, cfg(2, 1, (8, 16, 16)), Vec::new())
    };
    let m = run(&fusion("fusion", files.clone())).unwrap();
    assert_eq!(m.data.train_frames, train_frames);
    let before = gravcal_train::export::load_model_dir(&dir.path().join("final"))
        .unwrap()
        .weights;
    let weights_of = |out: &str| {
        gravcal_train::export::load_model_dir(&dir.path().join(out))
            .unwrap()
            .weights
    };
    // `frozen` layers as in the final model, `trained` ones changed.
    let check_layers = |out: &str, frozen: &[LayerId], trained: LayerId| {
        let w = weights_of(out);
        for &l in frozen {
            assert_eq!(w.weights[l as usize], before.weights[l as usize], "{l:?}");
            assert_eq!(w.bias[l as usize], before.bias[l as usize], "{l:?}");
        }
        assert_ne!(
            w.weights[trained as usize],
            before.weights[trained as usize]
        );
        w
    };
    let after = check_layers("fusion", &[LayerId::Img1, LayerId::Img2], LayerId::Corr1);
    let json: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("fusion/manifest.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(json["training"]["fusion_from"]["frames"], train_frames);
    assert!(json["training"]["gate_from"].is_null());
    // Deterministic.
    run(&fusion("fusion2", files.clone())).unwrap();
    assert_eq!(weights_of("fusion2").weights, after.weights);
    // Only the output layer: PriorMLP and the first correction layer stay as they were too.
    let out_only = RunArgs {
        config: TrainConfig {
            fusion_layers: gravcal_train::out_of_fold::FusionLayers::Output,
            ..cfg(2, 1, (8, 16, 16))
        },
        ..fusion("output", files.clone())
    };
    run(&out_only).unwrap();
    use LayerId::{Corr1, Corr2, Img1, Img2, Prior1, Prior2};
    check_layers("output", &[Prior1, Prior2, Corr1, Img1, Img2], Corr2);
    // A fold missing: training frames without an out-of-fold estimate, refused, nothing written.
    let e = run(&fusion("partial", files[..2].to_vec())).unwrap_err();
    assert!(e.to_string().contains("no out-of-fold prediction"), "{e}");
    assert!(!dir.path().join("partial").exists(), "nothing written");
    // Without a trained model to start from, refused.
    let e = run(&RunArgs {
        init: None,
        ..fusion("no-init", files.clone())
    })
    .unwrap_err();
    assert!(e.to_string().contains("--init"), "{e}");
}
