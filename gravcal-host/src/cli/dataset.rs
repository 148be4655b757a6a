//! `gravcal dataset build`.
use std::path::PathBuf;

use clap::{Args, Subcommand};
use gravcal_host::backbone::runtime::{Backbone, RuntimeOptions};
use gravcal_host::cli_backbone::{BackboneArg, resolve_backbone};
use gravcal_host::dataset::build::{BuildOptions, build};
use gravcal_host::dataset::{FeatureDtype, SplitSpec};
use gravcal_host::recording::PoseFrame;
use gravcal_nostd::mahony::MahonySettings;

/// `gravcal dataset ...`
#[derive(Debug, Subcommand)]
pub enum DatasetCommand {
    /// Labels, IMU priors and backbone features of every recording under a folder.
    Build(BuildArgs),
}

/// `gravcal dataset build`.
#[derive(Debug, Args)]
pub struct BuildArgs {
    /// Folder of recordings (Stray Scanner exports or EuRoC / TUM-VI folders), or one recording.
    #[arg(long)]
    pub recordings: PathBuf,
    /// Output dataset folder (an existing one is continued).
    #[arg(long)]
    pub out: PathBuf,
    /// Split of the sessions: `train/val/test` fractions (e.g. 0.7/0.15/0.15), or one split
    /// name for all (e.g. `test` for a held-out dataset). Sessions of one scene share a split.
    #[arg(long, default_value = "0.7/0.15/0.15")]
    pub split: String,
    /// Seed of the split.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Camera frame of Stray Scanner poses: `arkit` (X right, Y up, Z back; the app's) or `cv`.
    #[arg(long, default_value = "arkit")]
    pub pose_frame: String,
    /// Store features as f32 instead of f16.
    #[arg(long)]
    pub f32: bool,
    /// Cache the activation after MBConv block N (0-15) of the pinned Lite0, `[C, H, W]` per
    /// frame, instead of the pooled 1280-d feature: what fine-tuning blocks N+1.. starts from.
    #[arg(long, value_name = "N", conflicts_with = "backbone")]
    pub features_at: Option<usize>,
    /// Continuing a dataset: keep the split of every session already in it (and of its
    /// scene); only new sessions are split by `--split` (e.g. `--split train --keep-splits`
    /// adds training scenes without moving a validation or test scene).
    #[arg(long)]
    pub keep_splits: bool,
    #[command(flatten)]
    pub backbone: BackboneArg,
}

pub fn run(cmd: &DatasetCommand) -> Result<(), String> {
    match cmd {
        DatasetCommand::Build(a) => run_build(a),
    }
}

fn run_build(a: &BuildArgs) -> Result<(), String> {
    let split: SplitSpec = a.split.parse()?;
    let pose_frame = match a.pose_frame.as_str() {
        "arkit" => PoseFrame::Arkit,
        "cv" => PoseFrame::Cv,
        other => return Err(format!("--pose-frame `{other}`: expected arkit or cv")),
    };
    let path = match a.features_at {
        Some(block) => {
            let assets =
                gravcal_host::backbone::assets::Assets::from_env().map_err(|e| e.to_string())?;
            assets
                .ensure_block_backbone(block, &mut |m| eprintln!("{m}"))
                .map_err(|e| e.to_string())?
        }
        None => resolve_backbone(&a.backbone).map_err(|e| e.to_string())?,
    };
    let backbone = Backbone::load(&path, RuntimeOptions::default()).map_err(|e| e.to_string())?;
    let opts = BuildOptions {
        recordings: a.recordings.clone(),
        out: a.out.clone(),
        split,
        seed: a.seed,
        pose_frame,
        dtype: if a.f32 {
            FeatureDtype::F32
        } else {
            FeatureDtype::F16
        },
        mahony: MahonySettings::default(),
        keep_splits: a.keep_splits,
    };
    let bar = indicatif::ProgressBar::new(0);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} recordings {elapsed} {msg}")
            .map_err(|e| e.to_string())?,
    );
    let report = build(&opts, &backbone, &mut |done, total, name| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
        bar.set_message(name.to_string());
    })
    .map_err(|e| e.to_string())?;
    bar.finish_and_clear();
    for f in &report.failed {
        eprintln!("{}: skipped: {}", f.recording, f.reason);
    }
    eprintln!(
        "dataset: {} sessions built ({} frames, {:.1} frames/s), {} already there, {} failed; {} frames in {}",
        report.built.len(),
        report.frames_computed,
        report.frames_computed as f64 / report.backbone_s.max(1e-9),
        report.skipped.len(),
        report.failed.len(),
        report.frames,
        a.out.display()
    );
    let summary = std::fs::read_to_string(a.out.join("summary.json")).unwrap_or_default();
    println!("{summary}");
    Ok(())
}
