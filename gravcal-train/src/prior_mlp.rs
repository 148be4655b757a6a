//! PriorMLP (paper section 4.2): `g_prior ∈ R³ → 3 → H_p → ReLU → 2C`, giving FiLM's γ (rows
//! `0..C`) and β (rows `C..2C`), the layout of `gravcal_nostd::heads` (layers `Prior1`,
//! `Prior2`). FiLM: `f̃ = γ ⊙ f + β`.

use burn::nn::Linear;
use burn::prelude::*;
use burn::tensor::activation::relu;

/// The PriorMLP.
#[derive(Module, Debug)]
pub struct PriorMlp {
    /// `3 → H_p`, then ReLU (blob layer `Prior1`).
    pub l1: Linear,
    /// `H_p → 2C` (blob layer `Prior2`): rows `0..C` are γ, `C..2C` are β.
    pub l2: Linear,
}

impl PriorMlp {
    /// `(γ, β)`, each `[B, C]`, for priors `[B, 3]`.
    pub fn forward(&self, g_prior: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let gb = self.l2.forward(relu(self.l1.forward(g_prior)));
        let [_, two_c] = gb.dims();
        let c = two_c / 2;
        (gb.clone().narrow(1, 0, c), gb.narrow(1, c, c))
    }

    /// FiLM: `γ ⊙ f + β` for features `[B, C]`.
    pub fn film(&self, g_prior: Tensor<2>, f: Tensor<2>) -> Tensor<2> {
        let (gamma, beta) = self.forward(g_prior);
        gamma * f + beta
    }
}
