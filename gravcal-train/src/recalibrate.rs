//! `gravcal-train --recalibrate MODEL_DIR`: fits the gate calibration of a trained model again
//! on the validation split of a dataset, without training (e.g. on recordings of one's own
//! camera and IMU, or under another `--gate-margin`).
//!
//! The model's deployable weights (standardization and its earlier calibration folded in) run
//! over the validation frames; [`gate_calibration::fit_with_margin`] searches its grid
//! **relative to them** (the identity keeps the model as it is), and the chosen setting is
//! folded into `Corr2` once more. The manifest's `gate_calibration.chosen` becomes the
//! composition ([`GateCalibration::then`]) relative to the trained weights; what was there
//! before is kept under `recalibrated.previous`. A correction switched off before (`s_δ = 0`)
//! stays off: its rows are zero in the folded weights (and `gate_calibration.out_of_scene`'s
//! `folds_with_delta` then counts relative settings that keep those zero rows).
//!
//! The dataset holds **pooled features of the model's own backbone** (as for `--requantize`).
//! Its validation split fits the gate and replaces the manifest's `validation`; its test split
//! (if any) replaces `test` (otherwise `test` becomes null: the old numbers were of the old
//! gate); its train split calibrates the int8 activation scales of the new blob (a dataset
//! without one, e.g. a platform's own recordings all in the validation split: its validation
//! frames). An earlier `recalibrated` record moves under the new one's `previous`, and a model
//! card (`README.md`) gets a first line saying that its numbers are of the model before. The
//! model folder is replaced as a whole.

use crate::data::Frames;
use crate::error::TrainError;
use crate::export::{SplitMetrics, load_model_dir, safetensors_bytes};
use crate::gate_calibration::{self, CalibrationFit, GateCalibration};
use crate::metrics::{run_heads, score};
use crate::model::GravCalModel;
use crate::requantize::{
    INT8_FILE, as_written, int8_calibration_frames, int8_export, open_model_features,
    replace_model_files,
};
use burn::prelude::Device;
use gravcal_host::dataset::Split;
use gravcal_host::heads_blob::HeadsWeights;
use std::path::Path;

/// What a recalibration wrote.
#[derive(Clone, Debug)]
pub struct Recalibrated {
    /// The new `manifest.json`.
    pub manifest: serde_json::Value,
    /// The fit, relative to the model as it was.
    pub fit: CalibrationFit,
    /// The new deployable weights.
    pub weights: HeadsWeights,
    /// The new int8 blob.
    pub int8_blob: Vec<u8>,
}

