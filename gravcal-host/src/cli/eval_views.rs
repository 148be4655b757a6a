//! `gravcal eval-views`: the image branch on views at uniformly random orientations of the
//! model's held-out panoramas (`gravcal_host::view_eval`, the trainer issue's probe protocol).
use std::path::PathBuf;

use clap::Args;
use gravcal_host::atomic::write_atomic;
use gravcal_host::backbone::runtime::{Backbone, RuntimeOptions};
use gravcal_host::cli_backbone::{BackboneArg, resolve_model_backbone};
use gravcal_host::model::{Model, default_model_dir};
use gravcal_host::panorama::{Panorama, list_panoramas};
use gravcal_host::predict::Predictor;
use gravcal_host::stats::ErrorStats;
use gravcal_host::test_time_augmentation::Tta;
use gravcal_host::view_eval::{
    ViewOptions, ViewResult, ViewSplit, evaluate_panorama, scenes_in_order,
};

/// `gravcal eval-views`.
#[derive(Args, Debug)]
pub struct EvalViewsArgs {
    /// Folder of equirectangular panoramas; may be repeated. Only those of the model's split
    /// are used (`manifest.json` → `data.<split>_scenes`; for `outside`, those of no split).
    #[arg(long, required = true)]
    pub panoramas: Vec<PathBuf>,
    /// Split of the model whose scenes are used: `val`, `test`, or `outside` (panoramas whose
    /// scene is in none of the model's train, val and test lists: never trained on, never used
    /// to choose or calibrate the model — the probes' "other panoramas").
    #[arg(long, default_value = "val")]
    pub split: String,
    /// Model folder (default: the shipped `models/default`, fitted on hand-held sessions;
    /// `models/mav` has its gate fitted for MAV forward cameras).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Views per panorama.
    #[arg(long, default_value_t = 50)]
    pub views: usize,
    /// Seed of every random draw.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Per-view CSV (scene, view, fov_deg, upright_err_deg, image_err_deg), written atomically.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Test-time augmentation: average the answers on the view mirrored and/or turned by
    /// quarter turns (`gravcal_host::test_time_augmentation`; 1, 2, 4 or 8 backbone passes).
    #[arg(long, value_enum, default_value = "none")]
    pub tta: Tta,
    /// Level each panorama first (as `gravcal simulate --level`).
    #[arg(long)]
    pub level: bool,
    #[command(flatten)]
    pub backbone: BackboneArg,
}

fn line(name: &str, r: &[&ViewResult]) -> String {
    let img = ErrorStats::of(&r.iter().map(|v| v.image_err_deg).collect::<Vec<_>>());
    let up = ErrorStats::of(&r.iter().map(|v| v.upright_err_deg).collect::<Vec<_>>());
    format!(
        "| {name} | {} | {:.2} / {:.2} / {:.2} | {:.2} / {:.2} |",
        img.n, img.mean, img.median, img.p90, up.mean, up.median
    )
}

pub fn run(a: &EvalViewsArgs) -> Result<(), String> {
    let model = Model::load(&a.model.clone().unwrap_or_else(default_model_dir))
        .map_err(|e| e.to_string())?;
    let split = ViewSplit::from_manifest(&model.manifest, &a.split)
        .map_err(|e| format!("{}: {e}", model.dir.display()))?;
    let mut files = Vec::new();
    for dir in &a.panoramas {
        for p in list_panoramas(dir).map_err(|e| format!("{}: {e}", dir.display()))? {
            let stem = p.file_stem().and_then(|s| s.to_str()).unwrap_or_default();
            if split.includes(stem) {
                files.push(p);
            }
        }
    }
    if files.is_empty() {
        return Err(match &split {
            ViewSplit::Outside(_) => format!(
                "no panorama in {:?} whose scene is outside the model's splits",
                a.panoramas
            ),
            ViewSplit::Listed(scenes) => format!(
                "no panorama of the {} scenes ({}) in {:?}",
                a.split,
                scenes.join(", "),
                a.panoramas
            ),
        });
    }
    let path = resolve_model_backbone(&a.backbone, &model).map_err(|e| e.to_string())?;
    let backbone = Backbone::load(&path, RuntimeOptions::default()).map_err(|e| e.to_string())?;
    let predictor = Predictor::new(backbone, model).map_err(|e| e.to_string())?;
    let opts = ViewOptions {
        views: a.views,
        seed: a.seed,
        tta: a.tta,
        ..ViewOptions::default()
    };
    let mut all = Vec::new();
    for (i, f) in files.iter().enumerate() {
        let mut pano = Panorama::load(f).map_err(|e| format!("{}: {e}", f.display()))?;
        if a.level {
            let (p, m, _) = gravcal_host::panorama_level::auto_level(
                pano,
                &gravcal_host::panorama_level::LevelSettings::default(),
            );
            pano = p;
            eprintln!(
                "eval-views: {} {}",
                pano.name,
                gravcal_host::panorama_level::verdict(&m.map_err(|e| e.to_string()))
            );
        }
        eprintln!("eval-views: {} ({}/{})", pano.name, i + 1, files.len());
        all.extend(evaluate_panorama(&predictor, &pano, &opts).map_err(|e| e.to_string())?);
    }
    if let Some(out) = &a.out {
        write_atomic(out, |w| {
            let mut c = csv::Writer::from_writer(w);
            c.write_record([
                "scene",
                "view",
                "fov_deg",
                "upright_err_deg",
                "image_err_deg",
            ])?;
            for r in &all {
                c.write_record([
                    r.scene.clone(),
                    r.view.to_string(),
                    format!("{:.3}", r.fov_deg),
                    format!("{:.4}", r.upright_err_deg),
                    format!("{:.4}", r.image_err_deg),
                ])?;
            }
            c.flush()?;
            Ok::<(), std::io::Error>(())
        })
        .map_err(|e| format!("{}: {e}", out.display()))?;
    }
    let scenes = scenes_in_order(&all);
    println!(
        "image-only{} on {} views per panorama at uniformly random orientations (FOV {}-{}°, seed {}), {} panoramas ({} scenes) of the model's {} split\n",
        match opts.tta {
            Tta::None => String::new(),
            t => format!(" (test-time augmentation {t:?})"),
        },
        opts.views,
        opts.fov_deg.0,
        opts.fov_deg.1,
        opts.seed,
        files.len(),
        scenes.len(),
        a.split
    );
    println!(
        "| scene | views | image-only mean / median / P90 ° | assume upright mean / median ° |"
    );
    println!("|---|---:|---:|---:|");
    for name in scenes {
        let r: Vec<&ViewResult> = all.iter().filter(|v| v.scene == name).collect();
        println!("{}", line(name, &r));
    }
    println!("{}", line("**all**", &all.iter().collect::<Vec<_>>()));
    Ok(())
}
