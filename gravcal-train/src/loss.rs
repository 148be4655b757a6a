//! The paper's training objective (section 4.6):
//!
//! `L = L_main + λ_δ L_δ + λ_τ L_τ + λ_img L_img`, `λ_δ = 1e-4`, `λ_τ = 0.05`, `λ_img = 0.2`:
//! - `L_main = mean ∠(g_pred, g*)` (radians);
//! - oracle gate target `τ* = σ((ε_p − 25°)/5°)`, `ε_p` the prior's error in degrees, and
//!   `L_τ = mean (τ − τ*)²` on the learned τ;
//! - `L_δ = mean (1 − τ*) (δx² + δy²)`, δ in radians;
//! - `L_img = mean (0.5 + τ*) ∠(g_img, g*)`.
//!
//! Angles use [`crate::tensor_geometry::angle`] (an `atan2` form), whose gradient is finite at
//! 0° and 180°, where the paper's `arccos` is not differentiable.

use crate::model::Forward;
use crate::tensor_geometry::angle;
use burn::prelude::*;

/// `λ_δ`.
pub const LAMBDA_DELTA: f32 = 1e-4;
/// `λ_τ`.
pub const LAMBDA_TAU: f32 = 0.05;
/// `λ_img`, the paper's weight of the image branch's own loss (`--lambda-img` changes it).
pub const LAMBDA_IMG: f32 = 0.2;
/// Prior error at which `τ* = ½`, degrees.
pub const TAU_STAR_CENTER_DEG: f64 = 25.0;
/// Width of the oracle's sigmoid, degrees.
pub const TAU_STAR_WIDTH_DEG: f64 = 5.0;

/// The oracle gate target `τ* = σ((ε_p − 25)/5)` for a prior error in degrees.
pub fn tau_star(prior_err_deg: f64) -> f64 {
    1.0 / (1.0 + (-(prior_err_deg - TAU_STAR_CENTER_DEG) / TAU_STAR_WIDTH_DEG).exp())
}

/// The four terms and the total, each a scalar tensor `[1]`.
#[derive(Clone, Debug)]
pub struct LossTerms {
    /// `L`.
    pub total: Tensor<1>,
    /// `L_main`.
    pub main: Tensor<1>,
    /// `L_δ`.
    pub delta: Tensor<1>,
    /// `L_τ`.
    pub tau: Tensor<1>,
    /// `L_img`.
    pub img: Tensor<1>,
}

/// The loss of a forward pass against ground truth `g_gt` `[B, 3]` and `τ*` `[B, 1]`, with
/// `lambda_img` as `λ_img` ([`LAMBDA_IMG`] in the paper).
pub fn loss(out: &Forward, g_gt: Tensor<2>, tau_star: Tensor<2>, lambda_img: f32) -> LossTerms {
    let main = angle(out.g_pred.clone(), g_gt.clone()).mean();
    let tau = (out.tau_learned.clone() - tau_star.clone())
        .powi_scalar(2)
        .mean();
    let one_minus = tau_star.clone().neg().add_scalar(1.0);
    let d2 = out.delta_x.clone().powi_scalar(2) + out.delta_y.clone().powi_scalar(2);
    let delta = (one_minus * d2).mean();
    let img = (tau_star.add_scalar(0.5) * angle(out.g_img.clone(), g_gt)).mean();
    let total = main.clone()
        + delta.clone().mul_scalar(LAMBDA_DELTA)
        + tau.clone().mul_scalar(LAMBDA_TAU)
        + img.clone().mul_scalar(lambda_img);
    LossTerms {
        total,
        main,
        delta,
        tau,
        img,
    }
}
