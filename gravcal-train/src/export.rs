//! A trained model directory, written atomically, and its loader.
//!
//! ```text
//! MODEL_DIR/
//!   weights.safetensors   float weights of the six layers: `<layer>.weight` [N, K] (row-major,
//!                         y = W x + b) and `<layer>.bias` [N], layer ∈ prior1, prior2, corr1,
//!                         corr2, img1, img2 (LayerId order); the host writes the f32 GCHD blob
//!                         from them on load (`HeadsWeights::to_f32_blob`, `gravcal model blob`)
//!   heads_int8.gchd       GCHD v1 blob, int8 (see QUANTIZATION)
//!   backbone_tail.safetensors  the fine-tuned tail, f16 differences to the checkpoint (when
//!                         the dataset held block activations)
//!   manifest.json         Manifest
//!   train_log.csv         EpochLog per epoch
//!   train.log             the trainer's log
//!   curves.png            loss and validation error per epoch (plot module)
//! ```
//! The exported weights read **raw** backbone features: the training-time standardization and
//! the gate calibration are folded into them ([`deployable_weights`]).

use crate::data::{Frames, Standardization};
use crate::error::TrainError;
use crate::gate_calibration::{CalibrationFit, GateCalibration};
use crate::metrics::{BinRow, Scores, VariantStats};
use crate::train::{DataSummary, EpochLog, TrainConfig, TrainOutcome};
use gravcal_host::atomic::write_atomic;
use gravcal_host::backbone::assets::sha256_bytes;
use gravcal_host::backbone::finetuned_tail::TAIL_FILE;
use gravcal_host::backbone::onnx_writer::FEATURES_NAME;
use gravcal_host::dataset::DatasetMeta;
use gravcal_host::film_equalization;
use gravcal_host::heads_blob::{HeadsWeights, SplitMix64};
use gravcal_nostd::blob::{Dims, HeadsBlob, LayerId, Precision};
use gravcal_nostd::nalgebra::{Unit, Vector3};
use std::io::Write;
use std::path::Path;

pub use gravcal_host::heads_blob::LAYER_NAMES;

/// The int8 scheme, as recorded in the manifest.
pub const QUANTIZATION: &str = "symmetric int8, per-output-channel weight scales max|w|/127; \
    per-tensor activation scales per layer input, calibrated on a seeded subset of the train \
    split through the f32 heads; FiLM output and Corr1 columns cross-layer equalized first \
    (c_j = (r_j / median r)^alpha, alpha chosen on the same training frames, \
    gravcal_host::film_equalization); int32 accumulation, f32 rescale + bias; ReLU, FiLM, tanh, \
    sigmoid and normalization in f32 (gravcal_nostd::heads)";

/// Folds `z = (f − μ)/σ` into blob-layout weights trained on `z`, so they read raw `f`:
/// `Img1`: `W' = W diag(1/σ)`, `b' = b − W (μ/σ)`; FiLM (`Prior2`): `γ' = γ/σ` (rows `0..C`
/// scaled) and `β' = β − γ μ/σ` (rows `C+i` minus `μᵢ/σᵢ` times row `i`). Exact up to rounding.
pub fn fold_standardization(w: &HeadsWeights, s: &Standardization) -> HeadsWeights {
    let mut w = w.clone();
    let c = w.dims.features;
    let a: Vec<f32> = s.std.iter().map(|v| 1.0 / v).collect();
    let sh: Vec<f32> = s.mean.iter().zip(&a).map(|(m, a)| -m * a).collect();
    let img = LayerId::Img1 as usize;
    for o in 0..w.dims.img_hidden {
        let row = &mut w.weights[img][o * c..(o + 1) * c];
        let mut shift = 0.0f64;
        for j in 0..c {
            shift += row[j] as f64 * sh[j] as f64;
            row[j] *= a[j];
        }
        w.bias[img][o] += shift as f32;
    }
    let p2 = LayerId::Prior2 as usize;
    let hp = w.dims.prior_hidden;
    for i in 0..c {
        let gamma_row: Vec<f32> = w.weights[p2][i * hp..(i + 1) * hp].to_vec();
        let gamma_bias = w.bias[p2][i];
        for (k, g) in gamma_row.iter().enumerate() {
            w.weights[p2][(c + i) * hp + k] += sh[i] * g;
            w.weights[p2][i * hp + k] = g * a[i];
        }
        w.bias[p2][c + i] += sh[i] * gamma_bias;
        w.bias[p2][i] = gamma_bias * a[i];
    }
    w
}

