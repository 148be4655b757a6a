//! Evaluation the way the deployed pipeline computes it: burn gives the raw head outputs
//! (`h₁..h₃`, the image head's 3-vector), then `gravcal_nostd`'s own δ/τ/normalization and
//! [`gravcal_nostd::fusion::fuse`] give the estimates, so the reported errors are those of the
//! exported f32 heads. Errors are `atan2(|a×b|, a·b)` in degrees.

use crate::data::Frames;
use crate::gate_calibration::GateCalibration;
use crate::loss::loss;
use crate::model::{GravCalModel, Variant};
use burn::prelude::*;
use gravcal_host::stats::ErrorStats;
use gravcal_nostd::fusion;
use gravcal_nostd::geometry::{angle_deg, try_normalize};
use gravcal_nostd::heads::{DELTA_MAX_RAD, HeadsOutput, sigmoid};
use gravcal_nostd::nalgebra::{Unit, Vector3};

/// Raw head outputs of a set of frames, and the loss on them.
#[derive(Clone, Debug, Default)]
pub struct RawOutputs {
    /// Correction-head outputs `h₁, h₂, h₃` per frame.
    pub corr_logits: Vec<[f32; 3]>,
    /// Image-head outputs per frame (before normalization).
    pub img_raw: Vec<[f32; 3]>,
    /// Mean total loss (frame-weighted over batches).
    pub loss: f64,
    /// Mean `L_main` in degrees.
    pub main_deg: f64,
}

fn rows3(t: Tensor<2>) -> Vec<[f32; 3]> {
    let v = t.into_data().try_to_vec::<f32>().unwrap_or_default();
    v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
}

/// Runs `model` (a model without autodiff: `model.valid()`) over `frames` in batches.
pub fn run_heads(
    model: &GravCalModel,
    frames: &Frames,
    device: &Device,
    batch: usize,
    lambda_img: f32,
) -> RawOutputs {
    let mut out = RawOutputs::default();
    let idx: Vec<usize> = (0..frames.len()).collect();
    let (mut loss_sum, mut main_sum) = (0.0f64, 0.0f64);
    for chunk in idx.chunks(batch.max(1)) {
        let b = frames.batch(chunk, device);
        let fw = model.forward(b.features, b.prior, Variant::Fused);
        let l = loss(&fw, b.gt, b.tau_star, lambda_img);
        loss_sum += l.total.into_scalar::<f32>() as f64 * chunk.len() as f64;
        main_sum += l.main.into_scalar::<f32>() as f64 * chunk.len() as f64;
        out.corr_logits.extend(rows3(fw.corr_logits));
        out.img_raw.extend(rows3(fw.img_raw));
    }
    let n = frames.len().max(1) as f64;
    out.loss = loss_sum / n;
    out.main_deg = (main_sum / n).to_degrees();
    out
}

/// Per-frame errors (degrees) of every variant, the prior's, and τ.
#[derive(Clone, Debug, Default)]
pub struct Scores {
    /// Fused.
    pub fused: Vec<f64>,
    /// IMU-only (`g_corr`).
    pub imu_only: Vec<f64>,
    /// Image-only (`g_img`).
    pub image_only: Vec<f64>,
    /// The prior itself.
    pub prior: Vec<f64>,
    /// Gate.
    pub tau: Vec<f64>,
    /// Frames whose estimate failed (counted at 180° in every variant).
    pub failed: usize,
}

fn v3(a: [f32; 3]) -> Vector3<f32> {
    Vector3::new(a[0], a[1], a[2])
}

/// The deployed pipeline's estimate for one frame from raw head outputs, after the gate
/// calibration `cal`: `(fused, g_corr, g_img, τ)`, or `None` when it has no direction.
pub fn estimate(
    prior: [f32; 3],
    h: [f32; 3],
    img_raw: [f32; 3],
    cal: &GateCalibration,
) -> Option<fusion::Fused> {
    let h = cal.apply(h);
    let g_img = try_normalize(&v3(img_raw))?;
    let out = HeadsOutput {
        delta_x_rad: DELTA_MAX_RAD * libm_tanh(h[0]),
        delta_y_rad: DELTA_MAX_RAD * libm_tanh(h[1]),
        tau: sigmoid(h[2]),
        g_img,
        corr_logits: h,
        img_raw,
    };
    fusion::fuse(&Unit::new_unchecked(v3(prior)), &out).ok()
}

