//! `gravcal eval`.
use std::path::PathBuf;

use clap::Args;
use gravcal_host::backbone::runtime::{Backbone, RuntimeOptions};
use gravcal_host::cli_backbone::{BackboneArg, resolve_model_backbone};
use gravcal_host::dataset::Split;
use gravcal_host::evaluate::evaluate;
use gravcal_host::model::{Model, default_model_dir};
use gravcal_host::report::write_report;
use gravcal_host::test_time_augmentation::Tta;

/// `gravcal eval`.
#[derive(Args, Debug)]
pub struct EvalArgs {
    /// Dataset folder (`gravcal dataset build`).
    #[arg(long)]
    pub dataset: PathBuf,
    /// Model folder (default: the shipped `models/default`, fitted on hand-held sessions;
    /// `models/mav` has its gate fitted for MAV forward cameras).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Report folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Split to evaluate.
    #[arg(long, default_value = "test")]
    pub split: String,
    /// Skip the VP estimator (it is the slowest part).
    #[arg(long)]
    pub no_vp: bool,
    /// Skip the latency measurement (no backbone needed).
    #[arg(long)]
    pub no_latency: bool,
    /// Test-time augmentation: recompute the features from each frame's image and average the
    /// model's answers on it mirrored and/or turned by quarter turns
    /// (`gravcal_host::test_time_augmentation`; 1, 2, 4 or 8 backbone passes per frame).
    #[arg(long, value_enum, default_value = "none")]
    pub tta: Tta,
    #[command(flatten)]
    pub backbone: BackboneArg,
}

pub fn run(a: &EvalArgs) -> Result<(), String> {
    let split: Split = a.split.parse()?;
    let model = Model::load(&a.model.clone().unwrap_or_else(default_model_dir))
        .map_err(|e| e.to_string())?;
    if a.no_latency && a.tta != Tta::None {
        return Err("--tta needs the backbone: drop --no-latency".into());
    }
    let backbone = if a.no_latency {
        None
    } else {
        let path = resolve_model_backbone(&a.backbone, &model).map_err(|e| e.to_string())?;
        Some(Backbone::load(&path, RuntimeOptions::default()).map_err(|e| e.to_string())?)
    };
    let (frames, latency) = evaluate(
        &a.dataset,
        split,
        &model,
        backbone.as_ref(),
        !a.no_vp,
        a.tta,
    )
    .map_err(|e| e.to_string())?;
    write_report(&a.out, &frames, Some(latency)).map_err(|e| e.to_string())?;
    let md = std::fs::read_to_string(a.out.join("report.md")).unwrap_or_default();
    println!("{md}");
    eprintln!(
        "eval: {} frames; report in {}",
        frames.len(),
        a.out.display()
    );
    Ok(())
}