/// The weights to ship: standardization then gate calibration folded in.
pub fn deployable_weights(
    w: &HeadsWeights,
    s: Option<&Standardization>,
    cal: &GateCalibration,
) -> HeadsWeights {
    let w = match s {
        Some(s) => fold_standardization(w, s),
        None => w.clone(),
    };
    cal.fold(&w)
}

/// A seeded calibration subset of raw (unstandardized) frames: `(prior, features)` pairs.
pub fn calibration_samples(
    frames: &Frames,
    n: usize,
    seed: u64,
) -> Vec<(gravcal_nostd::geometry::UnitVec3, Vec<f32>)> {
    let mut rng = SplitMix64(seed ^ 0xca11_b4a7);
    let mut idx: Vec<usize> = (0..frames.len()).collect();
    for i in (1..idx.len()).rev() {
        let j = (rng.next_u64() % (i as u64 + 1)) as usize;
        idx.swap(i, j);
    }
    idx.truncate(n);
    idx.sort_unstable();
    idx.iter()
        .map(|&i| {
            let p = frames.prior_of(i);
            (
                Unit::new_normalize(Vector3::new(p[0], p[1], p[2])),
                frames.feature(i).to_vec(),
            )
        })
        .collect()
}

/// Backbone facts copied from `dataset.json`.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BackboneInfo {
    /// Backbone id.
    pub id: String,
    /// sha256 of its ONNX file.
    pub sha256: String,
    /// Which output the features are.
    pub feature_output: String,
    /// Feature dimension `C`.
    pub feature_dim: usize,
    /// Input normalization before the backbone.
    pub input_normalization: String,
    /// File of the fine-tuned backbone tail in the model folder (`backbone_tail.safetensors`),
    /// when the model fine-tuned the last blocks; `sha256` is then that of the whole graph
    /// (pinned checkpoint + tail) and `id` `efficientnet-lite0-finetuned`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tail: Option<String>,
    /// For a fine-tuned tail: the backbone (id, sha256) whose block activation it trained on.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub finetuned_from: Option<(String, String)>,
}

impl BackboneInfo {
    /// From a dataset's metadata.
    pub fn of(meta: &DatasetMeta) -> Self {
        BackboneInfo {
            id: meta.backbone_id.clone(),
            sha256: meta.backbone_sha256.clone(),
            feature_output: meta.feature_output.clone(),
            feature_dim: meta.feature_len(),
            input_normalization: meta.input_normalization.clone(),
            tail: None,
            finetuned_from: None,
        }
    }
}

/// Metrics of one split.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct SplitMetrics {
    /// Mean / median / P90 / P95 per variant and the prior.
    pub variants: VariantStats,
    /// By prior-error bin.
    pub by_prior_error: Vec<BinRow>,
}

impl SplitMetrics {
    /// From scores.
    pub fn of(s: &Scores) -> Self {
        SplitMetrics {
            variants: s.stats(),
            by_prior_error: s.bins(),
        }
    }
}

