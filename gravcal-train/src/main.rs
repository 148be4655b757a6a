//! `gravcal-train`: trains the GravCal heads on a dataset of cached features and writes a model
//! directory (see `gravcal_train::export`).

use clap::Parser;
use gravcal_train::recalibrate::recalibrate;
use gravcal_train::requantize::requantize;
use gravcal_train::run::{DEFAULT_CALIBRATION_FRAMES, RunArgs, run};
use gravcal_train::train::TrainConfig;
use std::path::PathBuf;
use std::process::ExitCode;

/// Train the GravCal heads (paper section 4) and export them for gravcal-nostd.
#[derive(Parser, Debug)]
#[command(name = "gravcal-train", version)]
struct Cli {
    /// Dataset folder (dataset.json, index.csv, sessions/).
    #[arg(long)]
    dataset: PathBuf,
    /// Output model folder.
    #[arg(long)]
    out: PathBuf,
    /// Epochs.
    #[arg(long, default_value_t = 50)]
    epochs: usize,
    /// Batch size.
    #[arg(long, default_value_t = 64)]
    batch: usize,
    /// Peak learning rate of the heads (cosine-annealed to 0).
    #[arg(long, default_value_t = 5e-5)]
    lr_heads: f64,
    /// Peak learning rate of the backbone tail, cosine-annealed to 0 (datasets of block
    /// activations, `gravcal dataset build --features-at N`: blocks N+1.. and the head
    /// convolution are fine-tuned).
    #[arg(long, default_value_t = 2e-6)]
    lr_backbone: f64,
    /// Seed of initialisation and shuffling.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// With a block-activation dataset: add a spatial neck of K channels (1×1 conv + ReLU6
    /// after the head convolution) and give the heads its flattened K×7×7 map instead of the
    /// globally pooled feature.
    #[arg(long, value_name = "K")]
    spatial_neck: Option<usize>,
    /// Start from a trained model folder (Group II adaptation).
    #[arg(long)]
    init: Option<PathBuf>,
    /// Train on only the first N frames of the train split.
    #[arg(long)]
    finetune_frames: Option<usize>,
    /// Hidden widths H_p,H_c,H_i (default 32,128,256).
    #[arg(long, value_parser = parse_hidden)]
    hidden: Option<(usize, usize, usize)>,
    /// Do not standardize features per channel.
    #[arg(long)]
    no_standardize: bool,
    /// Do not calibrate the gate on the validation split.
    #[arg(long)]
    no_gate_calibration: bool,
    /// int8 activation-calibration frames, a seeded subset of the train split (default:
    /// every training frame).
    #[arg(long)]
    calibration_frames: Option<usize>,
    /// Weight of the image branch's own loss `λ_img` (the paper: 0.2). Larger values make the
    /// fine-tuned backbone tail learn gravity from the image itself rather than mainly the
    /// correction of the prior.
    #[arg(long, default_value_t = gravcal_train::loss::LAMBDA_IMG)]
    lambda_img: f32,
    /// Keep an exponential moving average of the weights with this per-step decay (e.g.
    /// 0.998) and validate, choose the best epoch and export with the averaged weights.
    #[arg(long, value_name = "DECAY")]
    ema: Option<f64>,
    /// Stochastic weight averaging: from the start of epoch E on, validate, choose the best
    /// epoch and export with the uniform average of the weights after every step since then
    /// (earlier epochs with the raw weights).
    #[arg(long, value_name = "E", conflicts_with = "ema")]
    swa_from: Option<usize>,
    /// The gate calibration's margin for unseen scenes: each good-prior bin's mean of
    /// fused − prior plus Z scene-clustered standard errors must be ≤ 0 (0: the mean alone).
    #[arg(long, value_name = "Z", default_value_t = gravcal_train::gate_calibration::MARGIN_Z)]
    gate_margin: f64,
    /// Train only the first N epochs of the `--epochs` cosine schedule (the best epoch is
    /// chosen among them): a run that overfits after a few epochs, at the same learning rates.
    #[arg(long, value_name = "N")]
    stop_after: Option<usize>,
    /// Hold fold K of N of the training split's scenes out of training (in place of the test
    /// split) and write the model's raw outputs on it to `out_of_fold.csv` in `--out`: one of
    /// the N runs whose predictions `--gate-from` fits the gate on.
    #[arg(long, value_name = "K/N")]
    hold_out_fold: Option<gravcal_train::out_of_fold::Fold>,
    /// Fit the gate calibration on these out-of-fold predictions (the `out_of_fold.csv` of the
    /// `--hold-out-fold 1/N` .. `N/N` runs, comma-separated) instead of on the validation
    /// split.
    #[arg(long, value_name = "FILES", value_delimiter = ',', conflicts_with_all = [
        "hold_out_fold", "no_gate_calibration",
    ])]
    gate_from: Vec<PathBuf>,
    /// Train the gate and the correction of the `--init` model again on out-of-fold image
    /// estimates (the `out_of_fold.csv` of the `--hold-out-fold` runs, comma-separated): its
    /// backbone tail and image head stay frozen, each training frame's image estimate in the
    /// fusion is the one of the fold model that did not see its scene, and `L_img` is off.
    #[arg(long, value_name = "FILES", value_delimiter = ',', requires = "init", conflicts_with_all = [
        "hold_out_fold", "gate_from", "spatial_neck",
    ])]
    fusion_from: Vec<PathBuf>,
    /// What `--fusion-from` trains: `correction` (PriorMLP and the correction head) or
    /// `output` (only the correction head's output layer, δ and the τ logit).
    #[arg(long, value_enum, default_value_t = gravcal_train::out_of_fold::FusionLayers::Correction, requires = "fusion_from")]
    fusion_layers: gravcal_train::out_of_fold::FusionLayers,
    /// Do not train: write the int8 blob of this trained model folder again with the current
    /// quantization, calibrated on the train split of `--dataset` (pooled features of the
    /// model's own backbone), into `--out` (may be the same folder).
    #[arg(long, value_name = "MODEL_DIR", conflicts_with_all = [
        "epochs", "batch", "lr_heads", "lr_backbone", "seed", "spatial_neck", "init",
        "finetune_frames", "hidden", "no_standardize", "no_gate_calibration", "lambda_img", "ema",
        "swa_from", "stop_after", "gate_margin", "hold_out_fold", "gate_from", "fusion_from",
    ])]
    requantize: Option<PathBuf>,
    /// Do not train: fit the gate calibration of this trained model folder again on the
    /// validation split of `--dataset` (pooled features of the model's own backbone) with
    /// `--gate-margin`, relative to the model as it is, and write it into `--out` (may be the
    /// same folder); the int8 blob is requantized from the dataset's train split (its
    /// validation frames when it has none).
    #[arg(long, value_name = "MODEL_DIR", conflicts_with_all = [
        "epochs", "batch", "lr_heads", "lr_backbone", "seed", "spatial_neck", "init",
        "finetune_frames", "hidden", "no_standardize", "no_gate_calibration", "lambda_img", "ema",
        "swa_from", "stop_after", "hold_out_fold", "gate_from", "fusion_from", "requantize",
    ])]
    recalibrate: Option<PathBuf>,
}

