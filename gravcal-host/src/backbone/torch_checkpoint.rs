//! PyTorch checkpoints (`.pth`, legacy or zip) read into plain `f32` tensors, through the
//! `pytorch-reader` crate (no Python, no torch).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use pytorch_reader::{DType, PytorchReader};

/// Why a checkpoint could not be used.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// The file is not a readable torch checkpoint.
    #[error("cannot read torch checkpoint {path}: {source}")]
    Read {
        path: PathBuf,
        #[source]
        source: pytorch_reader::PytorchError,
    },
    /// A tensor's bytes could not be read (truncated file).
    #[error("cannot read tensor `{name}` of {path}: {source}")]
    TensorBytes {
        path: PathBuf,
        name: String,
        #[source]
        source: std::io::Error,
    },
    /// A tensor the model needs is not in the checkpoint.
    #[error("checkpoint has no tensor `{0}`")]
    Missing(String),
    /// A tensor has another shape than the model expects.
    #[error("tensor `{name}` has shape {found:?}, expected {expected:?}")]
    Shape {
        name: String,
        found: Vec<usize>,
        expected: Vec<usize>,
    },
    /// A weight holds NaN or infinity.
    #[error("tensor `{0}` holds a non-finite value")]
    NonFinite(String),
}

/// One `f32` tensor, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct F32Tensor {
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

/// The floating-point tensors of a checkpoint by name, converted to `f32`. Integer entries
/// (BatchNorm's `num_batches_tracked`) are counted in [`Checkpoint::entries`] but not kept.
#[derive(Debug, Clone)]
pub struct Checkpoint {
    tensors: BTreeMap<String, F32Tensor>,
    entries: usize,
}

impl Checkpoint {
    /// Reads every floating-point tensor of a `.pth` file.
    pub fn open(path: &Path) -> Result<Self, CheckpointError> {
        let reader = PytorchReader::new(path).map_err(|source| CheckpointError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        let entries = reader.len();
        let mut tensors = BTreeMap::new();
        for (name, t) in reader.tensors() {
            let bytes = || {
                t.read().map_err(|source| CheckpointError::TensorBytes {
                    path: path.to_path_buf(),
                    name: name.clone(),
                    source,
                })
            };
            let data: Vec<f32> = match t.dtype() {
                DType::F32 => bytes()?
                    .chunks_exact(4)
                    .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                    .collect(),
                DType::F64 => bytes()?
                    .chunks_exact(8)
                    .map(|c| {
                        let mut b = [0u8; 8];
                        b.copy_from_slice(c);
                        f64::from_le_bytes(b) as f32
                    })
                    .collect(),
                _ => continue,
            };
            tensors.insert(
                name.clone(),
                F32Tensor {
                    shape: t.shape().to_vec(),
                    data,
                },
            );
        }
        Ok(Checkpoint { tensors, entries })
    }

    /// Builds a checkpoint from tensors already in memory (tests, trainer output).
    pub fn from_tensors(tensors: BTreeMap<String, F32Tensor>) -> Self {
        let entries = tensors.len();
        Checkpoint { tensors, entries }
    }

    /// Number of entries in the file, integer ones included.
    pub fn entries(&self) -> usize {
        self.entries
    }

    /// Names of the floating-point tensors, sorted.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.tensors.keys().map(String::as_str)
    }

    /// The tensor `name`, checked to have shape `expected` and finite values.
    pub fn get(&self, name: &str, expected: &[usize]) -> Result<&F32Tensor, CheckpointError> {
        let t = self
            .tensors
            .get(name)
            .ok_or_else(|| CheckpointError::Missing(name.to_string()))?;
        if t.shape != expected {
            return Err(CheckpointError::Shape {
                name: name.to_string(),
                found: t.shape.clone(),
                expected: expected.to_vec(),
            });
        }
        if t.data.iter().any(|v| !v.is_finite()) {
            return Err(CheckpointError::NonFinite(name.to_string()));
        }
        Ok(t)
    }

    /// The tensor `name` with whatever shape it has.
    pub fn get_any(&self, name: &str) -> Option<&F32Tensor> {
        self.tensors.get(name)
    }
}