/// `manifest.json`.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Manifest {
    /// `gravcal-train` version.
    pub gravcal_train_version: String,
    /// Command line of the run.
    pub command_line: String,
    /// Backbone.
    pub backbone: BackboneInfo,
    /// Hidden sizes and C.
    pub dims: DimsInfo,
    /// int8 scheme.
    pub quantization: QuantInfo,
    /// Whether a per-channel standardization was trained with and folded in.
    pub standardization_folded: bool,
    /// Gate calibration fit.
    pub gate_calibration: CalibrationFit,
    /// Training settings.
    pub training: TrainConfig,
    /// Frames and sessions per split.
    pub data: DataSummary,
    /// Best epoch (1-based).
    pub best_epoch: usize,
    /// s/epoch.
    pub seconds_per_epoch: f64,
    /// Peak memory, MiB.
    pub peak_rss_mib: f64,
    /// Validation metrics of the best checkpoint with the uncalibrated gate.
    pub validation_uncalibrated: SplitMetrics,
    /// Validation metrics as shipped (calibrated gate).
    pub validation: SplitMetrics,
    /// Test metrics as shipped, when the dataset has a test split.
    pub test: Option<SplitMetrics>,
    /// int8 vs f32 on the validation frames: mean and P99 angular difference (degrees),
    /// mean |Δτ|.
    pub int8_vs_f32: Option<Int8Parity>,
    /// Blob sizes in bytes.
    pub blob_bytes: BlobSizes,
}

/// Dimensions.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DimsInfo {
    /// `C`.
    pub features: usize,
    /// `H_p`.
    pub prior_hidden: usize,
    /// `H_c`.
    pub corr_hidden: usize,
    /// `H_i`.
    pub img_hidden: usize,
}

impl From<Dims> for DimsInfo {
    fn from(d: Dims) -> Self {
        DimsInfo {
            features: d.features,
            prior_hidden: d.prior_hidden,
            corr_hidden: d.corr_hidden,
            img_hidden: d.img_hidden,
        }
    }
}

/// Quantization facts.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct QuantInfo {
    /// [`QUANTIZATION`].
    pub scheme: String,
    /// Calibration frames.
    pub calibration_frames: usize,
    /// Activation scale per layer input, `LayerId` order (of the equalized weights).
    pub activation_scales: [f32; 6],
    /// The FiLM equalization applied before quantizing.
    pub film_equalization: EqualizationInfo,
}

/// What `gravcal_host::film_equalization::choose` tried and kept.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct EqualizationInfo {
    /// The chosen exponent `α` (0: none).
    pub alpha: f32,
    /// Every candidate with its `Corr1` input range and int8-vs-f32 difference on the
    /// calibration (training) frames.
    pub candidates: Vec<film_equalization::Candidate>,
}

/// The int8 blob of deployable weights `w`, calibrated on `samples` (training frames): FiLM
/// equalization chosen, then activation scales; with what was chosen.
pub fn quantize_int8(
    w: &HeadsWeights,
    samples: &[(gravcal_nostd::geometry::UnitVec3, Vec<f32>)],
) -> Result<(Vec<u8>, QuantInfo), TrainError> {
    let ch = film_equalization::choose(w, samples)?;
    let blob = ch.weights.to_int8_blob(&ch.scales)?;
    Ok((
        blob,
        QuantInfo {
            scheme: QUANTIZATION.to_string(),
            calibration_frames: samples.len(),
            activation_scales: ch.scales,
            film_equalization: EqualizationInfo {
                alpha: ch.alpha,
                candidates: ch.candidates,
            },
        },
    ))
}

/// int8 against f32: frames compared, mean and P99 angular difference of the fused estimate
/// (degrees), mean |Δτ|.
pub type Int8Parity = film_equalization::Difference;

/// Blob sizes.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct BlobSizes {
    /// f32.
    pub f32: usize,
    /// int8.
    pub int8: usize,
}

/// int8 vs f32 blobs on `(prior, raw features)` samples.
pub fn int8_parity(
    f32_blob: &[u8],
    int8_blob: &[u8],
    samples: &[(gravcal_nostd::geometry::UnitVec3, Vec<f32>)],
) -> Result<Int8Parity, TrainError> {
    Ok(film_equalization::blob_difference(
        f32_blob, int8_blob, samples,
    )?)
}

fn write_bytes(path: &Path, bytes: &[u8]) -> Result<(), TrainError> {
    write_atomic(path, |w| w.write_all(bytes)).map_err(|e| TrainError::io(path, e))
}

