//! The GravCal trainer: burn training of the heads and their quantized export.
//!
//! This crate is empty until the trainer lands (issue "burn trainer, quantized export and the
//! shipped default model"); it exists so that the workspace has its final shape.
