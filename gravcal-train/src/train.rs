//! The training loop: Adam, cosine annealing, seeded init and shuffling, best checkpoint by the
//! validation mean fused error, gate calibration on the validation split.
//!
//! Determinism: the initial weights come from [`crate::model::init_weights`] (SplitMix64, not
//! burn's RNG), the epoch order from a SplitMix64 seeded with the seed and the epoch, and the
//! `flex` backend runs single-threaded, so the same seed and data give bit-identical weights.
//!
//! What is trained is the dataset's choice: on pooled features (`[C]`) the heads; on a block
//! activation (`[C, H, W]`, `gravcal dataset build --features-at N`) also the backbone tail
//! from block N+1 and the head convolution ([`crate::backbone_tail`]), with its own Adam state
//! and cosine schedule at `lr_backbone`. One loop serves both: the tail only changes where the
//! pooled features of a batch come from. Validation and test frames go through the current
//! tail once per evaluation, then through the same heads code as the pooled case.

use crate::backbone_tail::{TailModel, init_neck, pinned_lite0, tail_finite};
use crate::data::{Frames, Standardization};
use crate::error::TrainError;
use crate::gate_calibration::{self, CalibrationFit, GateCalibration};
use crate::loss::loss;
use crate::metrics::{RawOutputs, Scores, run_heads, score};
use crate::model::{GravCalModel, Variant, default_dims, init_weights};
use crate::out_of_fold::{self, Fold, FusionLayers, Predictions};
use crate::weight_average::WeightAverage;
use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::*;
use burn::tensor::TensorData;
use gravcal_host::backbone::finetuned_tail::{BackboneTail, MAX_NECK_CHANNELS};
use gravcal_host::dataset::{Dataset, Split};
use gravcal_host::heads_blob::{HeadsWeights, SplitMix64};
use gravcal_nostd::blob::Dims;
use std::io::Write;
use std::time::Instant;

/// Settings of a training run (the CLI's options).
#[derive(Clone, Debug, serde::Serialize)]
pub struct TrainConfig {
    /// Epochs.
    pub epochs: usize,
    /// Batch size.
    pub batch: usize,
    /// Peak learning rate of the heads.
    pub lr_heads: f64,
    /// Peak learning rate of the backbone tail (datasets of block activations).
    pub lr_backbone: f64,
    /// Seed of init and shuffling.
    pub seed: u64,
    /// Hidden widths `(H_p, H_c, H_i)`; `None`: the defaults.
    pub hidden: Option<(usize, usize, usize)>,
    /// Start from these weights (blob layout, raw-feature space) instead of a fresh init.
    #[serde(skip)]
    pub init: Option<HeadsWeights>,
    /// Train on only the first N frames of the train split (Group II adaptation).
    pub finetune_frames: Option<usize>,
    /// Standardize features per channel (fresh models only; folded at export).
    pub standardize: bool,
    /// Fit the gate calibration on the validation split.
    pub calibrate_gate: bool,
    /// Show a progress bar.
    pub progress: bool,
    /// The pinned backbone's tail from the block after the dataset's cached activation, the
    /// starting point of fine-tuning; required for (and only used with) block-activation
    /// datasets. Filled by [`crate::run::run`] from the checkpoint.
    #[serde(skip)]
    pub tail: Option<BackboneTail>,
    /// Fine-tuning only: add a spatial neck of this many channels after the head convolution
    /// and flatten its map instead of pooling (see `gravcal_host::backbone::finetuned_tail`).
    pub neck_channels: Option<usize>,
    /// `λ_img`, the weight of the image branch's own loss ([`crate::loss::LAMBDA_IMG`], the
    /// paper's 0.2, by default).
    pub lambda_img: f32,
    /// Decay of an exponential moving average of the weights, updated every step; with it
    /// the validation, the best epoch and the export use the averaged weights
    /// ([`crate::weight_average`]). `None`: the raw weights.
    pub ema: Option<f64>,
    /// Stochastic weight averaging: from the start of this epoch (1-based) on, a uniform
    /// average of the weights after every step ([`crate::weight_average`]); the epochs from
    /// then on are validated, chosen and exported with it, the earlier ones with the raw
    /// weights. Excludes `ema`. `None`: off.
    pub swa_from: Option<usize>,
    /// Train only the first N epochs of the `epochs`-epoch schedule (the learning rate follows
    /// the full cosine schedule); the best epoch is chosen among those trained. `None`: all.
    pub stop_after: Option<usize>,
    /// The gate calibration's margin for unseen scenes, in scene-clustered standard errors
    /// ([`crate::gate_calibration::MARGIN_Z`]; 0: the mean alone, the rule before the margin).
    pub gate_margin_z: f64,
    /// Hold this fold of the training split's scenes out of training; its frames take the
    /// test split's place ([`crate::out_of_fold`]).
    pub hold_out_fold: Option<Fold>,
    /// Fit the gate calibration on these out-of-fold predictions instead of the validation
    /// split ([`crate::out_of_fold::read_predictions`]; the manifest names the files).
    #[serde(serialize_with = "serialize_predictions")]
    pub gate_from: Option<Predictions>,
    /// Train the gate and the correction of the `--init` model again on these out-of-fold
    /// predictions' image estimates, the backbone tail and the image head frozen
    /// ([`crate::out_of_fold::image_estimates`]; the manifest names the files).
    #[serde(serialize_with = "serialize_predictions")]
    pub fusion_from: Option<Predictions>,
    /// What the `fusion_from` stage trains.
    pub fusion_layers: FusionLayers,
}

