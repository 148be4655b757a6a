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
use gravcal_host::heads_blob::HeadsWeights;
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
    let ds = open_model_features(model, dataset, &manifest, &w, &[Split::Train, Split::Val])?;
    let raw_val = Frames::from_dataset(&ds, &ds.split_indices(Split::Val))?;
    let raw_train = int8_calibration_frames(&ds, &manifest)?;
    if raw_train.is_empty() {
        return Err(TrainError::BadDataset {
            path: ds.root.clone(),
            message: "no training frames to calibrate the int8 activation scales on".into(),
        });
    }
    let q = int8_export(&w, &manifest, &raw_train, &raw_val, calibration_frames)?;
    manifest["quantization"] = q.quantization;
    manifest["int8_vs_f32"] = q.int8_vs_f32;
    manifest["requantized"] = serde_json::json!({
        "command_line": command_line,
        "dataset_backbone_sha256": ds.meta.backbone_sha256,
        "calibration_frames": q.calibration_frames,
        "validation_frames": raw_val.len(),
    });
    replace_model_files(model, out, &manifest, &[(INT8_FILE, &q.blob)])?;
    Ok(Requantized {
        manifest,
        int8_blob: q.blob,
    })
}

/// The int8 blob file of a model folder.
pub(crate) const INT8_FILE: &str = "heads_int8.gchd";

/// Opens `dataset` (the `splits` of it) after checking that its features are the pooled
/// features of `model`'s own backbone (sha256 and `C` of `manifest` and `w`).
pub(crate) fn open_model_features(
    model: &Path,
    dataset: &Path,
    manifest: &serde_json::Value,
    w: &HeadsWeights,
    splits: &[Split],
) -> Result<Dataset, TrainError> {
    let ds = Dataset::open(dataset, Some(splits))?;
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
    Ok(ds)
}

/// An int8 blob of deployable weights and what the manifest says about it.
pub(crate) struct Int8Export {
    /// The blob.
    pub blob: Vec<u8>,
    /// `quantization` of the manifest.
    pub quantization: serde_json::Value,
    /// `int8_vs_f32` of the manifest (on `raw_val`; null when it is empty).
    pub int8_vs_f32: serde_json::Value,
    /// Frames the activation scales were calibrated on.
    pub calibration_frames: usize,
}

/// The frames of `ds`'s train split that calibrate a model's int8 activation scales: the
/// model's `--finetune-frames` first ones where it had that, all of them otherwise.
pub(crate) fn int8_calibration_frames(
    ds: &Dataset,
    manifest: &serde_json::Value,
) -> Result<Frames, TrainError> {
    let mut train_idx = ds.split_indices(Split::Train);
    if let Some(n) = manifest
        .pointer("/training/finetune_frames")
        .and_then(|v| v.as_u64())
    {
        train_idx.truncate(n as usize);
    }
    Frames::from_dataset(ds, &train_idx)
}

/// Quantizes `w` as the export does: activation scales from up to `calibration_frames` of
/// `frames` drawn with the model's training seed; int8 vs f32 on `raw_val`.
pub(crate) fn int8_export(
    w: &HeadsWeights,
    manifest: &serde_json::Value,
    frames: &Frames,
    raw_val: &Frames,
    calibration_frames: usize,
) -> Result<Int8Export, TrainError> {
    let seed = manifest
        .pointer("/training/seed")
        .and_then(|v| v.as_u64())
        .unwrap_or(0);
    let samples = calibration_samples(frames, calibration_frames, seed);
    let (blob, quant) = quantize_int8(w, &samples)?;
    let parity = if raw_val.is_empty() {
        None
    } else {
        Some(int8_parity(
            &w.to_f32_blob()?,
            &blob,
            &calibration_samples(raw_val, usize::MAX, 1),
        )?)
    };
    Ok(Int8Export {
        blob,
        quantization: as_written(&quant)?,
        int8_vs_f32: as_written(&parity)?,
        calibration_frames: samples.len(),
    })
}

/// Writes `out` as a whole (atomically; `out` may be `model`): every file of `model` except
/// `manifest.json` and the `replace`d ones copied, then those and `manifest`.
pub(crate) fn replace_model_files(
    model: &Path,
    out: &Path,
    manifest: &serde_json::Value,
    replace: &[(&str, &[u8])],
) -> Result<(), TrainError> {
    let text =
        serde_json::to_string_pretty(manifest).map_err(|e| TrainError::Config(e.to_string()))?;
    // Read everything to keep before the folder is replaced (`out` may be `model`).
    let mut keep = Vec::new();
    for entry in std::fs::read_dir(model).map_err(|e| TrainError::io(model, e))? {
        let entry = entry.map_err(|e| TrainError::io(model, e))?;
        let name = entry.file_name();
        if !entry.file_type().is_ok_and(|t| t.is_file())
            || name == "manifest.json"
            || replace.iter().any(|(r, _)| name == *r)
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
        for (name, bytes) in replace {
            put(name.as_ref(), bytes)?;
        }
        put("manifest.json".as_ref(), text.as_bytes())
    })
}

/// `v` as JSON read back from its text, so f32 fields hold what the export's manifest holds
/// (their shortest f32 form, not the widened f64).
pub(crate) fn as_written<T: serde::Serialize>(v: &T) -> Result<serde_json::Value, TrainError> {
    let e = |e: serde_json::Error| TrainError::Config(e.to_string());
    serde_json::from_str(&serde_json::to_string(v).map_err(e)?).map_err(e)
}
