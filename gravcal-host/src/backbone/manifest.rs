//! The manifest that travels with a backbone ONNX file: input size, the input normalization
//! and which outputs hold the feature and (optionally) the ImageNet logits. Normalization is
//! a property of the weights, so it lives here, not in the code.
//!
//! It is a JSON file beside the model, `<model>.json` (`efficientnet-lite0.onnx` →
//! `efficientnet-lite0.json`):
//!
//! ```json
//! { "format": 1, "name": "efficientnet-lite0",
//!   "input_height": 224, "input_width": 224,
//!   "mean": [127.0, 127.0, 127.0], "std": [128.0, 128.0, 128.0],
//!   "feature_output": "features", "logits_output": "logits" }
//! ```
//!
//! The input is NCHW, RGB, and a pixel value `v` in 0..=255 enters the network as
//! `(v - mean[c]) / std[c]`. A torchvision-style B0 export uses
//! `mean = [123.675, 116.28, 103.53]`, `std = [58.395, 57.12, 57.375]`.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::atomic::write_atomic;

/// Current manifest format.
pub const MANIFEST_FORMAT: u32 = 1;

/// Largest input height or width a manifest may declare (the runtime allocates
/// `batch · 3 · height · width` floats; EfficientNets take 224 to 600).
pub const MAX_INPUT_SIDE: usize = 4096;

/// See the module documentation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub format: u32,
    pub name: String,
    pub input_height: usize,
    pub input_width: usize,
    /// Per-channel (R, G, B) mean on the 0..=255 scale.
    pub mean: [f32; 3],
    /// Per-channel (R, G, B) standard deviation on the 0..=255 scale.
    pub std: [f32; 3],
    /// Name of the `[N, C]` feature output.
    pub feature_output: String,
    /// Name of the `[N, 1000]` ImageNet logits output, if the model has one.
    #[serde(default)]
    pub logits_output: Option<String>,
}

/// Why a manifest could not be used.
#[derive(Debug, thiserror::Error)]
pub enum ManifestError {
    #[error(
        "backbone manifest {path} not found; a backbone ONNX file needs a JSON manifest beside \
         it, e.g. {{\"format\": 1, \"name\": \"my-b0\", \"input_height\": 224, \"input_width\": 224, \
         \"mean\": [123.675, 116.28, 103.53], \"std\": [58.395, 57.12, 57.375], \
         \"feature_output\": \"features\", \"logits_output\": null}}"
    )]
    Missing { path: PathBuf },
    #[error("cannot read backbone manifest {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("backbone manifest {path} is not valid: {message}")]
    Invalid { path: PathBuf, message: String },
}

impl Manifest {
    /// The manifest of the Lite0 variant whose feature output is the activation after MBConv
    /// block `block` (`block_{block}`, `[N, C, H, W]`; no logits).
    pub fn lite0_block(block: usize) -> Self {
        Manifest {
            name: format!("efficientnet-lite0-block{block}"),
            feature_output: format!("block_{block}"),
            logits_output: None,
            ..Self::lite0()
        }
    }

    /// The manifest of the pinned Lite0 with a fine-tuned tail (pooled feature only).
    pub fn lite0_finetuned() -> Self {
        Manifest {
            name: "efficientnet-lite0-finetuned".into(),
            logits_output: None,
            ..Self::lite0()
        }
    }

    /// The manifest of the shipped EfficientNet-Lite0: TF-style inputs, (v − 127) / 128.
    pub fn lite0() -> Self {
        Manifest {
            format: MANIFEST_FORMAT,
            name: "efficientnet-lite0".into(),
            input_height: 224,
            input_width: 224,
            mean: [127.0; 3],
            std: [128.0; 3],
            feature_output: super::onnx_writer::FEATURES_NAME.into(),
            logits_output: Some(super::onnx_writer::LOGITS_NAME.into()),
        }
    }

    /// Where the manifest of `model` lives.
    pub fn path_for(model: &Path) -> PathBuf {
        model.with_extension("json")
    }

    /// Reads and checks the manifest beside `model`.
    pub fn for_model(model: &Path) -> Result<Self, ManifestError> {
        let path = Self::path_for(model);
        let text = match std::fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return Err(ManifestError::Missing { path });
            }
            Err(source) => return Err(ManifestError::Io { path, source }),
        };
        Self::parse(&text, &path)
    }

    /// Parses and checks a manifest's text; `path` names it in errors.
    pub fn parse(text: &str, path: &Path) -> Result<Self, ManifestError> {
        let m: Manifest = serde_json::from_str(text).map_err(|e| ManifestError::Invalid {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        m.validate().map_err(|message| ManifestError::Invalid {
            path: path.to_path_buf(),
            message,
        })?;
        Ok(m)
    }

    /// Checks the values make sense.
    pub fn validate(&self) -> Result<(), String> {
        if self.format != MANIFEST_FORMAT {
            return Err(format!(
                "format {} (this gravcal reads {MANIFEST_FORMAT})",
                self.format
            ));
        }
        if self.input_height == 0 || self.input_width == 0 {
            return Err("input size is zero".into());
        }
        if self.input_height > MAX_INPUT_SIDE || self.input_width > MAX_INPUT_SIDE {
            return Err(format!(
                "input size {}×{} is larger than {MAX_INPUT_SIDE}×{MAX_INPUT_SIDE}",
                self.input_height, self.input_width
            ));
        }
        if self.mean.iter().any(|m| !m.is_finite())
            || self.std.iter().any(|s| !s.is_finite() || *s <= 0.0)
        {
            return Err("mean must be finite and std finite and positive".into());
        }
        if self.feature_output.is_empty() {
            return Err("feature_output is empty".into());
        }
        Ok(())
    }

    /// Writes the manifest beside `model`, atomically.
    pub fn write_for(&self, model: &Path) -> Result<(), std::io::Error> {
        let text = serde_json::to_string_pretty(self).map_err(std::io::Error::other)?;
        write_atomic(&Self::path_for(model), |w| {
            use std::io::Write;
            w.write_all(text.as_bytes())
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Fuzz finding (target `manifest`): any input size was accepted, so
    /// `"input_width": 8888888888888888224` reached the runtime's `batch · 3 · h · w`, which
    /// overflows (a panic in debug builds, a wrong allocation size in release).
    #[test]
    fn rejects_huge_input_size() {
        let mut m = Manifest::lite0();
        m.input_width = 8888888888888888224;
        let text = serde_json::to_string(&m).unwrap();
        let e = Manifest::parse(&text, Path::new("b0.json")).unwrap_err();
        assert!(
            e.to_string().contains("b0.json") && e.to_string().contains("larger than"),
            "{e}"
        );
        m.input_width = MAX_INPUT_SIDE;
        m.input_height = MAX_INPUT_SIDE;
        assert!(m.validate().is_ok());
        m.input_height += 1;
        assert!(m.validate().is_err());
    }
}