fn serialize_predictions<S: serde::Serializer>(
    p: &Option<Predictions>,
    s: S,
) -> Result<S::Ok, S::Error> {
    use serde::Serialize;
    p.as_ref()
        .map(|p| {
            serde_json::json!({
                "files": p.files.iter().map(|f| f.display().to_string()).collect::<Vec<_>>(),
                "frames": p.frames.len(),
                "scenes": out_of_fold::scene_set(&p.frames).len(),
            })
        })
        .serialize(s)
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            epochs: 50,
            batch: 64,
            lr_heads: 5e-5,
            lr_backbone: 2e-6,
            seed: 0,
            hidden: None,
            init: None,
            finetune_frames: None,
            standardize: true,
            calibrate_gate: true,
            progress: false,
            tail: None,
            neck_channels: None,
            lambda_img: crate::loss::LAMBDA_IMG,
            ema: None,
            swa_from: None,
            stop_after: None,
            gate_margin_z: gate_calibration::MARGIN_Z,
            hold_out_fold: None,
            gate_from: None,
            fusion_from: None,
            fusion_layers: FusionLayers::Correction,
        }
    }
}

/// One epoch's numbers (a row of `train_log.csv`).
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct EpochLog {
    /// 1-based.
    pub epoch: usize,
    /// Learning rate at the epoch's start.
    pub lr: f64,
    /// Mean training loss.
    pub train_loss: f64,
    /// Mean training `L_main`, degrees.
    pub train_main_deg: f64,
    /// Validation loss.
    pub val_loss: f64,
    /// Validation mean errors, degrees.
    pub val_fused_deg: f64,
    /// IMU-only.
    pub val_imu_only_deg: f64,
    /// Image-only.
    pub val_image_only_deg: f64,
    /// Mean τ on validation.
    pub val_mean_tau: f64,
    /// Batches skipped for a non-finite loss.
    pub skipped_batches: usize,
    /// Wall time of the epoch (training and validation), s.
    pub seconds: f64,
}

/// What a run produced.
#[derive(Clone, Debug)]
pub struct TrainOutcome {
    /// Best weights, in the training feature space (before folding).
    pub weights: HeadsWeights,
    /// Standardization the weights expect (fold it at export).
    pub standardization: Option<Standardization>,
    /// Gate calibration fitted on validation (identity when off).
    pub calibration: CalibrationFit,
    /// Per epoch.
    pub history: Vec<EpochLog>,
    /// Validation loss of the initial weights (before any step).
    pub initial_val_loss: f64,
    /// 1-based epoch of the best checkpoint.
    pub best_epoch: usize,
    /// Validation scores of the best checkpoint before calibration.
    pub val_uncalibrated: Scores,
    /// And after.
    pub val: Scores,
    /// Test-split scores after calibration (when the dataset has test frames).
    pub test: Option<Scores>,
    /// Frames and sessions per split used.
    pub summary: DataSummary,
    /// Mean seconds per epoch.
    pub seconds_per_epoch: f64,
    /// Peak resident memory (VmHWM), MiB.
    pub peak_rss_mib: f64,
    /// The fine-tuned tail of the best epoch, when the dataset held block activations.
    pub tail: Option<TailOutcome>,
    /// The test frames' labels and their raw (uncalibrated) head outputs; with
    /// [`TrainConfig::hold_out_fold`], the held-out fold's: the out-of-fold predictions.
    pub test_outputs: Option<(Frames, RawOutputs)>,
}

/// What fine-tuning the backbone tail produced.
#[derive(Clone, Debug)]
pub struct TailOutcome {
    /// The tail weights of the best epoch.
    pub tail: BackboneTail,
    /// Pooled raw (unstandardized) features of the train frames through that tail.
    pub raw_train: Frames,
    /// And of the validation frames.
    pub raw_val: Frames,
}

