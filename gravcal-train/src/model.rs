//! The whole GravCal heads model (paper section 4) in burn: PriorMLP/FiLM, correction head,
//! image head and the gate fusion, with the parameter layout of `gravcal_nostd::heads` so that
//! export and import are copies ([`GravCalModel::to_weights`], [`GravCalModel::from_weights`]).
//!
//! `g_corr = normalize(R_y(δy) R_x(δx) g_prior)`, `g = normalize(τ g_img + (1 − τ) g_corr)`.
//! [`Variant`] selects the paper's evaluation variants: IMU-only (`τ = 0`), image-only
//! (`τ = 1`), fused.

use crate::correction_head::{CorrectionHead, TAU_BIAS_INIT};
use crate::dense::{linear_from_rows, linear_to_rows};
use crate::image_head::ImageHead;
use crate::prior_mlp::PriorMlp;
use crate::tensor_geometry::{apply_correction, normalize};
use burn::prelude::*;
use gravcal_host::heads_blob::{HeadsWeights, SplitMix64};
use gravcal_nostd::blob::{Dims, LAYERS, LayerId};

/// Default PriorMLP width `H_p`: the input is a 3-vector, 32 ReLUs are plenty for a smooth map
/// `S² → (γ, β)`; its second layer (`H_p × 2C`) is the largest single layer, so it is kept small.
pub const DEFAULT_PRIOR_HIDDEN: usize = 32;
/// Default correction-head width `H_c`: it learns small residuals and the gate.
pub const DEFAULT_CORR_HIDDEN: usize = 128;
/// Default image-head width `H_i`: the image-only regression is the hardest task of the three.
pub const DEFAULT_IMG_HIDDEN: usize = 256;

/// The default dimensions at feature width `c`. At `C = 1280` the int8 blob is 598 600 bytes
/// (585 KiB; see the README): below the 700 KiB budget that leaves room for the firmware in
/// 1 MiB of flash.
pub fn default_dims(c: usize) -> Dims {
    Dims {
        features: c,
        prior_hidden: DEFAULT_PRIOR_HIDDEN,
        corr_hidden: DEFAULT_CORR_HIDDEN,
        img_hidden: DEFAULT_IMG_HIDDEN,
    }
}

/// Which prediction `g_pred` is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Variant {
    /// Gate fusion with the learned τ.
    Fused,
    /// `τ = 0`: the corrected prior `g_corr`.
    ImuOnly,
    /// `τ = 1`: the image estimate `g_img`.
    ImageOnly,
}

impl Variant {
    /// All variants, in report order.
    pub const ALL: [Variant; 3] = [Variant::Fused, Variant::ImuOnly, Variant::ImageOnly];

    /// Name used in logs and manifests.
    pub fn name(self) -> &'static str {
        match self {
            Variant::Fused => "fused",
            Variant::ImuOnly => "imu-only",
            Variant::ImageOnly => "image-only",
        }
    }
}

/// The heads.
#[derive(Module, Debug)]
pub struct GravCalModel {
    /// PriorMLP (FiLM generator).
    pub prior: PriorMlp,
    /// Correction head on `f̃`.
    pub correction: CorrectionHead,
    /// Image head on `f`.
    pub image: ImageHead,
}

/// Everything one forward pass computes (`[B, 1]` scalars, `[B, 3]` vectors).
#[derive(Clone, Debug)]
pub struct Forward {
    /// `δx`, radians.
    pub delta_x: Tensor<2>,
    /// `δy`, radians.
    pub delta_y: Tensor<2>,
    /// τ logit.
    pub tau_logit: Tensor<2>,
    /// Correction-head outputs `h₁, h₂, h₃` `[B, 3]`.
    pub corr_logits: Tensor<2>,
    /// τ of the variant (the learned one for [`Variant::Fused`], else 0 or 1).
    pub tau: Tensor<2>,
    /// The learned τ, whatever the variant (for the gate loss).
    pub tau_learned: Tensor<2>,
    /// Image head output before normalization.
    pub img_raw: Tensor<2>,
    /// `g_img`.
    pub g_img: Tensor<2>,
    /// `g_corr`.
    pub g_corr: Tensor<2>,
    /// `g_pred` of the variant.
    pub g_pred: Tensor<2>,
}

impl GravCalModel {
    /// Builds the model from blob-layout weights on `device`.
    pub fn from_weights(w: &HeadsWeights, device: &Device) -> Self {
        let lin = |id: LayerId| {
            let (k, n) = w.dims.shape(id);
            let i = id as usize;
            linear_from_rows(k, n, &w.weights[i], &w.bias[i], device)
        };
        GravCalModel {
            prior: PriorMlp {
                l1: lin(LayerId::Prior1),
                l2: lin(LayerId::Prior2),
            },
            correction: CorrectionHead {
                l1: lin(LayerId::Corr1),
                l2: lin(LayerId::Corr2),
            },
            image: ImageHead {
                l1: lin(LayerId::Img1),
                l2: lin(LayerId::Img2),
            },
        }
    }

