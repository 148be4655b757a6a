//! Writes the firmware example's assets into `DIR` (atomically, each file renamed into place;
//! see `gravcal_host::firmware_assets`):
//!
//! ```text
//! gravcal-firmware-assets [--platform phone|mav] [--render-features] [--panorama FILE] [--backbone ONNX] [--model DIR] DIR
//! ```
//!
//! `--platform` picks the stream (a phone in the hand, or a multirotor in cruise with a forward
//! camera) and the model whose heads the firmware embeds (`models/default`, `models/mav`);
//! the firmware's assets are `firmware-example/assets` and `firmware-example/assets-mav`.
//!
//! - `--render-features` first renders the example's camera frames from the held-out registry
//!   panorama and runs the backbone on them, writing `rendered-features.bin`, its provenance
//!   `rendered-features.json` and a contact sheet `rendered-frames.jpg` (needs the model's
//!   backbone, fetched or written on first use, and the registry panoramas of `.ci/fetch-panoramas`);
//! - then, always: `frames.bin`, `heads_f32.bin` and `expected-output.txt` from
//!   `DIR/rendered-features.bin` and the model's int8 heads (default: the platform's model), which
//!   the firmware embeds as they are. This step needs neither backbone nor panorama.
use clap::Parser;
use gravcal_host::atomic::write_atomic;
use gravcal_host::backbone::assets::sha256_file;
use gravcal_host::backbone::runtime::{Backbone, RuntimeOptions};
use gravcal_host::cli_backbone::{BackboneArg, resolve_model_backbone};
use gravcal_host::firmware_assets::{
    PANORAMA_FILE, Platform, RENDER_HFOV_DEG, RENDER_SEED, RenderedFeatures, SIM_SEED, generate,
    render_camera, render_features,
};
use gravcal_host::model::Model;
use gravcal_host::panorama::{Panorama, registry_panorama_dir};
use gravcal_host::render::{RenderSettings, write_jpeg};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Parser, Debug)]
#[command(about = "Writes the firmware example's assets (see gravcal_host::firmware_assets)")]
struct Args {
    /// The simulated platform: `phone` (hand-held, rear camera, models/default) or `mav`
    /// (multirotor cruise, forward camera, models/mav).
    #[arg(long, value_enum, default_value = "phone")]
    platform: Platform,
    /// Render the frames and run the backbone first (writes rendered-features.bin).
    #[arg(long)]
    render_features: bool,
    /// Panorama to render (default: the registry's blender_courtyard.exr, a held-out scene).
    #[arg(long)]
    panorama: Option<PathBuf>,
    /// Model folder whose heads_int8.gchd the firmware embeds (default: the platform's).
    #[arg(long)]
    model: Option<PathBuf>,
    #[command(flatten)]
    backbone: BackboneArg,
    /// Asset folder (firmware-example/assets).
    dir: PathBuf,
}

fn model_dir(args: &Args) -> PathBuf {
    args.model
        .clone()
        .unwrap_or_else(|| args.platform.model_dir())
}

fn write_file(path: &Path, bytes: &[u8]) -> Result<(), String> {
    write_atomic(path, |w| -> std::io::Result<()> { w.write_all(bytes) })
        .map_err(|e| format!("writing {}: {e}", path.display()))?;
    println!("{} ({} bytes)", path.display(), bytes.len());
    Ok(())
}