/// Block-activation frames in channels-last order (`[H, W, C]` per frame) and their shape.
struct Activations {
    h: usize,
    w: usize,
    c: usize,
}

impl Activations {
    /// Checks the dataset's activation shape against the tail and reorders `frames` from the
    /// cached `[C, H, W]` to `[H, W, C]` in place.
    fn prepare(
        ds: &Dataset,
        tail: &BackboneTail,
        frames: &mut [&mut Frames],
    ) -> Result<Self, TrainError> {
        let bad = |message: String| TrainError::BadDataset {
            path: ds.root.clone(),
            message,
        };
        let shape = &ds.meta.feature_shape;
        let expected_in = tail
            .blocks
            .first()
            .map(|b| b.expand.as_ref().map_or(b.depthwise.in_ch, |e| e.in_ch))
            .unwrap_or(0);
        let want = format!("block_{}", tail.first_block - 1);
        if ds.meta.feature_output != want || shape[0] != expected_in {
            return Err(bad(format!(
                "features `{}` {:?}: the tail from block {} needs `{want}` with {expected_in} channels",
                ds.meta.feature_output, shape, tail.first_block
            )));
        }
        let (c, h, w) = (shape[0], shape[1], shape[2]);
        for f in frames.iter_mut() {
            let mut hwc = vec![0.0f32; c * h * w];
            for row in f.features.chunks_exact_mut(c * h * w) {
                for ch in 0..c {
                    for p in 0..h * w {
                        hwc[p * c + ch] = row[ch * h * w + p];
                    }
                }
                row.copy_from_slice(&hwc);
            }
        }
        Ok(Activations { h, w, c })
    }

    /// The activations of frames `idx` as `[B, H, W, C]`.
    fn batch(&self, frames: &Frames, idx: &[usize], device: &Device) -> Tensor<4> {
        let mut v = Vec::with_capacity(idx.len() * frames.c);
        for &i in idx {
            v.extend_from_slice(frames.feature(i));
        }
        Tensor::from_data(
            TensorData::new(v, [idx.len(), self.h, self.w, self.c]),
            device,
        )
    }

    /// `frames` with their activations replaced by the tail's pooled features (raw).
    fn pooled(&self, tail: &TailModel, frames: &Frames, device: &Device) -> Frames {
        let idx: Vec<usize> = (0..frames.len()).collect();
        let mut features = Vec::new();
        let mut c = 0;
        for chunk in idx.chunks(64) {
            let f = tail.forward(self.batch(frames, chunk, device));
            c = f.dims()[1];
            features.extend(f.into_data().try_to_vec::<f32>().unwrap_or_default());
        }
        Frames {
            c,
            features,
            ..frames.clone_labels()
        }
    }
}

/// Frames and sessions per split.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct DataSummary {
    /// Training frames.
    pub train_frames: usize,
    /// Training sessions.
    pub train_sessions: usize,
    /// Validation frames.
    pub val_frames: usize,
    /// Validation sessions.
    pub val_sessions: usize,
    /// Test frames.
    pub test_frames: usize,
    /// Test sessions.
    pub test_sessions: usize,
    /// Scenes of the training split (`Frames::scenes`: mirrored ones marked).
    pub train_scenes: Vec<String>,
    /// Scenes of the validation split.
    pub val_scenes: Vec<String>,
    /// Scenes of the test split.
    pub test_scenes: Vec<String>,
}

/// Peak resident set size of this process in MiB (`VmHWM` of `/proc/self/status`; 0 where
/// there is no such file).
pub fn peak_rss_mib() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
        })
        .map_or(0.0, |kib| kib / 1024.0)
}

/// Cosine annealing from `lr0` to 0 over `total` steps, at step `t`.
pub fn cosine_lr(lr0: f64, t: usize, total: usize) -> f64 {
    let x = t as f64 / total.max(1) as f64;
    0.5 * lr0 * (1.0 + (std::f64::consts::PI * x.min(1.0)).cos())
}

fn shuffled(n: usize, seed: u64, epoch: usize) -> Vec<usize> {
    let mut rng = SplitMix64(seed ^ (epoch as u64 + 1).wrapping_mul(0xA076_1D64_78BD_642F));
    let mut v: Vec<usize> = (0..n).collect();
    for i in (1..n).rev() {
        let j = (rng.next_u64() % (i as u64 + 1)) as usize;
        v.swap(i, j);
    }
    v
}

fn weights_finite(w: &HeadsWeights) -> bool {
    w.weights
        .iter()
        .chain(w.bias.iter())
        .all(|v| v.iter().all(|x| x.is_finite()))
}

