//! `gravcal panorama-level`: how far each panorama's zenith is from the scene's vertical
//! (`gravcal_host::panorama_level`), as a table and optionally a TSV.
use std::path::PathBuf;

use clap::Args;
use gravcal_host::panorama::{Panorama, list_panoramas};
use gravcal_host::panorama_level::{LevelSettings, measure};
use rayon::prelude::*;

/// `gravcal panorama-level`.
#[derive(Args, Debug)]
pub struct PanoramaLevelArgs {
    /// Folder of equirectangular panoramas; may be repeated.
    #[arg(long, required = true)]
    pub panoramas: Vec<PathBuf>,
    /// Also write the table as tab-separated values (atomically).
    #[arg(long, value_name = "TSV")]
    pub out: Option<PathBuf>,
    /// Seed of the RANSAC draws and the renderer's jitter.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

pub fn run(a: &PanoramaLevelArgs) -> Result<(), String> {
    let mut files = Vec::new();
    for dir in &a.panoramas {
        files.extend(list_panoramas(dir).map_err(|e| format!("{}: {e}", dir.display()))?);
    }
    if files.is_empty() {
        return Err("no panoramas (.hdr, .exr, .jpg, .png) in the given folders".into());
    }
    let settings = LevelSettings {
        seed: a.seed,
        ..LevelSettings::default()
    };
    let bar = indicatif::ProgressBar::new(files.len() as u64);
    let rows: Vec<(
        String,
        Result<gravcal_host::panorama_level::Levelness, String>,
    )> = files
        .par_iter()
        .map(|p| {
            let r = Panorama::load(p)
                .map_err(|e| e.to_string())
                .and_then(|pano| measure(&pano, &settings).map_err(|e| e.to_string()));
            bar.inc(1);
            (p.display().to_string(), r)
        })
        .collect();
    bar.finish_and_clear();
    let mut tsv = String::from(
        "file\ttilt_deg\tazimuth_deg\tsplit_half_deg\tinliers\tcandidates\tvertical_x\tvertical_y\tvertical_z\terror\n",
    );
    println!("| panorama | tilt (°) | azimuth (°) | split-half (°) | inlier segments |");
    println!("|---|---:|---:|---:|---:|");
    for (file, r) in &rows {
        let name = std::path::Path::new(file)
            .file_name()
            .map_or_else(|| file.clone(), |n| n.to_string_lossy().into_owned());
        match r {
            Ok(l) => {
                let half = l
                    .split_half_deg
                    .map_or("—".to_string(), |d| format!("{d:.2}"));
                println!(
                    "| {name} | {:.2} | {:.0} | {half} | {} |",
                    l.tilt_deg, l.azimuth_deg, l.inliers
                );
                tsv.push_str(&format!(
                    "{file}\t{:.4}\t{:.2}\t{}\t{}\t{}\t{:.6}\t{:.6}\t{:.6}\t\n",
                    l.tilt_deg,
                    l.azimuth_deg,
                    l.split_half_deg
                        .map_or(String::new(), |d| format!("{d:.4}")),
                    l.inliers,
                    l.candidates,
                    l.vertical[0],
                    l.vertical[1],
                    l.vertical[2]
                ));
            }
            Err(e) => {
                println!("| {name} | — | — | — | {e} |");
                tsv.push_str(&format!("{file}\t\t\t\t\t\t\t\t\t{e}\n"));
            }
        }
    }
    if let Some(out) = &a.out {
        gravcal_host::atomic::write_atomic(out, |w| std::io::Write::write_all(w, tsv.as_bytes()))
            .map_err(|e| format!("{}: {e}", out.display()))?;
    }
    Ok(())
}