fn render(args: &Args) -> Result<(), String> {
    let pano_path = match &args.panorama {
        Some(p) => p.clone(),
        None => registry_panorama_dir()
            .map_err(|e| e.to_string())?
            .join(PANORAMA_FILE),
    };
    let pano = Panorama::load(&pano_path).map_err(|e| e.to_string())?;
    // The model's own backbone (its fine-tuned tail, if it has one), unless --backbone.
    let model = Model::load(&model_dir(args)).map_err(|e| e.to_string())?;
    let bb_path = resolve_model_backbone(&args.backbone, &model).map_err(|e| e.to_string())?;
    let backbone =
        Backbone::load(&bb_path, RuntimeOptions::default()).map_err(|e| e.to_string())?;
    let (rendered, images) =
        render_features(&pano, &backbone, args.platform).map_err(|e| e.to_string())?;
    write_file(
        &args.dir.join("rendered-features.bin"),
        &rendered.to_bytes(),
    )?;

    // Contact sheet: the frames at half size, four per row.
    let (w, h) = (images[0].width() / 2, images[0].height() / 2);
    let rows = images.len().div_ceil(4) as u32;
    let mut sheet = image::RgbImage::new(4 * w, rows * h);
    for (k, img) in images.iter().enumerate() {
        let small = image::imageops::resize(img, w, h, image::imageops::FilterType::Triangle);
        image::imageops::replace(
            &mut sheet,
            &small,
            (k as u32 % 4 * w) as i64,
            (k as u32 / 4 * h) as i64,
        );
    }
    let sheet_path = args.dir.join("rendered-frames.jpg");
    write_jpeg(&sheet_path, &sheet, 85).map_err(|e| format!("{}: {e}", sheet_path.display()))?;
    println!("{}", sheet_path.display());

    let cam = render_camera();
    let s = RenderSettings::default();
    let sha = |p: &Path| sha256_file(p).map_err(|e| e.to_string());
    let provenance = serde_json::json!({
        "written_by": "gravcal-firmware-assets --render-features",
        "panorama": pano.name,
        "panorama_sha256": sha(&pano_path)?,
        "backbone_onnx_sha256": sha(&bb_path)?,
        "backbone": backbone.manifest().name,
        "camera": {
            "model": "pinhole", "width": cam.width, "height": cam.height,
            "fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy,
            "hfov_deg": RENDER_HFOV_DEG,
        },
        "render": {
            "seed": RENDER_SEED, "supersample": s.supersample, "blur_steps": s.blur_steps,
            "exposure_s": s.exposure_s, "shot_gain": s.shot_gain, "read_noise": s.read_noise,
        },
        "platform": args.platform.name(),
        "orientation": format!(
            "simulator truth (gravcal-nostd sim, {}, {} sensors, 200 Hz, seed {SIM_SEED}) times the \
             nominal camera mount of the profile ({})",
            args.platform.profile().name(),
            args.platform.name(),
            match args.platform {
                Platform::Phone => "the phone's rear camera",
                Platform::Mav => "a forward camera on the FLU body",
            }
        ),
        "frames": rendered.frames.iter().map(|f| f.imu_index).collect::<Vec<_>>(),
    });
    let text = serde_json::to_string_pretty(&provenance).map_err(|e| e.to_string())? + "\n";
    write_file(&args.dir.join("rendered-features.json"), text.as_bytes())
}

fn run(args: &Args) -> Result<(), String> {
    if args.render_features {
        render(args)?;
    }
    let feat_path = args.dir.join("rendered-features.bin");
    let bytes = std::fs::read(&feat_path).map_err(|e| {
        format!(
            "{}: {e} (run with --render-features to make it)",
            feat_path.display()
        )
    })?;
    let rendered =
        RenderedFeatures::parse(&bytes).map_err(|e| format!("{}: {e}", feat_path.display()))?;
    if rendered.platform != args.platform {
        return Err(format!(
            "{} holds the {} stream, not {} (pass --platform {} or --render-features)",
            feat_path.display(),
            rendered.platform.name(),
            args.platform.name(),
            rendered.platform.name()
        ));
    }
    let blob_path = model_dir(args).join("heads_int8.gchd");
    let blob = std::fs::read(&blob_path).map_err(|e| format!("{}: {e}", blob_path.display()))?;
    let assets = generate(&rendered, &blob).map_err(|e| e.to_string())?;
    write_file(&args.dir.join("heads_f32.bin"), &assets.heads_f32)?;
    write_file(&args.dir.join("frames.bin"), &assets.frames)?;
    write_file(
        &args.dir.join("expected-output.txt"),
        assets.expected_output.as_bytes(),
    )?;
    let n = assets.errors_deg.len() as f32;
    let (p, f) = assets
        .errors_deg
        .iter()
        .fold((0.0, 0.0), |(a, b), (x, y)| (a + x, b + y));
    println!(
        "angle to the true gravity over {n} frames: prior mean {:.3}°, fused mean {:.3}°",
        p / n,
        f / n
    );
    Ok(())
}

fn main() -> ExitCode {
    let args = Args::parse();
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
