//! `gravcal eval`: every method of the paper's Table 1 on the frames of a dataset split, as
//! [`FramePrediction`]s for [`crate::report::write_report`].
//!
//! Per frame: the model's heads on the cached features (f32 and int8; fused, IMU-only =
//! `g_corr`, image-only = `g_img`, τ), and the VP estimator on the frame's image undistorted by
//! the same remap as the backbone's input but at 448×448 (LSD needs more pixels than 224),
//! with the remap's ideal pinhole as its intrinsics. Latency: the remap and the backbone are
//! timed on the first frames that have an image (single-threaded). With test-time
//! augmentation the heads' answers come instead from features recomputed from each frame's image
//! and its transforms ([`crate::test_time_augmentation`]; one backbone pass per transform).
//!
//! The gate diagnostics bin the *magnitude* `|r|` of the paper's non-gravity ratio
//! `r = ‖a‖/g − 1`: its bins (`< 0.05` … `> 0.50`) only make sense for how far the specific
//! force is from 1 g, and free fall or a braking drone give `r < 0`.
use std::path::Path;
use std::time::Instant;

use rayon::prelude::*;

use crate::backbone::image_input::load_rgb8;
use crate::backbone::remap::{Normalization, RemapTable, TargetSpec};
use crate::backbone::runtime::Backbone;
use crate::dataset::format::read_camera;
use crate::dataset::{Dataset, DatasetError, Split};
use crate::eval_metrics::{FramePrediction, Latency};
use crate::model::Model;
use crate::predict::{PredictError, predict_features, predict_frame_with};
use crate::test_time_augmentation::Tta;
use crate::vp_estimator::{Pinhole, VpSettings, detect_segments, estimate_from_segments};
use crate::vp_refinement::{RefineSettings, refine_with_guide};

/// Side of the undistorted view the VP estimator sees, px.
pub const VP_VIEW: usize = 448;

/// Why an evaluation failed.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// The dataset could not be read.
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    /// The model failed on a frame.
    #[error("frame {frame}: {source}")]
    Model {
        /// Frame id.
        frame: String,
        /// The cause.
        source: PredictError,
    },
    /// Test-time augmentation recomputes the features and needs the backbone.
    #[error("test-time augmentation needs the backbone")]
    NeedsBackbone,
    /// The split has no frames.
    #[error("{0}: the {1} split has no frames")]
    EmptySplit(String, &'static str),
    /// The dataset's features come from another backbone than the model was trained behind.
    #[error(
        "{dataset}: features from backbone sha256 {found}, but the model expects {expected}; \
         build the dataset with `--backbone $(gravcal backbone onnx-path --model MODEL_DIR)`"
    )]
    BackboneMismatch {
        dataset: String,
        found: String,
        expected: String,
    },
}

/// The remap of `camera` to the VP view: [`VP_VIEW`]² pixels, undistorted, unnormalized;
/// `None` where the camera cannot be remapped.
pub fn vp_view_table(camera: &crate::backbone::camera::Camera) -> Option<RemapTable> {
    let spec = TargetSpec {
        width: VP_VIEW,
        height: VP_VIEW,
        ..TargetSpec::default()
    };
    let identity = Normalization {
        mean: [0.0; 3],
        std: [1.0; 3],
    };
    RemapTable::new(camera, &spec, &identity).ok()
}

/// A frame's image undistorted by `table` (the VP view) in grey levels, with the view's ideal
/// pinhole; `None` when the image cannot be read or the remap fails.
pub fn vp_view_for_frame(image: &Path, table: &RemapTable) -> Option<(image::GrayImage, Pinhole)> {
    vp_view(&load_rgb8(image).ok()?, table)
}

/// [`vp_view_for_frame`] of a frame already in memory.
pub fn vp_view(
    frame: &crate::backbone::image_input::RgbFrame,
    table: &RemapTable,
) -> Option<(image::GrayImage, Pinhole)> {
    let planar = table
        .apply_to_vec(&frame.data, frame.width, frame.height)
        .ok()?;
    let t = table.target();
    let n = t.width * t.height;
    let gray = image::GrayImage::from_fn(t.width as u32, t.height as u32, |x, y| {
        let i = y as usize * t.width + x as usize;
        let v = (planar[i] + planar[n + i] + planar[2 * n + i]) / 3.0;
        image::Luma([v.clamp(0.0, 255.0) as u8])
    });
    let pin = Pinhole::new(t.fx, t.fy, t.cx, t.cy).ok()?;
    Some((gray, pin))
}

