//! Datasets: recordings turned into labelled, prior-annotated frames with cached backbone
//! features (paper sections 3.2-3.4).
//!
//! - [`format`]: the on-disk layout, its writer and its loader (what the trainer reads).
pub mod format;

pub use format::{Dataset, DatasetError, DatasetMeta, FeatureDtype, FrameRow, Split, SplitSpec};