fn libm_tanh(x: f32) -> f32 {
    // The same function `gravcal_nostd::heads` uses.
    libm::tanhf(x)
}

/// Scores `frames` from their raw outputs.
pub fn score(frames: &Frames, raw: &RawOutputs, cal: &GateCalibration) -> Scores {
    let mut s = Scores::default();
    for i in 0..frames.len() {
        let (p, g) = (frames.prior_of(i), frames.gt_of(i));
        let gt = v3(g);
        s.prior.push(frames.prior_err_deg[i]);
        match estimate(p, raw.corr_logits[i], raw.img_raw[i], cal) {
            Some(e) => {
                s.fused.push(angle_deg(&e.g_cam, &gt) as f64);
                s.imu_only.push(angle_deg(&e.g_corr, &gt) as f64);
                s.image_only.push(angle_deg(&e.g_img, &gt) as f64);
                s.tau.push(e.tau as f64);
            }
            None => {
                s.failed += 1;
                s.fused.push(180.0);
                s.imu_only.push(180.0);
                s.image_only.push(180.0);
                s.tau.push(0.0);
            }
        }
    }
    s
}

/// Summary statistics of every variant.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct VariantStats {
    /// Fused.
    pub fused: ErrorStats,
    /// IMU-only.
    pub imu_only: ErrorStats,
    /// Image-only.
    pub image_only: ErrorStats,
    /// The prior.
    pub prior: ErrorStats,
    /// Mean τ.
    pub mean_tau: f64,
}

impl Scores {
    /// Statistics over all frames.
    pub fn stats(&self) -> VariantStats {
        VariantStats {
            fused: ErrorStats::of(&self.fused),
            imu_only: ErrorStats::of(&self.imu_only),
            image_only: ErrorStats::of(&self.image_only),
            prior: ErrorStats::of(&self.prior),
            mean_tau: mean(&self.tau),
        }
    }

    /// The paper's prior-error bins (Group III).
    pub fn bins(&self) -> Vec<BinRow> {
        PRIOR_ERR_BINS
            .iter()
            .map(|&(lo, hi)| {
                let idx: Vec<usize> = (0..self.prior.len())
                    .filter(|&i| self.prior[i] >= lo && self.prior[i] < hi)
                    .collect();
                let pick = |v: &[f64]| mean(&idx.iter().map(|&i| v[i]).collect::<Vec<_>>());
                BinRow {
                    bin: if hi.is_finite() {
                        format!("{lo:.0}-{hi:.0}")
                    } else {
                        format!(">{lo:.0}")
                    },
                    n: idx.len(),
                    prior: pick(&self.prior),
                    fused: pick(&self.fused),
                    imu_only: pick(&self.imu_only),
                    image_only: pick(&self.image_only),
                    mean_tau: pick(&self.tau),
                }
            })
            .collect()
    }
}

/// Prior-error bins in degrees, `[lo, hi)`.
pub const PRIOR_ERR_BINS: [(f64, f64); 6] = [
    (0.0, 10.0),
    (10.0, 20.0),
    (20.0, 30.0),
    (30.0, 45.0),
    (45.0, 60.0),
    (60.0, f64::INFINITY),
];

/// Mean errors (degrees) and τ of the frames in one prior-error bin (0 when empty).
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct BinRow {
    /// Bin label, degrees of prior error.
    pub bin: String,
    /// Frames.
    pub n: usize,
    /// Mean prior error.
    pub prior: f64,
    /// Mean fused error.
    pub fused: f64,
    /// Mean IMU-only error.
    pub imu_only: f64,
    /// Mean image-only error.
    pub image_only: f64,
    /// Mean τ.
    pub mean_tau: f64,
}

/// Arithmetic mean, 0 when empty.
pub fn mean(v: &[f64]) -> f64 {
    if v.is_empty() {
        0.0
    } else {
        v.iter().sum::<f64>() / v.len() as f64
    }
}

/// A bin table as text (for the log).
pub fn bins_table(rows: &[BinRow]) -> String {
    let mut s =
        String::from("prior err bin | n | prior | fused | imu-only | image-only | mean tau\n");
    for r in rows {
        s.push_str(&format!(
            "{:>6} | {:>6} | {:6.2} | {:6.2} | {:6.2} | {:6.2} | {:.3}\n",
            r.bin, r.n, r.prior, r.fused, r.imu_only, r.image_only, r.mean_tau
        ));
    }
    s
}