/// The two line-based answers on one frame (output frame; `None`: no answer).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FrameVp {
    /// The image-only VP estimator.
    pub vp: Option<[f64; 3]>,
    /// The vertical vanishing point searched near the guide ([`crate::vp_refinement`]).
    pub refined: Option<[f64; 3]>,
}

/// The VP estimator's answer and the prior-guided refinement of `guide` (output frame) on one
/// frame, from one set of line segments; `None` where the image or the remap fails.
pub fn vp_and_refinement_for_frame(
    image: &Path,
    table: &RemapTable,
    guide: &[f64; 3],
    seed: u64,
) -> Option<FrameVp> {
    let (gray, pin) = vp_view_for_frame(image, table)?;
    let settings = VpSettings::default();
    let segs = detect_segments(&gray, &settings);
    let vp = estimate_from_segments(&segs, &pin, &settings, seed)
        .ok()
        .map(|e| [e.g_cam.x, e.g_cam.y, e.g_cam.z]);
    let refined = refine_segments(&segs, &pin, guide, seed)
        .ok()
        .map(|r| [r.g_cam.x, r.g_cam.y, r.g_cam.z]);
    Some(FrameVp { vp, refined })
}

/// The refinement of `guide` (output frame) by the vertical vanishing point among `segs`, with
/// the settings chosen on validation ([`RefineSettings::default`]).
fn refine_segments(
    segs: &[crate::vp_estimator::LineSegment],
    pin: &Pinhole,
    guide: &[f64; 3],
    seed: u64,
) -> Result<crate::vp_refinement::Refinement, crate::vp_estimator::VpError> {
    let g = gravcal_nostd::nalgebra::Vector3::from(*guide);
    refine_with_guide(segs, pin, &g, &RefineSettings::default(), seed)
}

/// The refinement alone ([`crate::vp_refinement`]) of `guide` on a frame in memory: `None`
/// where the remap fails, `Some(Err)` with the reason where the lines give no answer.
pub fn refine_frame(
    frame: &crate::backbone::image_input::RgbFrame,
    table: &RemapTable,
    guide: &[f64; 3],
    seed: u64,
) -> Option<Result<crate::vp_refinement::Refinement, crate::vp_estimator::VpError>> {
    let (gray, pin) = vp_view(frame, table)?;
    let segs = detect_segments(&gray, &VpSettings::default());
    Some(refine_segments(&segs, &pin, guide, seed))
}

