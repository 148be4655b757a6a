//! One whole `gravcal-train` run: open the dataset, optionally load `--init`, train, export.

use crate::backbone_tail::pinned_lite0;
use crate::data::Frames;
use crate::error::TrainError;
use crate::export::{Manifest, load_model_dir, write_model_dir};
use crate::train::{TrainConfig, train};
use gravcal_host::backbone::finetuned_tail::BackboneTail;
use gravcal_host::dataset::{Dataset, Split};
use std::io::Write;
use std::path::PathBuf;

/// Default size of the int8 calibration subset of the train split: every training frame.
/// (On the default model's test split a 512-frame subset gave int8 vs f32 P99 4.96°, all 2340
/// training frames 1.23°; calibrating is one f32 pass, so there is no reason to subsample.)
pub const DEFAULT_CALIBRATION_FRAMES: usize = usize::MAX;

/// What a run needs beyond [`TrainConfig`].
#[derive(Clone, Debug)]
pub struct RunArgs {
    /// Dataset folder.
    pub dataset: PathBuf,
    /// Output model folder.
    pub out: PathBuf,
    /// Model folder to start from.
    pub init: Option<PathBuf>,
    /// Training settings (`init` is filled from [`RunArgs::init`]).
    pub config: TrainConfig,
    /// int8 calibration frames.
    pub calibration_frames: usize,
    /// Command line, for the manifest.
    pub command_line: String,
    /// Echo the log to stderr.
    pub echo: bool,
    /// Out-of-fold prediction files to fit the gate on (`--gate-from`; empty: the validation
    /// split).
    pub gate_from: Vec<PathBuf>,
    /// Out-of-fold prediction files whose image estimates the gate and the correction of the
    /// `--init` model are trained on (`--fusion-from`; empty: none).
    pub fusion_from: Vec<PathBuf>,
}

/// Writes to stderr (optionally) and keeps a copy.
struct Tee {
    echo: bool,
    text: Vec<u8>,
}

impl Write for Tee {
    fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
        if self.echo {
            std::io::stderr().write_all(b)?;
        }
        self.text.extend_from_slice(b);
        Ok(b.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

/// The tail of the pinned Lite0 after the block whose activation `ds` caches
/// (`feature_output` `block_N`).
pub fn pinned_tail(ds: &Dataset) -> Result<BackboneTail, TrainError> {
    let block: usize = ds
        .meta
        .feature_output
        .strip_prefix("block_")
        .and_then(|n| n.parse().ok())
        .ok_or_else(|| TrainError::BadDataset {
            path: ds.root.clone(),
            message: format!(
                "features `{}` of shape {:?} are not a Lite0 block activation (`block_N`)",
                ds.meta.feature_output, ds.meta.feature_shape
            ),
        })?;
    BackboneTail::of(&pinned_lite0()?, block + 1)
        .map_err(|e| TrainError::Config(format!("pinned backbone: {e}")))
}

/// Runs training and export; returns the manifest written.
pub fn run(args: &RunArgs) -> Result<Manifest, TrainError> {
    let ds = Dataset::open(&args.dataset, None)?;
    let mut cfg = args.config.clone();
    if let Some(dir) = &args.init {
        let loaded = load_model_dir(dir)?;
        // A model with a fine-tuned backbone tail is adapted tail and all, from its own tail:
        // its heads mean nothing on features of another backbone.
        if let Some(name) = loaded
            .manifest
            .pointer("/backbone/tail")
            .and_then(|v| v.as_str())
        {
            if ds.meta.feature_shape.len() != 3 {
                return Err(TrainError::Config(format!(
                    "--init {} fine-tuned the backbone tail: adapt it on a dataset of block \
                     activations (gravcal dataset build --features-at N), not on `{}` features",
                    dir.display(),
                    ds.meta.feature_output
                )));
            }
            let path = dir.join(name);
            let bytes = std::fs::read(&path).map_err(|e| TrainError::io(&path, e))?;
            let tail = BackboneTail::from_safetensors(&bytes, &pinned_lite0()?, &path)
                .map_err(|e| TrainError::bad_file(&path, e.to_string()))?;
            cfg.tail = Some(tail);
        }
        cfg.init = Some(loaded.weights);
    }
    if ds.meta.feature_shape.len() == 3 && cfg.tail.is_none() {
        cfg.tail = Some(pinned_tail(&ds)?);
    }
    if !args.gate_from.is_empty() {
        cfg.gate_from = Some(crate::out_of_fold::read_predictions(&args.gate_from)?);
    }
    if !args.fusion_from.is_empty() {
        cfg.fusion_from = Some(crate::out_of_fold::read_predictions(&args.fusion_from)?);
    }
    let mut log = Tee {
        echo: args.echo,
        text: Vec::new(),
    };
    writeln!(
        log,
        "gravcal-train {}: {}",
        env!("CARGO_PKG_VERSION"),
        args.command_line
    )
    .ok();
    let outcome = train(&ds, &cfg, &mut log)?;
    let train_idx = crate::train::split_rows(&ds, &cfg)?.0;
    let (raw_train, raw_val) = match &outcome.tail {
        Some(t) => (t.raw_train.clone(), t.raw_val.clone()),
        None => (
            Frames::from_dataset(&ds, &train_idx)?,
            Frames::from_dataset(&ds, &ds.split_indices(Split::Val))?,
        ),
    };
    let m = write_model_dir(
        &args.out,
        &outcome,
        &cfg,
        &ds.meta,
        &raw_train,
        &raw_val,
        args.calibration_frames,
        &args.command_line,
        &String::from_utf8_lossy(&log.text),
    )?;
    if let (Some(fold), Some((frames, raw))) = (cfg.hold_out_fold, &outcome.test_outputs) {
        let path = args.out.join(crate::out_of_fold::PREDICTIONS_FILE);
        crate::out_of_fold::write_predictions(&path, frames, raw)?;
        writeln!(
            log,
            "fold {}/{}: raw outputs on the {} held-out frames written to {}",
            fold.k,
            fold.n,
            frames.len(),
            path.display()
        )
        .ok();
    }
    if let Some(p) = &m.int8_vs_f32 {
        writeln!(
            log,
            "int8 vs f32 on validation: mean {:.3}°, P99 {:.3}°, mean |Δτ| {:.4}; int8 blob {} bytes",
            p.mean_deg, p.p99_deg, p.mean_abs_dtau, m.blob_bytes.int8
        )
        .ok();
    }
    Ok(m)
}
