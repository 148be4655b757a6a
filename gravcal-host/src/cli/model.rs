//! `gravcal model`: what a firmware build takes from a model folder.
use std::io::Write;
use std::path::PathBuf;

use clap::{Args, Subcommand, ValueEnum};
use gravcal_host::atomic::write_atomic;
use gravcal_host::model::{Model, default_model_dir};

/// `gravcal model ...`.
#[derive(Subcommand, Debug)]
pub enum ModelCommand {
    /// Write the heads as a GCHD blob (f32: written from `weights.safetensors`, the bytes the
    /// host evaluates; int8: `heads_int8.gchd`), for `include_bytes!` in firmware.
    Blob(BlobArgs),
}

/// Precision of the blob.
#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum Precision {
    F32,
    Int8,
}

/// `gravcal model blob`.
#[derive(Args, Debug)]
pub struct BlobArgs {
    /// Model folder (default: the shipped `models/default`, fitted on hand-held sessions;
    /// `models/mav` has its gate fitted for MAV forward cameras).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Precision.
    #[arg(long, value_enum)]
    pub precision: Precision,
    /// Output file (written atomically).
    #[arg(long)]
    pub out: PathBuf,
}

pub fn run(c: &ModelCommand) -> Result<(), String> {
    match c {
        ModelCommand::Blob(a) => {
            let model = Model::load(&a.model.clone().unwrap_or_else(default_model_dir))
                .map_err(|e| e.to_string())?;
            let bytes = model.blob_bytes(matches!(a.precision, Precision::Int8));
            write_atomic(&a.out, |w| w.write_all(bytes))
                .map_err(|e: std::io::Error| format!("{}: {e}", a.out.display()))?;
            let d = model
                .blob(matches!(a.precision, Precision::Int8))
                .map_err(|e| e.to_string())?
                .dims();
            eprintln!(
                "{}: {} bytes, {:?} heads (C={}, H_p={}, H_c={}, H_i={})",
                a.out.display(),
                bytes.len(),
                a.precision,
                d.features,
                d.prior_hidden,
                d.corr_hidden,
                d.img_hidden
            );
            Ok(())
        }
    }
}
