//! One image and a prior in, the corrected gravity out: remap → backbone → heads → fusion,
//! what `gravcal predict` and `gravcal eval` run per frame.
use std::path::Path;

use serde::Serialize;

use crate::backbone::camera::{Camera, Distortion};
use crate::backbone::image_input::{RgbFrame, load_rgb8};
use crate::backbone::remap::RemapTable;
use crate::backbone::runtime::Backbone;
use crate::model::{Model, ModelError};
use crate::test_time_augmentation::{self, Tta};

/// Why a prediction failed.
#[derive(Debug, thiserror::Error)]
pub enum PredictError {
    /// The image could not be read.
    #[error(transparent)]
    Image(#[from] crate::backbone::image_input::ImageInputError),
    /// The camera does not fit the image, or the remap failed.
    #[error("camera: {0}")]
    Camera(String),
    /// The backbone failed.
    #[error(transparent)]
    Backbone(#[from] crate::backbone::runtime::BackboneError),
    /// The heads failed.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// The model and the backbone do not belong together.
    #[error("the model takes {model} features but the backbone gives {backbone}")]
    FeatureDim {
        /// Model's `C`.
        model: usize,
        /// Backbone's `C`.
        backbone: usize,
    },
}

/// Everything the model says about one frame; vectors in the output camera frame.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Prediction {
    /// Fused gravity `g = normalize(τ g_img + (1 − τ) g_corr)`.
    pub g_fused: [f64; 3],
    /// Gate τ (0: trust the corrected prior, 1: the image).
    pub tau: f64,
    /// Residual-corrected prior.
    pub g_corr: [f64; 3],
    /// Image-only estimate.
    pub g_img: [f64; 3],
    /// Pitch correction δx, degrees.
    pub delta_x_deg: f64,
    /// Yaw correction δy, degrees.
    pub delta_y_deg: f64,
    /// The prior (normalized).
    pub g_prior: [f64; 3],
    /// Angle between prior and output, degrees.
    pub prior_to_output_deg: f64,
    /// Under test-time augmentation: the mean angle of the transformed image estimates to
    /// their average, degrees — how much the image branch disagrees with itself (on the shipped
    /// model's validation frames Spearman 0.50 with its error under `mirror`, 0.46 under `d4`).
    /// `None` otherwise.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub img_spread_deg: Option<f64>,
}

/// Angle between two vectors, degrees (atan2 form).
pub fn angle_deg(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    use gravcal_nostd::nalgebra::Vector3;
    gravcal_nostd::geometry::angle_rad_f64(&Vector3::from(*a), &Vector3::from(*b)).to_degrees()
}

fn arr(v: &gravcal_nostd::geometry::UnitVec3) -> [f64; 3] {
    [v.x as f64, v.y as f64, v.z as f64]
}

/// The heads' answer for precomputed features.
pub fn predict_features(
    model: &Model,
    features: &[f32],
    g_prior: [f64; 3],
    int8: bool,
) -> Result<Prediction, PredictError> {
    let f = model.estimate(g_prior, features, int8)?;
    let n = (g_prior[0].powi(2) + g_prior[1].powi(2) + g_prior[2].powi(2)).sqrt();
    let prior = g_prior.map(|v| v / n);
    let g_fused = arr(&f.g_cam);
    Ok(Prediction {
        g_fused,
        tau: f.tau as f64,
        g_corr: arr(&f.g_corr),
        g_img: arr(&f.g_img),
        delta_x_deg: (f.delta_x_rad as f64).to_degrees(),
        delta_y_deg: (f.delta_y_rad as f64).to_degrees(),
        g_prior: prior,
        prior_to_output_deg: angle_deg(&prior, &g_fused),
        img_spread_deg: None,
    })
}

/// The backbone's feature vector for one normalized planar input.
pub fn backbone_features(backbone: &Backbone, input: &[f32]) -> Result<Vec<f32>, PredictError> {
    let out = backbone.run(input)?;
    out.features
        .into_iter()
        .next()
        .ok_or_else(|| PredictError::Camera("backbone gave no output".into()))
}

/// A frame remapped to the backbone's normalized planar input.
fn remap_input(frame: &RgbFrame, table: &RemapTable) -> Result<Vec<f32>, PredictError> {
    table
        .apply_to_vec(&frame.data, frame.width, frame.height)
        .map_err(|e| PredictError::Camera(e.to_string()))
}

/// The model's answers on a frame under test-time augmentation `tta`, one per entry of `int8`
/// (f32 or int8 heads; the backbone passes are shared).
pub fn predict_frame_with(
    model: &Model,
    backbone: &Backbone,
    frame: &RgbFrame,
    table: &RemapTable,
    g_prior: [f64; 3],
    int8: &[bool],
    tta: Tta,
) -> Result<Vec<Prediction>, PredictError> {
    let t = table.target();
    test_time_augmentation::check_input(tta, t.width, t.height)?;
    let input = remap_input(frame, table)?;
    test_time_augmentation::predict(model, &input, t.width, g_prior, int8, tta, &|x| {
        backbone_features(backbone, x)
    })
}

/// Backbone and model together.
pub struct Predictor {
    /// The backbone.
    pub backbone: Backbone,
    /// The heads.
    pub model: Model,
}

impl Predictor {
    /// Checks that the model takes what the backbone gives.
    pub fn new(backbone: Backbone, model: Model) -> Result<Self, PredictError> {
        if backbone.feature_dim() != model.feature_dim() {
            return Err(PredictError::FeatureDim {
                model: model.feature_dim(),
                backbone: backbone.feature_dim(),
            });
        }
        Ok(Self { backbone, model })
    }

