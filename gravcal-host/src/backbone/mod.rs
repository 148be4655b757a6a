//! The visual backbone: ImageNet-pretrained EfficientNet-Lite0 weights from a PyTorch
//! checkpoint, written as ONNX in Rust and run through tract, plus the fused
//! undistort+resize+normalize preprocessing. Measurements and the choices behind them are in
//! `gravcal-host/BACKBONE.md`.
//!
//! | module | what |
//! |---|---|
//! | [`torch_checkpoint`] | `.pth` → named `f32` tensors (pytorch-reader) |
//! | [`efficientnet`] | the Lite0 architecture, BatchNorm folding, a direct reference forward |
//! | [`finetuned_tail`] | trained last blocks + head conv on top of the pinned checkpoint |
//! | [`onnx_writer`] | the ONNX graph with tract's protobuf types |
//! | [`manifest`] | input size, normalization and output names of a backbone file |
//! | [`runtime`] | loading and running a backbone with tract |
//! | [`pointwise`] | GravCal's channel-last 1×1 convolution op in the tract plan |
//! | [`depthwise`] | GravCal's channel-last depthwise convolution op |
//! | [`stem_conv`] | GravCal's few-channel stem convolution op (NCHW in, channel-last out) |
//! | [`epilogue_fusion`] | ReLU6 and residual adds folded into those ops |
//! | [`conv_substitution`] | what those ops share: a conv's operands, substitution, kernel choice |
//! | [`assets`] | the cache directory, pip download, sha256 pin, conversion on first use |
//! | [`camera`] | pinhole, radial-tangential and equidistant camera models |
//! | [`remap`] | the precomputed remap table raw frame → normalized 224×224 input |
//! | [`image_input`] | decoding frames with clear errors |
//! | [`bench`] | latency measurement |
pub mod assets;
pub mod bench;
pub mod camera;
pub mod conv_substitution;
pub mod depthwise;
pub mod efficientnet;
pub mod epilogue_fusion;
pub mod finetuned_tail;
pub mod image_input;
pub mod manifest;
pub mod onnx_writer;
pub mod pointwise;
pub mod remap;
pub mod runtime;
pub mod stem_conv;
pub mod torch_checkpoint;