fn parse_hidden(s: &str) -> Result<(usize, usize, usize), String> {
    let v: Vec<usize> = s
        .split(',')
        .map(|p| p.trim().parse::<usize>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("--hidden `{s}`: expected three integers H_p,H_c,H_i"))?;
    match v.as_slice() {
        &[p, c, i] if [p, c, i].iter().all(|&h| (1..=1024).contains(&h)) => Ok((p, c, i)),
        _ => Err(format!("--hidden `{s}`: expected three widths in 1..=1024")),
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let command_line = std::env::args().collect::<Vec<_>>().join(" ");
    let calibration_frames = cli.calibration_frames.unwrap_or(DEFAULT_CALIBRATION_FRAMES);
    if let Some(model) = &cli.requantize {
        return match requantize(
            model,
            &cli.dataset,
            &cli.out,
            calibration_frames,
            &command_line,
        ) {
            Ok(r) => {
                let q = &r.manifest["quantization"];
                eprintln!(
                    "wrote {} (FiLM equalization alpha {}, int8 vs f32 on validation: {})",
                    cli.out.display(),
                    q["film_equalization"]["alpha"],
                    r.manifest["int8_vs_f32"]
                );
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("gravcal-train: {e}");
                ExitCode::FAILURE
            }
        };
    }
    if let Some(model) = &cli.recalibrate {
        return match recalibrate(
            model,
            &cli.dataset,
            &cli.out,
            cli.gate_margin,
            calibration_frames,
            &command_line,
        ) {
            Ok(r) => {
                let m = &r.manifest;
                eprintln!(
                    "wrote {}: gate {:?} on top of the model's ({} validation frames of {} \
                     scenes): fused {:.2}° -> {:.2}° (prior {:.2}°); now {}",
                    cli.out.display(),
                    r.fit.chosen,
                    m["recalibrated"]["validation_frames"],
                    m["recalibrated"]["validation_scenes"],
                    r.fit.before_mean_deg,
                    r.fit.after_mean_deg,
                    m["validation"]["variants"]["prior"]["mean"]
                        .as_f64()
                        .unwrap_or(f64::NAN),
                    m["gate_calibration"]["chosen"],
                );
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("gravcal-train: {e}");
                ExitCode::FAILURE
            }
        };
    }
    let args = RunArgs {
        dataset: cli.dataset,
        out: cli.out.clone(),
        init: cli.init,
        config: TrainConfig {
            epochs: cli.epochs,
            batch: cli.batch,
            lr_heads: cli.lr_heads,
            lr_backbone: cli.lr_backbone,
            seed: cli.seed,
            hidden: cli.hidden,
            init: None,
            finetune_frames: cli.finetune_frames,
            standardize: !cli.no_standardize,
            calibrate_gate: !cli.no_gate_calibration,
            progress: true,
            tail: None,
            neck_channels: cli.spatial_neck,
            lambda_img: cli.lambda_img,
            ema: cli.ema,
            swa_from: cli.swa_from,
            stop_after: cli.stop_after,
            gate_margin_z: cli.gate_margin,
            hold_out_fold: cli.hold_out_fold,
            gate_from: None,
            fusion_from: None,
            fusion_layers: cli.fusion_layers,
        },
        gate_from: cli.gate_from,
        fusion_from: cli.fusion_from,
        calibration_frames,
        command_line,
        echo: true,
    };
    match run(&args) {
        Ok(m) => {
            eprintln!(
                "wrote {} (best epoch {}, validation fused mean {:.2}°, {:.2} s/epoch, peak {:.0} MiB)",
                cli.out.display(),
                m.best_epoch,
                m.validation.variants.fused.mean,
                m.seconds_per_epoch,
                m.peak_rss_mib
            );
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("gravcal-train: {e}");
            ExitCode::FAILURE
        }
    }
}
