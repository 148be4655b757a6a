//! Datasets: recordings turned into labelled, prior-annotated frames with cached backbone
//! features (paper sections 3.2-3.4).
//!
//! - [`format`]: the on-disk layout, its writer and its loader (what the trainer reads);
//! - [`build`]: `gravcal dataset build`, recordings → dataset;
//! - [`summary`]: `summary.json`, the prior-error and tilt statistics of a dataset.
pub mod build;
pub mod format;
pub mod summary;

pub use format::{Dataset, DatasetError, DatasetMeta, FeatureDtype, FrameRow, Split, SplitSpec};