    /// The remap of a camera to the backbone's input.
    pub fn remap_for(&self, camera: &Camera) -> Result<RemapTable, PredictError> {
        RemapTable::for_manifest(camera, self.backbone.manifest())
            .map_err(|e| PredictError::Camera(e.to_string()))
    }

    /// Backbone features of a frame.
    pub fn features(&self, frame: &RgbFrame, table: &RemapTable) -> Result<Vec<f32>, PredictError> {
        backbone_features(&self.backbone, &remap_input(frame, table)?)
    }

    /// The whole model on a frame, under test-time augmentation `tta`
    /// ([`crate::test_time_augmentation`]; one backbone pass per transform).
    pub fn predict_frame(
        &self,
        frame: &RgbFrame,
        table: &RemapTable,
        g_prior: [f64; 3],
        int8: bool,
        tta: Tta,
    ) -> Result<Prediction, PredictError> {
        let mut p = predict_frame_with(
            &self.model,
            &self.backbone,
            frame,
            table,
            g_prior,
            &[int8],
            tta,
        )?;
        Ok(p.remove(0))
    }

    /// The whole model on an image file. `camera`: `None` for a plain photo (centred
    /// principal point, no distortion); `tta` as in [`Predictor::predict_frame`].
    pub fn predict_image(
        &self,
        image: &Path,
        camera: Option<&Camera>,
        g_prior: [f64; 3],
        int8: bool,
        tta: Tta,
    ) -> Result<(RgbFrame, Prediction), PredictError> {
        let frame = load_rgb8(image)?;
        let cam = match camera {
            Some(c) => {
                if (c.width, c.height) != (frame.width, frame.height) {
                    return Err(PredictError::Camera(format!(
                        "camera is for {}×{} but {} is {}×{}",
                        c.width,
                        c.height,
                        image.display(),
                        frame.width,
                        frame.height
                    )));
                }
                *c
            }
            None => Camera::for_photo(frame.width, frame.height)
                .map_err(|e| PredictError::Camera(e.to_string()))?,
        };
        let table = self.remap_for(&cam)?;
        let p = self.predict_frame(&frame, &table, g_prior, int8, tta)?;
        Ok((frame, p))
    }
}

/// Parses `fx,fy,cx,cy[,k1,k2,p1,p2[,k3]]` for an image of `width × height`.
pub fn parse_camera(text: &str, width: usize, height: usize) -> Result<Camera, String> {
    let v: Vec<f64> = text
        .split(',')
        .map(|s| s.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("--camera `{text}`: expected comma-separated numbers"))?;
    let distortion = match v.len() {
        4 => Distortion::None,
        8 | 9 => Distortion::RadTan {
            k1: v[4],
            k2: v[5],
            p1: v[6],
            p2: v[7],
            k3: v.get(8).copied().unwrap_or(0.0),
        },
        n => {
            return Err(format!(
                "--camera `{text}`: {n} values, expected fx,fy,cx,cy[,k1,k2,p1,p2[,k3]]"
            ));
        }
    };
    Camera::new(width, height, v[0], v[1], v[2], v[3], distortion)
        .map_err(|e| format!("--camera `{text}`: {e}"))
}

/// Parses `x,y,z` into a finite, non-zero vector.
pub fn parse_vec3(text: &str, what: &str) -> Result<[f64; 3], String> {
    let v: Vec<f64> = text
        .split(',')
        .map(|s| s.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("{what} `{text}`: expected three comma-separated numbers"))?;
    match v.as_slice() {
        &[x, y, z] if [x, y, z].iter().all(|c| c.is_finite()) && x * x + y * y + z * z > 1e-12 => {
            Ok([x, y, z])
        }
        _ => Err(format!(
            "{what} `{text}`: expected three finite numbers, not all zero"
        )),
    }
}
