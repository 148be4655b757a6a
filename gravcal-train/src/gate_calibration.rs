//! Gate calibration on held-out scenes (the remedy for an over-trusted image branch).
//!
//! Fusion trained on the training scenes learns that the image is right there; on unseen scenes
//! it is not, and naive fusion ended worse than the prior. After training, three scalars are fit
//! on the **validation split** (scenes never trained on):
//! `h₁,₂ ← s_δ · h₁,₂` (shrinks the residual rotation; `s_δ = 0` gives `g_corr = g_prior`) and
//! `h₃ ← s_τ · h₃ + b_τ` (temperature and bias of the τ logit). The grid search picks the
//! lowest mean fused validation error among the settings that are **not worse than the prior in
//! any prior-error bin below [`GOOD_PRIOR_DEG`]**; `s_δ = 0, b_τ = −30` (the prior itself) is
//! always in the grid, so a feasible setting always exists. All three fold exactly into the last
//! correction layer (rows scaled, bias shifted), so the exported blob needs nothing new.

use crate::data::Frames;
use crate::metrics::{RawOutputs, score};
use gravcal_host::heads_blob::HeadsWeights;
use gravcal_nostd::blob::LayerId;

/// Prior errors below this are "good priors" where fusion must not lose to the prior, degrees.
pub const GOOD_PRIOR_DEG: f64 = 20.0;
/// Slack of that constraint, degrees (float noise of an exact fallback).
pub const SLACK_DEG: f64 = 1e-3;

/// The three scalars; [`GateCalibration::IDENTITY`] changes nothing.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GateCalibration {
    /// `s_δ`.
    pub delta_scale: f32,
    /// `s_τ`.
    pub tau_scale: f32,
    /// `b_τ`.
    pub tau_bias: f32,
}

impl Default for GateCalibration {
    fn default() -> Self {
        Self::IDENTITY
    }
}

impl GateCalibration {
    /// No change.
    pub const IDENTITY: GateCalibration = GateCalibration {
        delta_scale: 1.0,
        tau_scale: 1.0,
        tau_bias: 0.0,
    };

    /// Applied to raw correction-head outputs.
    pub fn apply(&self, h: [f32; 3]) -> [f32; 3] {
        [
            h[0] * self.delta_scale,
            h[1] * self.delta_scale,
            h[2] * self.tau_scale + self.tau_bias,
        ]
    }

    /// Folded into `Corr2` of blob-layout weights.
    pub fn fold(&self, w: &HeadsWeights) -> HeadsWeights {
        let mut w = w.clone();
        let i = LayerId::Corr2 as usize;
        let k = w.dims.corr_hidden;
        for (row, s) in [
            (0, self.delta_scale),
            (1, self.delta_scale),
            (2, self.tau_scale),
        ] {
            w.weights[i][row * k..(row + 1) * k]
                .iter_mut()
                .for_each(|v| *v *= s);
            w.bias[i][row] *= s;
        }
        w.bias[i][2] += self.tau_bias;
        w
    }
}

/// The result of a calibration search.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct CalibrationFit {
    /// Chosen setting.
    pub chosen: GateCalibration,
    /// Mean fused validation error before, degrees.
    pub before_mean_deg: f64,
    /// After.
    pub after_mean_deg: f64,
    /// Whether the uncalibrated model met the good-prior constraint.
    pub identity_feasible: bool,
}

/// Whether `cal` is never worse than the prior in the good-prior bins, and its mean error.
fn evaluate(frames: &Frames, raw: &RawOutputs, cal: &GateCalibration) -> (bool, f64) {
    let s = score(frames, raw, cal);
    let feasible = s
        .bins()
        .iter()
        .zip(crate::metrics::PRIOR_ERR_BINS)
        .filter(|(r, (_, hi))| *hi <= GOOD_PRIOR_DEG && r.n > 0)
        .all(|(r, _)| r.fused <= r.prior + SLACK_DEG);
    (feasible, crate::metrics::mean(&s.fused))
}

/// Grid search on validation frames (see the module docs).
pub fn fit(frames: &Frames, raw: &RawOutputs) -> CalibrationFit {
    let (identity_feasible, before) = evaluate(frames, raw, &GateCalibration::IDENTITY);
    let mut best = (
        if identity_feasible {
            before
        } else {
            f64::INFINITY
        },
        GateCalibration::IDENTITY,
    );
    let mut biases: Vec<f32> = (-16..=8).map(|b| b as f32 * 0.5).collect();
    biases.push(-30.0);
    for delta_scale in [1.0f32, 0.5, 0.0] {
        for tau_scale in [1.0f32, 0.5, 2.0] {
            for &tau_bias in &biases {
                let cal = GateCalibration {
                    delta_scale,
                    tau_scale,
                    tau_bias,
                };
                let (ok, m) = evaluate(frames, raw, &cal);
                if ok && m < best.0 {
                    best = (m, cal);
                }
            }
        }
    }
    CalibrationFit {
        chosen: best.1,
        before_mean_deg: before,
        after_mean_deg: best.0,
        identity_feasible,
    }
}
