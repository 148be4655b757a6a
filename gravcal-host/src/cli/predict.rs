//! `gravcal predict`: the corrected gravity for an image and its IMU prior.
use std::path::{Path, PathBuf};

use clap::Args;
use gravcal_host::backbone::runtime::{Backbone, RuntimeOptions};
use gravcal_host::cli_backbone::{BackboneArg, resolve_model_backbone};
use gravcal_host::model::{Model, default_model_dir};
use gravcal_host::overlay::write_overlay;
use gravcal_host::predict::{Predictor, angle_deg, parse_camera, parse_vec3};
use gravcal_host::test_time_augmentation::Tta;
use serde::Serialize;

/// `gravcal predict`.
#[derive(Args, Debug)]
pub struct PredictArgs {
    /// An image, or a folder of images (then `--priors` gives each image's prior).
    #[arg(long)]
    pub image: PathBuf,
    /// The IMU gravity prior in the output camera frame (X right, Y forward, Z up): `gx,gy,gz`.
    #[arg(long, allow_hyphen_values = true)]
    pub prior: Option<String>,
    /// Batch input: CSV with header `image,gx,gy,gz` (image names relative to `--image`), and
    /// optional `gt_x,gt_y,gt_z` columns.
    #[arg(long)]
    pub priors: Option<PathBuf>,
    /// Pinhole intrinsics and optional radial-tangential distortion:
    /// `fx,fy,cx,cy[,k1,k2,p1,p2[,k3]]` (default: centred principal point, no distortion).
    #[arg(long)]
    pub camera: Option<String>,
    /// Model folder (default: the shipped `models/default`, fitted on hand-held sessions;
    /// `models/mav` has its gate fitted for MAV forward cameras).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Use the int8 heads (as on the microcontroller).
    #[arg(long)]
    pub int8: bool,
    /// Test-time augmentation: average the answers on the image mirrored and/or turned by
    /// quarter turns, with the prior transformed alike (`gravcal_host::test_time_augmentation`;
    /// 1, 2, 4 or 8 backbone passes).
    #[arg(long, value_enum, default_value = "none")]
    pub tta: Tta,
    /// Write the image with the prior (blue), output (green) and truth (red) arrows; with a
    /// folder input, a folder of overlays.
    #[arg(long)]
    pub overlay: Option<PathBuf>,
    /// Refine the answer with the vertical vanishing point of the image's lines searched near
    /// it (`gravcal_host::vp_refinement`): the output is the refined direction where the
    /// image has enough lines near it, the model's answer elsewhere.
    #[arg(long)]
    pub vp_refine: bool,
    /// Ground truth gravity `gx,gy,gz`, for the overlay and the error in the output.
    #[arg(long, allow_hyphen_values = true)]
    pub gt: Option<String>,
    #[command(flatten)]
    pub backbone: BackboneArg,
}

#[derive(Serialize)]
struct Output<'a> {
    image: String,
    #[serde(flatten)]
    prediction: &'a gravcal_host::predict::Prediction,
    /// With `--vp-refine`: the refined direction, `null` where the refinement found no
    /// vertical near the model's answer.
    #[serde(skip_serializing_if = "Option::is_none")]
    g_vp_refined: Option<Option<[f64; 3]>>,
    /// With `--vp-refine`: how much to trust the refined direction, or why there is none.
    #[serde(skip_serializing_if = "Option::is_none")]
    vp_refinement: Option<VpOutput>,
    #[serde(skip_serializing_if = "Option::is_none")]
    prior_error_deg: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    output_error_deg: Option<f64>,
}

/// The refinement's own measures (`gravcal_host::vp_refinement::Refinement`), or its reason
/// for giving no answer.
#[derive(Serialize)]
#[serde(untagged)]
enum VpOutput {
    Answer {
        /// The posterior's largest standard deviation, degrees.
        sigma_deg: f64,
        /// Angle between the refined direction and the model's answer, degrees.
        moved_deg: f64,
        /// Segments supporting the vertical vanishing point.
        inliers: usize,
        /// Segments that could support a direction near the model's answer.
        candidates: usize,
    },
    NoAnswer {
        no_answer: String,
    },
}

struct Job {
    image: PathBuf,
    prior: [f64; 3],
    gt: Option<[f64; 3]>,
    overlay: Option<PathBuf>,
}