/// Recalibrates `model`'s gate into `out` (which may be `model` itself) on `dataset`'s
/// validation split with the margin quantile `margin_z`; int8 from up to `calibration_frames`
/// training frames.
pub fn recalibrate(
    model: &Path,
    dataset: &Path,
    out: &Path,
    margin_z: f64,
    calibration_frames: usize,
    command_line: &str,
) -> Result<Recalibrated, TrainError> {
    if !(margin_z.is_finite() && margin_z >= 0.0) {
        return Err(TrainError::Config(format!(
            "gate-margin must be finite and >= 0, got {margin_z}"
        )));
    }
    let loaded = load_model_dir(model)?;
    let mut manifest = loaded.manifest;
    let w = loaded.weights;
    let ds = open_model_features(model, dataset, &manifest, &w, &Split::ALL)?;
    let val = Frames::from_dataset(&ds, &ds.split_indices(Split::Val))?;
    if val.is_empty() {
        return Err(TrainError::BadDataset {
            path: ds.root.clone(),
            message: "no validation frames to calibrate the gate on".into(),
        });
    }
    let test = Frames::from_dataset(&ds, &ds.split_indices(Split::Test))?;
    let lambda_img = manifest
        .pointer("/training/lambda_img")
        .and_then(|v| v.as_f64())
        .map_or(crate::loss::LAMBDA_IMG, |v| v as f32);
    let device = Device::flex();
    let heads = GravCalModel::from_weights(&w, &device);
    let raw = run_heads(&heads, &val, &device, 256, lambda_img);
    let fit = CalibrationFit {
        out_of_scene: gate_calibration::out_of_scene(&val, &raw, margin_z),
        ..gate_calibration::fit_with_margin(&val, &raw, margin_z)
    };
    let new_w = fit.chosen.fold(&w);
    let before = SplitMetrics::of(&score(&val, &raw, &GateCalibration::IDENTITY));
    let after = SplitMetrics::of(&score(&val, &raw, &fit.chosen));
    let test_metrics = (!test.is_empty()).then(|| {
        let raw = run_heads(&heads, &test, &device, 256, lambda_img);
        SplitMetrics::of(&score(&test, &raw, &fit.chosen))
    });
    let previous: GateCalibration = manifest
        .pointer("/gate_calibration/chosen")
        .and_then(|v| serde_json::from_value(v.clone()).ok())
        .unwrap_or(GateCalibration::IDENTITY);
    // The int8 activation scales come from the training frames; a platform's own recordings
    // may have none (every session in the validation split), and then from its validation
    // frames (scales need no labels, and these are the frames the model will see).
    let train = int8_calibration_frames(&ds, &manifest)?;
    let (scale_frames, scales_from) = if train.is_empty() {
        (&val, "validation")
    } else {
        (&train, "train")
    };
    let q = int8_export(&new_w, &manifest, scale_frames, &val, calibration_frames)?;
    let n_val_scenes = val.scene_ids().1;
    let record = serde_json::json!({
        "command_line": command_line,
        "dataset_backbone_sha256": ds.meta.backbone_sha256,
        "margin_z": margin_z,
        "validation_frames": val.len(),
        "validation_scenes": n_val_scenes,
        "test_frames": test.len(),
        "chosen_relative_to_previous": as_written(&fit.chosen)?,
        "previous": {
            "gate_calibration": manifest["gate_calibration"].take(),
            "validation": manifest["validation"].take(),
            "test": manifest["test"].take(),
            "int8_vs_f32": manifest["int8_vs_f32"].take(),
            "quantization": manifest["quantization"].take(),
            "recalibrated": manifest["recalibrated"].take(),
        },
        "validation_before": as_written(&before)?,
        "calibration_frames": q.calibration_frames,
        "int8_scales_from": scales_from,
    });
    let mut gate = as_written(&fit)?;
    gate["chosen"] = as_written(&previous.then(&fit.chosen))?;
    manifest["gate_calibration"] = gate;
    manifest["validation"] = as_written(&after)?;
    manifest["test"] = as_written(&test_metrics)?;
    manifest["quantization"] = q.quantization;
    manifest["int8_vs_f32"] = q.int8_vs_f32;
    manifest["recalibrated"] = record;
    let st = safetensors_bytes(&new_w)?;
    let mut files: Vec<(&str, &[u8])> = vec![("weights.safetensors", &st), (INT8_FILE, &q.blob)];
    // A folder of an older trainer may carry the f32 blob too: keep it equal to the weights.
    let f32_blob = new_w.to_f32_blob()?;
    if model.join(gravcal_host::model::HEADS_F32).is_file() {
        files.push((gravcal_host::model::HEADS_F32, &f32_blob));
    }
    let card_path = model.join(MODEL_CARD);
    let card = match std::fs::read_to_string(&card_path) {
        Ok(text) => Some(format!("{}{text}", card_note(&previous.then(&fit.chosen)))),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
        Err(e) => return Err(TrainError::io(&card_path, e)),
    };
    if let Some(card) = &card {
        files.push((MODEL_CARD, card.as_bytes()));
    }
    replace_model_files(model, out, &manifest, &files)?;
    Ok(Recalibrated {
        manifest,
        fit,
        weights: new_w,
        int8_blob: q.blob,
    })
}

/// The model card of a model folder.
const MODEL_CARD: &str = "README.md";

/// The line put before a recalibrated model's card.
fn card_note(chosen: &GateCalibration) -> String {
    format!(
        "> **Gate recalibrated** with `gravcal-train --recalibrate` (composed setting s_δ {}, \
         s_τ {}, b_τ {}): the numbers below are of the model before; `manifest.json` → \
         `recalibrated` has the new ones and the command.\n\n",
        chosen.delta_scale, chosen.tau_scale, chosen.tau_bias
    )
}
