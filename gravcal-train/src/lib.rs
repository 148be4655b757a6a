//! The GravCal trainer: burn training of the paper's heads (section 4) on cached backbone
//! features, and their export for `gravcal-nostd` in f32 and int8.
//!
//! | module | what |
//! |---|---|
//! | [`backbone_tail`] | the fine-tuned last MBConv blocks + head conv |
//! | [`prior_mlp`] | PriorMLP and FiLM |
//! | [`correction_head`] | residual rotation `δx, δy` and the gate τ |
//! | [`image_head`] | image-only gravity |
//! | [`model`] | the whole heads model, its variants, init, blob-layout conversion |
//! | [`tensor_geometry`] | differentiable S² geometry (`R_y R_x`, safe angle) |
//! | [`dense`] | burn `Linear` ↔ blob rows |
//! | [`loss`] | the 4-term loss with the oracle gate target |
//! | [`data`] | frames in memory, batches, feature standardization |
//! | [`metrics`] | evaluation through gravcal-nostd's fusion, per-bin tables |
//! | [`gate_calibration`] | τ/δ calibration on validation scenes |
//! | [`out_of_fold`] | held-out folds of the training scenes, the gate fitted on their predictions |
//! | [`train`] | the training loop |
//! | [`export`] | model directory writer and loader |
//! | [`plot`] | training curves PNG |
//! | [`run`] | one CLI run end to end |
//! | [`requantize`] | a trained model's int8 blob written again, without training |
//! | [`recalibrate`] | a trained model's gate calibration fitted again, without training |
//! | [`weight_average`] | exponential moving average of the weights (`--ema`) |
//! | [`synthetic`] | seeded synthetic datasets (tests, benchmark) |
//! | [`error`] | typed errors |

pub mod backbone_tail;
pub mod correction_head;
pub mod data;
pub mod dense;
pub mod error;
pub mod export;
pub mod gate_calibration;
pub mod image_head;
pub mod loss;
pub mod metrics;
pub mod model;
pub mod out_of_fold;
pub mod plot;
pub mod prior_mlp;
pub mod recalibrate;
pub mod requantize;
pub mod run;
pub mod synthetic;
pub mod tensor_geometry;
pub mod train;
pub mod weight_average;

pub use error::TrainError;
pub use export::{LoadedModel, load_model_dir};
pub use model::{GravCalModel, Variant};
pub use train::{TrainConfig, train};
