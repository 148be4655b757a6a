//! `gravcal-train --requantize MODEL_DIR`: writes a trained model's int8 blob again with the
//! current quantization (`export::quantize_int8`), without training: the float weights, the
//! f32 blob and the backbone tail are copied unchanged.
//!
//! The calibration frames come from the train split of a dataset of **pooled features from
//! the model's own backbone** (`gravcal dataset build --backbone $(gravcal backbone onnx-path
//! --model MODEL_DIR)`), drawn with the model's training seed; the int8-vs-f32 numbers in the
//! manifest are recomputed on its validation split. The model folder is replaced as a whole.

use crate::data::Frames;
use crate::error::TrainError;
use crate::export::{calibration_samples, int8_parity, load_model_dir, quantize_int8};
use gravcal_host::dataset::{Dataset, Split};
use std::io::Write;
use std::path::Path;

/// What a requantization wrote.
#[derive(Clone, Debug)]
pub struct Requantized {
    /// The new `manifest.json`.
    pub manifest: serde_json::Value,
    /// The new int8 blob.
    pub int8_blob: Vec<u8>,
}

/// Requantizes `model` into `out` (which may be `model` itself) from `dataset`'s train split,
/// with up to `calibration_frames` frames.
pub fn requantize(
    model: &Path,
    dataset: &Path,
    out: &Path,
    calibration_frames: usize,
    command_line: &str,
) -> Result<Requantized, TrainError> {
    let loaded = load_model_dir(model)?;
    let mut manifest = loaded.manifest;
    let w = loaded.weights;
    let ds = Dataset::open(dataset, Some(&[Split::Train, Split::Val]))?;
    let want = manifest
        .pointer("/backbone/sha256")
        .and_then(|v| v.as_str())
        .unwrap_or_default()
        .to_string();
    if ds.meta.backbone_sha256 != want || ds.meta.feature_shape != [w.dims.features] {
        return Err(TrainError::BadDataset {
            path: ds.root.clone(),
            message: format!(
                "features `{}` {:?} of backbone {} are not the pooled features of the model's \
                 backbone {want} (C = {}); build them with `gravcal dataset build --backbone \
                 $(gravcal backbone onnx-path --model {})`",
                ds.meta.feature_output,
                ds.meta.feature_shape,
                ds.meta.backbone_sha256,
                w.dims.features,
                model.display()
            ),
        });
    }
    let seed = manifest
        .pointer("/training/seed")
        .and_then(|v| v.as_u64())
        .unwrap_or(0);
    let mut train_idx = ds.split_indices(Split::Train);
    if let Some(n) = manifest
        .pointer("/training/finetune_frames")
        .and_then(|v| v.as_u64())
    {
        train_idx.truncate(n as usize);
    }
    let raw_train = Frames::from_dataset(&ds, &train_idx)?;
    if raw_train.is_empty() {
        return Err(TrainError::BadDataset {
            path: ds.root.clone(),
            message: "no training frames to calibrate on".into(),
        });
    }
    let raw_val = Frames::from_dataset(&ds, &ds.split_indices(Split::Val))?;
    let samples = calibration_samples(&raw_train, calibration_frames, seed);
    let (qb, quant) = quantize_int8(&w, &samples)?;
    let parity = if raw_val.is_empty() {
        None
    } else {
        Some(int8_parity(
            &w.to_f32_blob()?,
            &qb,
            &calibration_samples(&raw_val, usize::MAX, 1),
        )?)
    };
    let json = |e: serde_json::Error| TrainError::Config(e.to_string());
    manifest["quantization"] = as_written(&quant)?;
    manifest["int8_vs_f32"] = as_written(&parity)?;
    manifest["requantized"] = serde_json::json!({
        "command_line": command_line,
        "dataset_backbone_sha256": ds.meta.backbone_sha256,
        "calibration_frames": samples.len(),
        "validation_frames": raw_val.len(),
    });
    let text = serde_json::to_string_pretty(&manifest).map_err(json)?;
    // Read everything to keep before the folder is replaced (`out` may be `model`).
    let mut keep = Vec::new();
    for entry in std::fs::read_dir(model).map_err(|e| TrainError::io(model, e))? {
        let entry = entry.map_err(|e| TrainError::io(model, e))?;
        let name = entry.file_name();
        if !entry.file_type().is_ok_and(|t| t.is_file())
            || name == "heads_int8.gchd"
            || name == "manifest.json"
        {
            continue;
        }
        let bytes = std::fs::read(entry.path()).map_err(|e| TrainError::io(entry.path(), e))?;
        keep.push((name, bytes));
    }
    gravcal_host::atomic::replace_dir(out, |staging| -> Result<(), TrainError> {
        let put = |name: &std::ffi::OsStr, bytes: &[u8]| {
            let p = staging.join(name);
            std::fs::File::create(&p)
                .and_then(|mut f| f.write_all(bytes))
                .map_err(|e| TrainError::io(&p, e))
        };
        for (name, bytes) in &keep {
            put(name, bytes)?;
        }
        put("heads_int8.gchd".as_ref(), &qb)?;
        put("manifest.json".as_ref(), text.as_bytes())
    })?;
    Ok(Requantized {
        manifest,
        int8_blob: qb,
    })
}

/// `v` as JSON read back from its text, so f32 fields hold what the export's manifest holds
/// (their shortest f32 form, not the widened f64).
fn as_written<T: serde::Serialize>(v: &T) -> Result<serde_json::Value, TrainError> {
    let e = |e: serde_json::Error| TrainError::Config(e.to_string());
    serde_json::from_str(&serde_json::to_string(v).map_err(e)?).map_err(e)
}