/// `weights.safetensors` bytes of blob-layout weights.
pub fn safetensors_bytes(w: &HeadsWeights) -> Result<Vec<u8>, TrainError> {
    w.to_safetensors()
        .map_err(|e| TrainError::Config(e.to_string()))
}

/// Reads blob-layout weights from a `weights.safetensors` file.
pub fn read_safetensors(path: &Path) -> Result<HeadsWeights, TrainError> {
    let bytes = std::fs::read(path).map_err(|e| TrainError::io(path, e))?;
    HeadsWeights::from_safetensors(&bytes).map_err(|e| TrainError::bad_file(path, e.to_string()))
}

/// Writes the model directory. `raw_train` are the **raw** (unstandardized) training frames,
/// from which the int8 calibration subset is drawn; `raw_val` the raw validation frames for the
/// int8 parity numbers.
#[allow(clippy::too_many_arguments)]
pub fn write_model_dir(
    dir: &Path,
    outcome: &TrainOutcome,
    cfg: &TrainConfig,
    meta: &DatasetMeta,
    raw_train: &Frames,
    raw_val: &Frames,
    calibration_frames: usize,
    command_line: &str,
    log_text: &str,
) -> Result<Manifest, TrainError> {
    // All files or none: a run killed while exporting never leaves new blobs beside an old
    // manifest (see `replace_dir`).
    gravcal_host::atomic::replace_dir(dir, |staging| {
        write_model_files(
            staging,
            outcome,
            cfg,
            meta,
            raw_train,
            raw_val,
            calibration_frames,
            command_line,
            log_text,
        )
    })
    .map_err(|e: TrainError| match e {
        TrainError::Io { path, source } if path.as_os_str().is_empty() => {
            TrainError::io(dir, source)
        }
        other => other,
    })
}

#[allow(clippy::too_many_arguments)]
fn write_model_files(
    dir: &Path,
    outcome: &TrainOutcome,
    cfg: &TrainConfig,
    meta: &DatasetMeta,
    raw_train: &Frames,
    raw_val: &Frames,
    calibration_frames: usize,
    command_line: &str,
    log_text: &str,
) -> Result<Manifest, TrainError> {
    let w = deployable_weights(
        &outcome.weights,
        outcome.standardization.as_ref(),
        &outcome.calibration.chosen,
    );
    let samples = calibration_samples(raw_train, calibration_frames, cfg.seed);
    let fb = w.to_f32_blob()?;
    let (qb, quantization) = quantize_int8(&w, &samples)?;
    let parity = if raw_val.is_empty() {
        None
    } else {
        Some(int8_parity(
            &fb,
            &qb,
            &calibration_samples(raw_val, usize::MAX, 1),
        )?)
    };
    let mut backbone = BackboneInfo::of(meta);
    if let Some(t) = &outcome.tail {
        // f16 differences to the checkpoint: the trainer evaluated exactly this rounding.
        let tail_bytes = t
            .tail
            .to_safetensors_f16_delta(&crate::backbone_tail::pinned_lite0()?)
            .map_err(|e| TrainError::Config(e.to_string()))?;
        let onnx = crate::backbone_tail::finetuned_onnx_bytes(&t.tail)?;
        write_bytes(&dir.join(TAIL_FILE), &tail_bytes)?;
        backbone = BackboneInfo {
            id: gravcal_host::backbone::manifest::Manifest::lite0_finetuned().name,
            sha256: sha256_bytes(&onnx),
            feature_output: FEATURES_NAME.into(),
            feature_dim: w.dims.features,
            input_normalization: meta.input_normalization.clone(),
            tail: Some(TAIL_FILE.into()),
            finetuned_from: Some((meta.backbone_id.clone(), meta.backbone_sha256.clone())),
        };
    }
    write_bytes(&dir.join("weights.safetensors"), &safetensors_bytes(&w)?)?;
    write_bytes(&dir.join("heads_int8.gchd"), &qb)?;
    let mut csv = String::from(
        "epoch,lr,train_loss,train_main_deg,val_loss,val_fused_deg,val_imu_only_deg,val_image_only_deg,val_mean_tau,skipped_batches,seconds\n",
    );
    for h in &outcome.history {
        csv.push_str(&csv_row(h));
    }
    write_bytes(&dir.join("train_log.csv"), csv.as_bytes())?;
    write_bytes(&dir.join("train.log"), log_text.as_bytes())?;
    let png = crate::plot::curves_png(&outcome.history, outcome.val.stats().prior.mean)?;
    write_bytes(&dir.join("curves.png"), &png)?;
    let manifest = Manifest {
        gravcal_train_version: env!("CARGO_PKG_VERSION").to_string(),
        command_line: command_line.to_string(),
        backbone,
        dims: w.dims.into(),
        quantization,
        standardization_folded: outcome.standardization.is_some(),
        gate_calibration: outcome.calibration.clone(),
        training: cfg.clone(),
        data: outcome.summary.clone(),
        best_epoch: outcome.best_epoch,
        seconds_per_epoch: outcome.seconds_per_epoch,
        peak_rss_mib: outcome.peak_rss_mib,
        validation_uncalibrated: SplitMetrics::of(&outcome.val_uncalibrated),
        validation: SplitMetrics::of(&outcome.val),
        test: outcome.test.as_ref().map(SplitMetrics::of),
        int8_vs_f32: parity,
        blob_bytes: BlobSizes {
            f32: w.dims.blob_len(Precision::F32),
            int8: w.dims.blob_len(Precision::Int8),
        },
    };
    let json =
        serde_json::to_string_pretty(&manifest).map_err(|e| TrainError::Config(e.to_string()))?;
    write_bytes(&dir.join("manifest.json"), json.as_bytes())?;
    Ok(manifest)
}