/// The trained tail's current weights in the host's layout (fine-tuning only): `base` is the
/// tail training started from, `state` the activations, raw frames and trainable tail.
fn host_tail(
    base: Option<&BackboneTail>,
    state: &Option<(Activations, [Frames; 3], TailModel)>,
) -> Option<BackboneTail> {
    base.zip(state.as_ref())
        .map(|(base, (_, _, t))| t.valid().to_host(base))
}

/// The dataset rows a run trains and tests on: the train split (only its first
/// `finetune_frames`), and the test split; with `hold_out_fold`, the fold's scenes leave the
/// training rows and take the test split's place ([`out_of_fold::hold_out`]).
pub fn split_rows(ds: &Dataset, cfg: &TrainConfig) -> Result<(Vec<usize>, Vec<usize>), TrainError> {
    let mut train_idx = ds.split_indices(Split::Train);
    if let Some(n) = cfg.finetune_frames {
        train_idx.truncate(n);
    }
    match cfg.hold_out_fold {
        Some(fold) if !train_idx.is_empty() => out_of_fold::hold_out(ds, &train_idx, fold),
        _ => Ok((train_idx, ds.split_indices(Split::Test))),
    }
}

/// Trains on an opened dataset. `log` receives the per-epoch lines and the final tables.
pub fn train(
    ds: &Dataset,
    cfg: &TrainConfig,
    log: &mut dyn Write,
) -> Result<TrainOutcome, TrainError> {
    if cfg.epochs == 0 || cfg.batch == 0 || !(cfg.lr_heads.is_finite() && cfg.lr_heads > 0.0) {
        return Err(TrainError::Config(
            "epochs and batch must be > 0 and lr-heads finite and > 0".into(),
        ));
    }
    if cfg.stop_after.is_some_and(|n| n == 0 || n > cfg.epochs) {
        return Err(TrainError::Config(format!(
            "stop-after must be in 1..={} (the schedule's epochs), got {}",
            cfg.epochs,
            cfg.stop_after.unwrap_or_default()
        )));
    }
    if !(cfg.gate_margin_z.is_finite() && cfg.gate_margin_z >= 0.0) {
        return Err(TrainError::Config(format!(
            "gate-margin must be finite and >= 0, got {}",
            cfg.gate_margin_z
        )));
    }
    if cfg.ema.is_some_and(|d| !(d > 0.0 && d < 1.0)) {
        return Err(TrainError::Config(format!(
            "ema decay must be in (0, 1), got {}",
            cfg.ema.unwrap_or_default()
        )));
    }
    if let Some(e) = cfg.swa_from {
        let trained = cfg.stop_after.unwrap_or(cfg.epochs);
        if cfg.ema.is_some() || !(1..=trained).contains(&e) {
            return Err(TrainError::Config(format!(
                "swa-from must be an epoch in 1..={trained} (the epochs trained) and excludes ema, got {e}"
            )));
        }
    }
    if !(cfg.lambda_img.is_finite() && cfg.lambda_img >= 0.0) {
        return Err(TrainError::Config(format!(
            "lambda-img must be finite and >= 0, got {}",
            cfg.lambda_img
        )));
    }
    let finetune = match (ds.meta.feature_shape.len(), &cfg.tail) {
        (1, _) if cfg.neck_channels.is_some() => {
            return Err(TrainError::Config(
                "a spatial neck needs a dataset of block activations (--features-at)".into(),
            ));
        }
        (1, _) => None,
        (3, Some(t)) => {
            let mut t = t.clone();
            if let Some(k) = cfg.neck_channels {
                if !(1..=MAX_NECK_CHANNELS).contains(&k) {
                    return Err(TrainError::Config(format!(
                        "neck channels {k}: expected 1..={MAX_NECK_CHANNELS}"
                    )));
                }
                if t.neck.is_none() {
                    t.neck = Some(init_neck(&t, k, cfg.seed));
                }
            }
            Some(t)
        }
        (3, None) => {
            return Err(TrainError::Config(format!(
                "{}: block activations need the backbone tail to fine-tune (TrainConfig::tail)",
                ds.root.display()
            )));
        }
        (_, _) => {
            return Err(TrainError::BadDataset {
                path: ds.root.clone(),
                message: format!(
                    "features `{}` of shape {:?}: expected pooled `[C]` or a block activation `[C, H, W]`",
                    ds.meta.feature_output, ds.meta.feature_shape
                ),
            });
        }
    };
    if cfg.fusion_from.is_some() && cfg.init.is_none() {
        return Err(TrainError::Config(
            "fusion-from trains the gate of a trained model: give it with --init MODEL_DIR".into(),
        ));
    }
    if cfg.fusion_from.is_some() && (cfg.gate_from.is_some() || cfg.hold_out_fold.is_some()) {
        return Err(TrainError::Config(
            "fusion-from goes with neither gate-from nor hold-out-fold".into(),
        ));
    }
    if finetune.is_some() && !(cfg.lr_backbone.is_finite() && cfg.lr_backbone >= 0.0) {
        return Err(TrainError::Config(
            "lr-backbone must be finite and >= 0".into(),
        ));
    }
    let (train_idx, test_idx) = split_rows(ds, cfg)?;
    if train_idx.is_empty() {
        return Err(TrainError::BadDataset {
            path: ds.root.clone(),
            message: "no training frames (index.csv has no `train` rows)".into(),
        });
    }
    if let Some(fold) = cfg.hold_out_fold {
        writeln!(
            log,
            "hold-out fold {}/{}: {} of {} training frames held out, in place of the test split",
            fold.k,
            fold.n,
            test_idx.len(),
            train_idx.len() + test_idx.len()
        )
        .ok();
    }
    let mut train_set = Frames::from_dataset(ds, &train_idx)?;
    let mut val_set = Frames::from_dataset(ds, &ds.split_indices(Split::Val))?;
    let mut test_set = Frames::from_dataset(ds, &test_idx)?;
    for p in [&cfg.gate_from, &cfg.fusion_from].into_iter().flatten() {
        out_of_fold::check_disjoint(p, &val_set, "validation")?;
        out_of_fold::check_disjoint(p, &test_set, "test")?;
    }
    // --fusion-from: each training frame's image estimate in the fusion is its out-of-fold
    // one (matched on the labels, before any feature is pooled).
    let fusion_img = match &cfg.fusion_from {
        Some(p) => {
            let img = out_of_fold::image_estimates(p, &train_set)?;
            writeln!(
                log,
                "fusion trained on {} out-of-fold image estimates of {} scenes ({} files); backbone tail and image head frozen, trained: {:?}",
                img.len(),
                out_of_fold::scene_set(&p.frames).len(),
                p.files.len(),
                cfg.fusion_layers
            )
            .ok();
            Some(img)
        }
        None => None,
    };
    let plain = Device::flex();
    let device = plain.clone().autodiff();
    // Fine-tuning: the activations stay as they are (channels-last) and every evaluation
    // pools them through the current tail; `*_set` then hold pooled features.
    let mut tail_state = None;
    if let Some(base) = &finetune {
        let acts =
            Activations::prepare(ds, base, &mut [&mut train_set, &mut val_set, &mut test_set])?;
        let tail0 = TailModel::from_host(base, &plain)?;
        let raw = [train_set, val_set, test_set];
        train_set = acts.pooled(&tail0, &raw[0], &plain);
        val_set = acts.pooled(&tail0, &raw[1], &plain);
        test_set = acts.pooled(&tail0, &raw[2], &plain);
        tail_state = Some((acts, raw, TailModel::from_host(base, &device)?));
    }
    // --fusion-from: the tail and the image head stay as loaded, so the features pooled above
    // are final and the tail is not run again.
    if fusion_img.is_some() {
        tail_state = None;
    }
    let c = train_set.c;
    let summary = DataSummary {
        train_frames: train_set.len(),
        train_sessions: train_set.sessions(),
        val_frames: val_set.len(),
        val_sessions: val_set.sessions(),
        test_frames: test_set.len(),
        test_sessions: test_set.sessions(),
        train_scenes: train_set.scenes(),
        val_scenes: val_set.scenes(),
        test_scenes: test_set.scenes(),
    };
    if val_set.is_empty() {
        writeln!(
            log,
            "warning: no validation frames; the last epoch is kept and the gate is not calibrated"
        )
        .ok();
    }

    let initial = match &cfg.init {
        Some(w) => {
            if w.dims.features != c {
                return Err(TrainError::Config(format!(
                    "--init model has C = {}, the dataset's features have {c}",
                    w.dims.features
                )));
            }
            w.clone()
        }
        None => {
            let dims = match cfg.hidden {
                Some((p, h, i)) => Dims {
                    features: c,
                    prior_hidden: p,
                    corr_hidden: h,
                    img_hidden: i,
                },
                None => default_dims(c),
            };
            init_weights(dims, cfg.seed)
        }
    };
    // A model from --init already reads raw features (any standardization was folded in).
    let standardization = (cfg.standardize && cfg.init.is_none()).then(|| {
        let s = Standardization::fit(&train_set);
        for f in [&mut train_set, &mut val_set, &mut test_set] {
            s.apply(f);
        }
        s
    });

    let mut model = GravCalModel::from_weights(&initial, &device);
    if fusion_img.is_some() {
        // The image head gets no gradient (the loss no longer depends on it); freezing it
        // keeps it so by construction, and `Output` freezes the rest but the last layer.
        model.image = model.image.no_grad();
        if cfg.fusion_layers == FusionLayers::Output {
            model.prior = model.prior.no_grad();
            model.correction.l1 = model.correction.l1.no_grad();
        }
    }
    let mut optim = AdamConfig::new().with_epsilon(1e-8).init();
    let mut optim_tail = AdamConfig::new().with_epsilon(1e-8).init();
    // The standardization as tensors, for batches pooled through the tail during training.
    let std_tensors = standardization.as_ref().map(|s| {
        let n = s.mean.len();
        (
            Tensor::<2>::from_data(TensorData::new(s.mean.clone(), [1, n]), &device),
            Tensor::<2>::from_data(TensorData::new(s.std.clone(), [1, n]), &device),
        )
    });
    let steps_per_epoch = train_set.len().div_ceil(cfg.batch);
    let total_steps = steps_per_epoch * cfg.epochs;

    let mut average = cfg.ema.map(|d| {
        let tail = host_tail(finetune.as_ref(), &tail_state);
        WeightAverage::new(d, &model.valid().to_weights(), tail.as_ref())
    });
    let initial_val_loss = run_heads(&model.valid(), &val_set, &plain, 256, cfg.lambda_img).loss;
    let mut history = Vec::new();
    let mut best: Option<(f64, usize, HeadsWeights, RawOutputs, Option<BackboneTail>)> = None;
    let mut step = 0usize;
    for epoch in 0..cfg.stop_after.unwrap_or(cfg.epochs) {
        let t0 = Instant::now();
        let bar = if cfg.progress {
            indicatif::ProgressBar::new(steps_per_epoch as u64)
        } else {
            indicatif::ProgressBar::hidden()
        };
        bar.set_style(
            indicatif::ProgressStyle::with_template(
                "epoch {msg} [{bar:30}] {pos}/{len} batches, {elapsed}",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        bar.set_message(format!("{}/{}", epoch + 1, cfg.epochs));
        if cfg.swa_from == Some(epoch + 1) {
            let tail = host_tail(finetune.as_ref(), &tail_state);
            average = Some(WeightAverage::uniform(
                &model.valid().to_weights(),
                tail.as_ref(),
            ));
        }
        let lr_start = cosine_lr(cfg.lr_heads, step, total_steps);
        let order = shuffled(train_set.len(), cfg.seed, epoch);
        let (mut loss_sum, mut main_sum, mut seen, mut skipped) = (0.0f64, 0.0f64, 0usize, 0);
        for chunk in order.chunks(cfg.batch) {
            let b = train_set.batch(chunk, &device);
            let features = match &tail_state {
                Some((acts, raw, tail)) => {
                    let f = tail.forward(acts.batch(&raw[0], chunk, &device));
                    match &std_tensors {
                        Some((m, s)) => (f - m.clone()) / s.clone(),
                        None => f,
                    }
                }
                None => b.features,
            };
            let (fw, lambda_img) = match &fusion_img {
                // The out-of-fold estimate in place of the image head's, which does not run:
                // nothing of the loss depends on it, and L_img is off.
                Some(img) => {
                    let v: Vec<f32> = chunk.iter().flat_map(|&i| img[i]).collect();
                    let g_img = Tensor::from_data(TensorData::new(v, [chunk.len(), 3]), &device);
                    let fw = model.forward_with_image(features, b.prior, g_img, Variant::Fused);
                    (fw, 0.0)
                }
                None => (
                    model.forward(features, b.prior, Variant::Fused),
                    cfg.lambda_img,
                ),
            };
            let l = loss(&fw, b.gt, b.tau_star, lambda_img);
            let total = l.total.clone().into_scalar::<f32>();
            if !total.is_finite() {
                skipped += 1;
            } else {
                loss_sum += total as f64 * chunk.len() as f64;
                main_sum += l.main.clone().into_scalar::<f32>() as f64 * chunk.len() as f64;
                seen += chunk.len();
                let mut g = l.total.backward();
                let grads = GradientsParams::from_module(&mut g, &model);
                let lr = cosine_lr(cfg.lr_heads, step, total_steps);
                model = optim.step(lr, model, grads);
                if let Some((acts, raw, tail)) = tail_state.take() {
                    let tg = GradientsParams::from_module(&mut g, &tail);
                    let lr_b = cosine_lr(cfg.lr_backbone, step, total_steps);
                    tail_state = Some((acts, raw, optim_tail.step(lr_b, tail, tg)));
                }
                if let Some(avg) = average.as_mut() {
                    let tail = host_tail(finetune.as_ref(), &tail_state);
                    avg.update(&model.valid().to_weights(), tail.as_ref());
                }
            }
            step += 1;
            bar.inc(1);
        }
        bar.finish_and_clear();

        // With --ema (or --swa-from, from its epoch on) the epoch is judged (and kept) by the
        // averaged weights.
        let (valid, w, tail_w) = match &average {
            Some(avg) => (
                GravCalModel::from_weights(avg.heads(), &plain),
                avg.heads().clone(),
                avg.tail().cloned(),
            ),
            None => {
                let valid = model.valid();
                let w = valid.to_weights();
                let tail_w = host_tail(finetune.as_ref(), &tail_state);
                (valid, w, tail_w)
            }
        };
        if !weights_finite(&w) || tail_w.as_ref().is_some_and(|t| !tail_finite(t)) {
            return Err(TrainError::Diverged(format!(
                "non-finite weights after epoch {}",
                epoch + 1
            )));
        }
        if let Some((acts, raw, t)) = &tail_state {
            val_set = match (&average, &tail_w) {
                (Some(_), Some(tw)) => {
                    acts.pooled(&TailModel::from_host(tw, &plain)?, &raw[1], &plain)
                }
                _ => acts.pooled(&t.valid(), &raw[1], &plain),
            };
            if let Some(s) = &standardization {
                s.apply(&mut val_set);
            }
        }
        let raw = run_heads(&valid, &val_set, &plain, 256, cfg.lambda_img);
        let val_scores = score(&val_set, &raw, &GateCalibration::IDENTITY);
        let st = val_scores.stats();
        let row = EpochLog {
            epoch: epoch + 1,
            lr: lr_start,
            train_loss: loss_sum / seen.max(1) as f64,
            train_main_deg: (main_sum / seen.max(1) as f64).to_degrees(),
            val_loss: raw.loss,
            val_fused_deg: st.fused.mean,
            val_imu_only_deg: st.imu_only.mean,
            val_image_only_deg: st.image_only.mean,
            val_mean_tau: st.mean_tau,
            skipped_batches: skipped,
            seconds: t0.elapsed().as_secs_f64(),
        };
        writeln!(
            log,
            "epoch {:>3}/{}: lr {:.2e} train loss {:.4} ({:.2}°) val loss {:.4} fused {:.2}° imu-only {:.2}° image-only {:.2}° tau {:.3} skipped {} {:.2}s",
            row.epoch,
            cfg.epochs,
            row.lr,
            row.train_loss,
            row.train_main_deg,
            row.val_loss,
            row.val_fused_deg,
            row.val_imu_only_deg,
            row.val_image_only_deg,
            row.val_mean_tau,
            row.skipped_batches,
            row.seconds
        )
        .ok();
        let key = if val_set.is_empty() {
            -(epoch as f64)
        } else {
            st.fused.mean
        };
        if best.as_ref().is_none_or(|b| key < b.0) {
            best = Some((key, epoch + 1, w, raw, tail_w));
        }
        history.push(row);
    }
    let Some((_, best_epoch, weights, raw, best_tail)) = best else {
        return Err(TrainError::Config("no epoch ran".into()));
    };
    // The model folder stores the tail as f16 differences to the checkpoint
    // (`BackboneTail::to_safetensors_f16_delta`): from here on every number is of that rounded
    // tail, the validation frames run through it again, so that the manifest describes
    // exactly the graph a user runs.
    let (best_tail, raw) = match (best_tail, &tail_state) {
        (Some(t), Some((acts, raw_acts, _))) => {
            let t = t
                .rounded_f16_delta(&pinned_lite0()?)
                .map_err(|e| TrainError::Config(format!("rounding the tail to f16: {e}")))?;
            let before = score(&val_set, &raw, &GateCalibration::IDENTITY).stats();
            val_set = acts.pooled(&TailModel::from_host(&t, &plain)?, &raw_acts[1], &plain);
            if let Some(s) = &standardization {
                s.apply(&mut val_set);
            }
            let heads = GravCalModel::from_weights(&weights, &plain);
            let raw = run_heads(&heads, &val_set, &plain, 256, cfg.lambda_img);
            let after = score(&val_set, &raw, &GateCalibration::IDENTITY).stats();
            writeln!(
                log,
                "tail rounded to f16 differences: validation fused {:.4}° -> {:.4}°, image-only {:.4}° -> {:.4}°",
                before.fused.mean, after.fused.mean, before.image_only.mean, after.image_only.mean
            )
            .ok();
            (Some(t), raw)
        }
        (t, _) => (t, raw),
    };

    let val_uncalibrated = score(&val_set, &raw, &GateCalibration::IDENTITY);
    let calibration = if let Some(p) = cfg.gate_from.as_ref().filter(|_| cfg.calibrate_gate) {
        let fit = gate_calibration::fit_with_margin(&p.frames, &p.raw, cfg.gate_margin_z);
        writeln!(
            log,
            "gate calibrated on {} out-of-fold predictions of {} scenes ({} files): fused {:.2}° -> {:.2}°",
            p.frames.len(),
            out_of_fold::scene_set(&p.frames).len(),
            p.files.len(),
            fit.before_mean_deg,
            fit.after_mean_deg
        )
        .ok();
        fit
    } else if cfg.calibrate_gate && !val_set.is_empty() {
        CalibrationFit {
            out_of_scene: gate_calibration::out_of_scene(&val_set, &raw, cfg.gate_margin_z),
            ..gate_calibration::fit_with_margin(&val_set, &raw, cfg.gate_margin_z)
        }
    } else {
        let m = val_uncalibrated.stats().fused.mean;
        CalibrationFit {
            chosen: GateCalibration::IDENTITY,
            before_mean_deg: m,
            after_mean_deg: m,
            identity_feasible: true,
            good_prior_bins: Vec::new(),
            out_of_scene: None,
        }
    };
    let val = score(&val_set, &raw, &calibration.chosen);
    // Fine-tuned: the test frames (and, for export, train and validation) through the best tail.
    let tail = match (&tail_state, &finetune, best_tail) {
        (Some((acts, raw, _)), Some(_), Some(t)) => {
            let m = TailModel::from_host(&t, &plain)?;
            let raw_train = acts.pooled(&m, &raw[0], &plain);
            let raw_val = acts.pooled(&m, &raw[1], &plain);
            test_set = acts.pooled(&m, &raw[2], &plain);
            if let Some(s) = &standardization {
                s.apply(&mut test_set);
            }
            Some(TailOutcome {
                tail: t,
                raw_train,
                raw_val,
            })
        }
        // Frozen (--fusion-from): the loaded tail, and the features pooled through it at the
        // start (raw: a model from --init is not standardized again).
        (None, Some(base), _) if fusion_img.is_some() => Some(TailOutcome {
            tail: base.clone(),
            raw_train: train_set.clone(),
            raw_val: val_set.clone(),
        }),
        _ => None,
    };
    let test_outputs = (!test_set.is_empty()).then(|| {
        let m = GravCalModel::from_weights(&weights, &plain);
        let raw = run_heads(&m, &test_set, &plain, 256, cfg.lambda_img);
        (test_set.clone_labels(), raw)
    });
    let test = test_outputs
        .as_ref()
        .map(|(f, raw)| score(f, raw, &calibration.chosen));
    let seconds_per_epoch =
        history.iter().map(|h| h.seconds).sum::<f64>() / history.len().max(1) as f64;
    let peak = peak_rss_mib();
    writeln!(
        log,
        "best epoch {best_epoch}; gate calibration {:?} ({} fused {:.2}° -> {:.2}°); {seconds_per_epoch:.2} s/epoch, peak memory {peak:.0} MiB",
        calibration.chosen,
        if cfg.gate_from.is_some() && cfg.calibrate_gate {
            "out-of-fold"
        } else {
            "val"
        },
        calibration.before_mean_deg,
        calibration.after_mean_deg
    )
    .ok();
    writeln!(
        log,
        "validation, uncalibrated gate, by prior error:\n{}",
        crate::metrics::bins_table(&val_uncalibrated.bins())
    )
    .ok();
    writeln!(
        log,
        "validation, calibrated gate, by prior error:\n{}",
        crate::metrics::bins_table(&val.bins())
    )
    .ok();
    for b in &calibration.good_prior_bins {
        writeln!(
            log,
            "good-prior bin {}: {} frames in {} scenes, fused - prior {:+.3}°, with the scene margin {:+.3}° (must be <= 0)",
            b.bin, b.n, b.scenes, b.mean_diff_deg, b.upper_deg
        )
        .ok();
    }
    if let Some(o) = &calibration.out_of_scene {
        let bins: Vec<String> = o
            .bins
            .iter()
            .map(|b| format!("{} {:.2} vs {:.2} ({})", b.bin, b.fused, b.prior, b.n))
            .collect();
        writeln!(
            log,
            "gate calibration left out one validation scene at a time ({} folds, {} with delta on): fused {:.2}° vs prior {:.2}°; by prior error, fused vs prior: {}",
            o.scenes,
            o.folds_with_delta,
            o.fused_mean_deg,
            o.prior_mean_deg,
            bins.join(", ")
        )
        .ok();
    }
    Ok(TrainOutcome {
        weights,
        standardization,
        calibration,
        history,
        initial_val_loss,
        best_epoch,
        val_uncalibrated,
        val,
        test,
        summary,
        seconds_per_epoch,
        peak_rss_mib: peak,
        tail,
        test_outputs,
    })
}
