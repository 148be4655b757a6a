//! `gravcal procedural-scenes`: furnished rooms as HDR panoramas (`gravcal_host::procedural_scene`),
//! a training-only source of indoor scenes for `gravcal simulate --panoramas DIR`.
use std::path::PathBuf;

use clap::Args;
use gravcal_host::procedural_scene::{RoomSettings, write_rooms};

/// `gravcal procedural-scenes`.
#[derive(Args, Debug)]
pub struct ProceduralScenesArgs {
    /// Output folder (created if missing; rooms already there are kept).
    #[arg(long)]
    pub out: PathBuf,
    /// Rooms to write.
    #[arg(long, default_value_t = 40)]
    pub count: usize,
    /// Seed of every random draw (room i of a seed is always the same room).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Panorama width in pixels (height = width / 2).
    #[arg(long, default_value_t = 1024)]
    pub width: usize,
    /// Also write each room tone-mapped as `<name>.png` into this folder (not into `--out`).
    #[arg(long, value_name = "DIR")]
    pub preview: Option<PathBuf>,
}

pub fn run(a: &ProceduralScenesArgs) -> Result<(), String> {
    let settings = RoomSettings {
        count: a.count,
        seed: a.seed,
        width: a.width,
    };
    let bar = indicatif::ProgressBar::new(a.count as u64);
    let paths = write_rooms(&a.out, &settings, a.preview.as_deref(), |_, _| bar.inc(1))
        .map_err(|e| e.to_string())?;
    bar.finish_and_clear();
    println!("{} rooms in {}", paths.len(), a.out.display());
    Ok(())
}
