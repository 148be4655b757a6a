//! Correction head (paper sections 4.3 and 4.5): `f̃ → C → H_c → ReLU → 3` (blob layers `Corr1`,
//! `Corr2`); `δx, δy = 45° · tanh(h₁, h₂)` in radians and the gate `τ = σ(h₃)`, whose bias is
//! initialised to −3 (`σ(−3) ≈ 0.047`: trust the corrected prior at first).

use burn::nn::Linear;
use burn::prelude::*;
use burn::tensor::activation::{relu, sigmoid, tanh};

/// The paper's `δ_max`, radians.
pub const DELTA_MAX_RAD: f32 = std::f32::consts::FRAC_PI_4;
/// Initial bias of the τ logit.
pub const TAU_BIAS_INIT: f32 = -3.0;

/// The correction head.
#[derive(Module, Debug)]
pub struct CorrectionHead {
    /// `C → H_c`, then ReLU.
    pub l1: Linear,
    /// `H_c → 3`: `h₁, h₂` (residual rotation), `h₃` (τ logit).
    pub l2: Linear,
}

/// What the correction head gives, each `[B, 1]`.
#[derive(Clone, Debug)]
pub struct Correction {
    /// `δx`, radians.
    pub delta_x: Tensor<2>,
    /// `δy`, radians.
    pub delta_y: Tensor<2>,
    /// `τ` logit `h₃`.
    pub tau_logit: Tensor<2>,
    /// `τ = σ(h₃)`.
    pub tau: Tensor<2>,
    /// Raw outputs `h₁, h₂, h₃` `[B, 3]` (before tanh / sigmoid).
    pub logits: Tensor<2>,
}

impl CorrectionHead {
    /// Runs on FiLM-ed features `[B, C]`.
    pub fn forward(&self, f_tilde: Tensor<2>) -> Correction {
        let h = self.l2.forward(relu(self.l1.forward(f_tilde)));
        let d = tanh(h.clone().narrow(1, 0, 2)).mul_scalar(DELTA_MAX_RAD);
        let tau_logit = h.clone().narrow(1, 2, 1);
        Correction {
            delta_x: d.clone().narrow(1, 0, 1),
            delta_y: d.narrow(1, 1, 1),
            tau: sigmoid(tau_logit.clone()),
            tau_logit,
            logits: h.clone(),
        }
    }
}