    /// The weights in blob layout (a copy).
    pub fn to_weights(&self) -> HeadsWeights {
        let layers = [
            &self.prior.l1,
            &self.prior.l2,
            &self.correction.l1,
            &self.correction.l2,
            &self.image.l1,
            &self.image.l2,
        ];
        let mut weights: [Vec<f32>; 6] = Default::default();
        let mut bias: [Vec<f32>; 6] = Default::default();
        for (i, l) in layers.iter().enumerate() {
            (weights[i], bias[i]) = linear_to_rows(l);
        }
        let [_, prior_hidden] = self.prior.l1.weight.dims();
        let [features, corr_hidden] = self.correction.l1.weight.dims();
        let [_, img_hidden] = self.image.l1.weight.dims();
        HeadsWeights {
            dims: Dims {
                features,
                prior_hidden,
                corr_hidden,
                img_hidden,
            },
            weights,
            bias,
        }
    }

    /// Runs the heads and the fusion on features `[B, C]` and priors `[B, 3]`.
    pub fn forward(&self, f: Tensor<2>, g_prior: Tensor<2>, variant: Variant) -> Forward {
        let (img_raw, g_img) = self.image.forward(f.clone());
        self.forward_given_image(f, g_prior, img_raw, g_img, variant)
    }

    /// [`Self::forward`] with the image estimate `g_img` `[B, 3]` given instead of computed
    /// (the out-of-fold gate stage, `crate::out_of_fold`): the image head does not run, and
    /// `img_raw` is `g_img`.
    pub fn forward_with_image(
        &self,
        f: Tensor<2>,
        g_prior: Tensor<2>,
        g_img: Tensor<2>,
        variant: Variant,
    ) -> Forward {
        self.forward_given_image(f, g_prior, g_img.clone(), g_img, variant)
    }

    fn forward_given_image(
        &self,
        f: Tensor<2>,
        g_prior: Tensor<2>,
        img_raw: Tensor<2>,
        g_img: Tensor<2>,
        variant: Variant,
    ) -> Forward {
        let f_tilde = self.prior.film(g_prior.clone(), f);
        let corr = self.correction.forward(f_tilde);
        let g_corr = apply_correction(g_prior, corr.delta_x.clone(), corr.delta_y.clone());
        let (tau, g_pred) = match variant {
            Variant::Fused => (
                corr.tau.clone(),
                fuse(corr.tau.clone(), g_img.clone(), g_corr.clone()),
            ),
            Variant::ImuOnly => (corr.tau.zeros_like(), g_corr.clone()),
            Variant::ImageOnly => (corr.tau.ones_like(), g_img.clone()),
        };
        Forward {
            delta_x: corr.delta_x,
            delta_y: corr.delta_y,
            tau_logit: corr.tau_logit,
            corr_logits: corr.logits,
            tau,
            tau_learned: corr.tau,
            img_raw,
            g_img,
            g_corr,
            g_pred,
        }
    }
}

/// The gate fusion `normalize(τ g_img + (1 − τ) g_corr)`; `τ` `[B, 1]`, the vectors `[B, 3]`.
pub fn fuse(tau: Tensor<2>, g_img: Tensor<2>, g_corr: Tensor<2>) -> Tensor<2> {
    let one_minus = tau.clone().neg().add_scalar(1.0);
    normalize(tau * g_img + one_minus * g_corr)
}

/// Seeded initial weights with the paper's initialisations.
///
/// Every layer: weights and biases uniform in `±1/sqrt(K)` (the usual fan-in rule), from a
/// [`SplitMix64`] seeded with `seed` (so the same seed gives the same model on every machine).
/// Then PriorMLP's second layer gets weights uniform in `±1e-3/sqrt(H_p)` with bias 1 on the γ
/// rows and 0 on the β rows, so FiLM starts as a near-identity (γ ≈ 1, β ≈ 0), and the τ logit
/// bias is −3.
pub fn init_weights(dims: Dims, seed: u64) -> HeadsWeights {
    let mut rng = SplitMix64(seed ^ 0x6772_6176_6361_6c31);
    let mut weights: [Vec<f32>; 6] = Default::default();
    let mut bias: [Vec<f32>; 6] = Default::default();
    for (i, &id) in LAYERS.iter().enumerate() {
        let (k, n) = dims.shape(id);
        let a = 1.0 / (k as f32).sqrt();
        weights[i] = (0..n * k).map(|_| rng.uniform(a)).collect();
        bias[i] = (0..n).map(|_| rng.uniform(a)).collect();
    }
    let p2 = LayerId::Prior2 as usize;
    let small = 1e-3 / (dims.prior_hidden as f32).sqrt();
    weights[p2].iter_mut().for_each(|w| *w = rng.uniform(small));
    for (j, b) in bias[p2].iter_mut().enumerate() {
        *b = if j < dims.features { 1.0 } else { 0.0 };
    }
    bias[LayerId::Corr2 as usize][2] = TAU_BIAS_INIT;
    HeadsWeights {
        dims,
        weights,
        bias,
    }
}
