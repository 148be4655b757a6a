//! Image-only head (paper section 4.4): raw, unconditioned features `f → C → H_i → ReLU → 3`
//! (blob layers `Img1`, `Img2`), normalized to `g_img`.

use crate::tensor_geometry::normalize;
use burn::nn::Linear;
use burn::prelude::*;
use burn::tensor::activation::relu;

/// The image head.
#[derive(Module, Debug)]
pub struct ImageHead {
    /// `C → H_i`, then ReLU.
    pub l1: Linear,
    /// `H_i → 3`.
    pub l2: Linear,
}

impl ImageHead {
    /// `(raw output, g_img = normalize(raw))`, each `[B, 3]`.
    pub fn forward(&self, f: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let raw = self.l2.forward(relu(self.l1.forward(f)));
        (raw.clone(), normalize(raw))
    }
}