fn csv_row(h: &EpochLog) -> String {
    format!(
        "{},{:e},{},{},{},{},{},{},{},{},{}\n",
        h.epoch,
        h.lr,
        h.train_loss,
        h.train_main_deg,
        h.val_loss,
        h.val_fused_deg,
        h.val_imu_only_deg,
        h.val_image_only_deg,
        h.val_mean_tau,
        h.skipped_batches,
        h.seconds
    )
}

/// A model directory read back.
#[derive(Clone, Debug)]
pub struct LoadedModel {
    /// Deployable weights (raw features, calibration folded).
    pub weights: HeadsWeights,
    /// `manifest.json` as JSON.
    pub manifest: serde_json::Value,
}

/// Loads a model directory written by [`write_model_dir`] (for `--init`): the weights from
/// `weights.safetensors`, checked against `manifest.json`'s dims (and against `heads_f32.gchd`
/// where an older folder still has one).
pub fn load_model_dir(dir: &Path) -> Result<LoadedModel, TrainError> {
    let mpath = dir.join("manifest.json");
    let text = std::fs::read_to_string(&mpath).map_err(|e| TrainError::io(&mpath, e))?;
    let manifest: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| TrainError::bad_file(&mpath, e.to_string()))?;
    let dims: DimsInfo = serde_json::from_value(manifest["dims"].clone())
        .map_err(|e| TrainError::bad_file(&mpath, format!("dims: {e}")))?;
    let wpath = dir.join("weights.safetensors");
    let weights = read_safetensors(&wpath)?;
    if DimsInfo::from(weights.dims) != dims {
        return Err(TrainError::bad_file(
            &wpath,
            format!(
                "dims {:?} differ from manifest.json's {dims:?}",
                weights.dims
            ),
        ));
    }
    let bpath = dir.join("heads_f32.gchd");
    if bpath.exists() {
        let blob = std::fs::read(&bpath).map_err(|e| TrainError::io(&bpath, e))?;
        HeadsBlob::parse(&blob).map_err(|e| TrainError::bad_file(&bpath, format!("{e:?}")))?;
        if blob != weights.to_f32_blob()? {
            return Err(TrainError::bad_file(
                &bpath,
                "does not match weights.safetensors",
            ));
        }
    }
    Ok(LoadedModel { weights, manifest })
}
