//! GravCal on a host computer: everything that needs `std`.
//!
//! | module | what |
//! |---|---|
//! | [`atomic`] | write-to-temporary-then-rename output files |
//! | [`cli_backbone`] | the `assets`, `backbone` and `bench` subcommands |
//! | [`backbone`] | EfficientNet-Lite0 weights → ONNX → tract, camera models, the fused remap |
pub mod atomic;
pub mod backbone;
pub mod cli_backbone;