fn jobs(a: &PredictArgs) -> Result<Vec<Job>, String> {
    let gt = a.gt.as_deref().map(|g| parse_vec3(g, "--gt")).transpose()?;
    if a.image.is_dir() {
        let csv_path = a
            .priors
            .as_ref()
            .ok_or("--image is a folder: give --priors CSV (image,gx,gy,gz)")?;
        let mut rd = csv::ReaderBuilder::new()
            .trim(csv::Trim::All)
            .from_path(csv_path)
            .map_err(|e| format!("{}: {e}", csv_path.display()))?;
        let headers = rd
            .headers()
            .map_err(|e| format!("{}: {e}", csv_path.display()))?
            .clone();
        let col = |n: &str| headers.iter().position(|h| h == n);
        let need =
            |n: &str| col(n).ok_or_else(|| format!("{}: no `{n}` column", csv_path.display()));
        let (ci, cx, cy, cz) = (need("image")?, need("gx")?, need("gy")?, need("gz")?);
        let gcols = (col("gt_x"), col("gt_y"), col("gt_z"));
        let mut out = Vec::new();
        for (line, rec) in rd.records().enumerate() {
            let rec = rec.map_err(|e| format!("{}: {e}", csv_path.display()))?;
            let at = |c: usize| rec.get(c).unwrap_or("");
            let row = line + 2;
            let prior = parse_vec3(
                &format!("{},{},{}", at(cx), at(cy), at(cz)),
                &format!("{} line {row}: prior", csv_path.display()),
            )?;
            let gt = match gcols {
                (Some(x), Some(y), Some(z)) if !at(x).is_empty() => Some(parse_vec3(
                    &format!("{},{},{}", at(x), at(y), at(z)),
                    &format!("{} line {row}: gt", csv_path.display()),
                )?),
                _ => None,
            };
            let name = at(ci);
            out.push(Job {
                image: a.image.join(name),
                prior,
                gt,
                overlay: a.overlay.as_ref().map(|d| {
                    d.join(
                        Path::new(name)
                            .with_extension("png")
                            .file_name()
                            .unwrap_or_default(),
                    )
                }),
            });
        }
        Ok(out)
    } else {
        let prior = parse_vec3(
            a.prior.as_deref().ok_or("give --prior gx,gy,gz")?,
            "--prior",
        )?;
        Ok(vec![Job {
            image: a.image.clone(),
            prior,
            gt,
            overlay: a.overlay.clone(),
        }])
    }
}

pub fn run(a: &PredictArgs) -> Result<(), String> {
    let jobs = jobs(a)?;
    let model_dir = a.model.clone().unwrap_or_else(default_model_dir);
    let model = Model::load(&model_dir).map_err(|e| e.to_string())?;
    let path = resolve_model_backbone(&a.backbone, &model).map_err(|e| e.to_string())?;
    let backbone = Backbone::load(&path, RuntimeOptions::default()).map_err(|e| e.to_string())?;
    let predictor = Predictor::new(backbone, model).map_err(|e| e.to_string())?;
    if let Some(d) = a.overlay.as_ref().filter(|_| a.image.is_dir()) {
        std::fs::create_dir_all(d).map_err(|e| format!("{}: {e}", d.display()))?;
    }
    for job in jobs {
        let camera = match &a.camera {
            Some(text) => {
                let (w, h) = image::image_dimensions(&job.image)
                    .map_err(|e| format!("{}: {e}", job.image.display()))?;
                Some(parse_camera(text, w as usize, h as usize)?)
            }
            None => None,
        };
        let (frame, p) = predictor
            .predict_image(&job.image, camera.as_ref(), job.prior, a.int8, a.tta)
            .map_err(|e| format!("{}: {e}", job.image.display()))?;
        let refined = if a.vp_refine {
            let cam = match camera {
                Some(c) => c,
                None => {
                    gravcal_host::backbone::camera::Camera::for_photo(frame.width, frame.height)
                        .map_err(|e| e.to_string())?
                }
            };
            let table = gravcal_host::evaluate::vp_view_table(&cam).ok_or_else(|| {
                format!("{}: the camera cannot be undistorted", job.image.display())
            })?;
            let r = gravcal_host::evaluate::refine_frame(&frame, &table, &p.g_fused, 1)
                .ok_or_else(|| format!("{}: the VP view cannot be made", job.image.display()))?;
            Some(r)
        } else {
            None
        };
        let g_vp_refined = refined
            .as_ref()
            .map(|r| r.as_ref().ok().map(|r| [r.g_cam.x, r.g_cam.y, r.g_cam.z]));
        let vp_refinement = refined.map(|r| match r {
            Ok(r) => VpOutput::Answer {
                sigma_deg: r.sigma_deg,
                moved_deg: r.moved_deg,
                inliers: r.inliers,
                candidates: r.candidates,
            },
            Err(e) => VpOutput::NoAnswer {
                no_answer: e.to_string(),
            },
        });
        let output = g_vp_refined.flatten().unwrap_or(p.g_fused);
        if let Some(o) = &job.overlay {
            let rgb =
                image::RgbImage::from_raw(frame.width as u32, frame.height as u32, frame.data)
                    .ok_or("overlay: frame buffer size")?;
            write_overlay(o, &rgb, &p.g_prior, &output, job.gt.as_ref())
                .map_err(|e| format!("{}: {e}", o.display()))?;
        }
        let out = Output {
            image: job.image.display().to_string(),
            prediction: &p,
            g_vp_refined,
            vp_refinement,
            prior_error_deg: job.gt.map(|g| angle_deg(&g, &p.g_prior)),
            output_error_deg: job.gt.map(|g| angle_deg(&g, &output)),
        };
        println!(
            "{}",
            serde_json::to_string(&out).map_err(|e| e.to_string())?
        );
    }
    Ok(())
}
