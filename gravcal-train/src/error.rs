//! The trainer's errors: every variant that is about a file names it.

use std::path::PathBuf;

/// Why training, export or loading failed.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// The dataset could not be read (the message names the file).
    #[error("dataset: {0}")]
    Dataset(#[from] gravcal_host::dataset::DatasetError),
    /// The dataset is readable but unusable for training.
    #[error("dataset {path}: {message}")]
    BadDataset {
        /// The dataset folder.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A model-directory file is missing pieces or malformed.
    #[error("{path}: {message}")]
    BadModelFile {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A setting is out of range.
    #[error("invalid setting: {0}")]
    Config(String),
    /// Training diverged: the weights are no longer finite.
    #[error("training diverged: {0}")]
    Diverged(String),
    /// Building a heads blob failed.
    #[error("heads blob: {0}")]
    Blob(#[from] gravcal_host::heads_blob::BlobBuildError),
}

impl TrainError {
    /// An I/O error on `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        TrainError::Io {
            path: path.into(),
            source,
        }
    }

    /// A malformed model file.
    pub fn bad_file(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        TrainError::BadModelFile {
            path: path.into(),
            message: message.into(),
        }
    }
}

/// An I/O error without a path yet (the caller names the file, see `write_model_dir`).
impl From<std::io::Error> for TrainError {
    fn from(source: std::io::Error) -> Self {
        TrainError::Io {
            path: PathBuf::new(),
            source,
        }
    }
}