/// Every method on every frame of `split`. `backbone`: for the latency figures, and for the
/// features of test-time augmentation `tta`.
pub fn evaluate(
    dataset: &Path,
    split: Split,
    model: &Model,
    backbone: Option<&Backbone>,
    with_vp: bool,
    tta: Tta,
) -> Result<(Vec<FramePrediction>, Latency), EvalError> {
    let tta_backbone = match (tta, backbone) {
        (Tta::None, _) => None,
        (_, Some(b)) => Some(b),
        (_, None) => return Err(EvalError::NeedsBackbone),
    };
    let data = Dataset::open(dataset, Some(&[split]))?;
    // Only a model on a fine-tuned tail is checked: its heads are meaningless on other
    // features, while heads on the pinned Lite0 may be tried on any compatible backbone.
    if let (Ok(Some(_)), Some(expected)) = (model.backbone_tail(), model.backbone_sha256())
        && !data.meta.backbone_sha256.eq_ignore_ascii_case(expected)
    {
        return Err(EvalError::BackboneMismatch {
            dataset: dataset.display().to_string(),
            found: data.meta.backbone_sha256.clone(),
            expected: expected.to_string(),
        });
    }
    if data.rows.is_empty() {
        return Err(EvalError::EmptySplit(
            dataset.display().to_string(),
            split.name(),
        ));
    }
    let sessions: std::collections::BTreeSet<&str> =
        data.rows.iter().map(|r| r.session.as_str()).collect();
    let tables: std::collections::HashMap<&str, RemapTable> = if with_vp {
        sessions
            .iter()
            .filter_map(|s| {
                let cam = read_camera(dataset, s).ok()?;
                vp_view_table(&cam).map(|t| (*s, t))
            })
            .collect()
    } else {
        Default::default()
    };
    let tta_tables: std::collections::HashMap<&str, RemapTable> = match tta_backbone {
        Some(b) => sessions
            .iter()
            .map(|s| {
                let cam = read_camera(dataset, s)?;
                let t =
                    RemapTable::for_manifest(&cam, b.manifest()).map_err(|e| EvalError::Model {
                        frame: format!("{s} (camera)"),
                        source: PredictError::Camera(e.to_string()),
                    })?;
                Ok((*s, t))
            })
            .collect::<Result<_, EvalError>>()?,
        None => Default::default(),
    };
    let frames: Vec<FramePrediction> = (0..data.rows.len())
        .into_par_iter()
        .map(|i| {
            let r = &data.rows[i];
            let err = |source| EvalError::Model {
                frame: r.frame_id.clone(),
                source,
            };
            let (p32, p8) = match (tta_backbone, tta_tables.get(r.session.as_str())) {
                (Some(b), Some(t)) => {
                    let mut p = tta_predict(model, b, t, Path::new(&r.image), r.prior(), tta)
                        .map_err(err)?;
                    let p8 = p.pop().expect("two answers");
                    (p.pop().expect("two answers"), p8)
                }
                _ => {
                    let f = data.feature(i);
                    (
                        predict_features(model, f, r.prior(), false).map_err(err)?,
                        predict_features(model, f, r.prior(), true).map_err(err)?,
                    )
                }
            };
            let mut fp = FramePrediction::new(
                &r.frame_id,
                &r.session,
                r.gt(),
                r.prior(),
                r.nongravity_ratio.abs(),
            );
            fp.tau = Some(p32.tau);
            fp.fused = Some(p32.g_fused);
            fp.img = Some(p32.g_img);
            fp.corr = Some(p32.g_corr);
            fp.fused_int8 = Some(p8.g_fused);
            fp.img_spread_deg = p32.img_spread_deg;
            if let Some(t) = tables.get(r.session.as_str()) {
                // The refinement is guided by the fused answer, and falls back to it.
                let v = vp_and_refinement_for_frame(Path::new(&r.image), t, &p32.g_fused, i as u64)
                    .unwrap_or_default();
                fp.vp = v.vp;
                fp.vp_refined = v.refined.is_some();
                fp.fused_vp = Some(v.refined.unwrap_or(p32.g_fused));
            }
            Ok(fp)
        })
        .collect::<Result<_, EvalError>>()?;
    let latency = backbone.map_or_else(Latency::default, |b| measure_latency(&data, dataset, b));
    Ok((frames, latency))
}

/// The f32 and int8 answers on a frame's image under test-time augmentation.
fn tta_predict(
    model: &Model,
    backbone: &Backbone,
    table: &RemapTable,
    image: &Path,
    prior: [f64; 3],
    tta: Tta,
) -> Result<Vec<crate::predict::Prediction>, PredictError> {
    let frame = load_rgb8(image)?;
    predict_frame_with(model, backbone, &frame, table, prior, &[false, true], tta)
}

/// Mean remap and backbone times, ms, over up to 10 frames with an image and a camera.
pub fn measure_latency(data: &Dataset, dataset: &Path, backbone: &Backbone) -> Latency {
    let (mut remap_ms, mut bb_ms, mut n) = (0.0, 0.0, 0usize);
    for r in data.rows.iter().take(10) {
        let Ok(cam) = read_camera(dataset, &r.session) else {
            continue;
        };
        let Ok(table) = RemapTable::for_manifest(&cam, backbone.manifest()) else {
            continue;
        };
        let Ok(frame) = load_rgb8(Path::new(&r.image)) else {
            continue;
        };
        let t0 = Instant::now();
        let Ok(input) = table.apply_to_vec(&frame.data, frame.width, frame.height) else {
            continue;
        };
        let t1 = Instant::now();
        if backbone.run(&input).is_err() {
            continue;
        }
        let t2 = Instant::now();
        remap_ms += (t1 - t0).as_secs_f64() * 1e3;
        bb_ms += (t2 - t1).as_secs_f64() * 1e3;
        n += 1;
    }
    if n == 0 {
        return Latency::default();
    }
    Latency {
        remap: Some(remap_ms / n as f64),
        backbone: Some(bb_ms / n as f64),
    }
}
