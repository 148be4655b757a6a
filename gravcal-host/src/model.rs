//! A trained GravCal model on the host: the heads of a `MODEL_DIR` (as `gravcal-train`
//! writes it) evaluated by the no_std core, in f32 or int8, behind the backbone.
//!
//! `MODEL_DIR` holds `manifest.json`, `weights.safetensors` (the f32 weights of the heads) and
//! `heads_int8.gchd` (the int8 GCHD blob, see `gravcal_nostd::blob`), and, for a model that
//! fine-tuned the backbone, its tail (see [`Model::backbone_tail`]). The f32 GCHD blob the
//! no_std core evaluates is written from `weights.safetensors` on load (the same bytes the
//! trainer's export writes: [`HeadsWeights::to_f32_blob`]); folders written before
//! `weights.safetensors` was the only f32 copy may instead carry `heads_f32.gchd`, read as
//! it is. The shipped default is `models/default` in the repository; `models/mav` is the same
//! model with its gate fitted for MAV forward cameras; `models/all-scenes` is a second design
//! (a spatial neck, every real scene trained on) for those who need its image estimate.
use std::path::{Path, PathBuf};

use crate::heads_blob::HeadsWeights;
use gravcal_nostd::blob::{HeadsBlob, MAX_FEATURES, MAX_HIDDEN};
use gravcal_nostd::fusion::{Fused, FusionError, estimate};
use gravcal_nostd::heads::{Features, Scratch};
use gravcal_nostd::nalgebra::{Unit, Vector3};

/// File name of the f32 weights of the heads (safetensors).
pub const WEIGHTS: &str = "weights.safetensors";
/// File name of an f32 heads blob, read where a folder has no [`WEIGHTS`].
pub const HEADS_F32: &str = "heads_f32.gchd";
/// File name of the int8 heads blob.
pub const HEADS_INT8: &str = "heads_int8.gchd";
/// File name of the manifest.
pub const MANIFEST: &str = "manifest.json";

/// The default model folder of the repository (`models/default`), found next to the workspace
/// at build time, or `$GRAVCAL_MODEL`.
pub fn default_model_dir() -> PathBuf {
    if let Some(p) = std::env::var_os("GRAVCAL_MODEL") {
        return PathBuf::from(p);
    }
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/default")
}

/// The repository's model for MAV forward cameras (`models/mav`: the default with its gate
/// recalibrated on MAV recordings), found next to the workspace at build time.
pub fn mav_model_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/mav")
}

/// The repository's model trained on every real scene (`models/all-scenes`: spatial neck, gate
/// fitted out of fold; not the default, see its card), found next to the workspace at build time.
pub fn all_scenes_model_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/all-scenes")
}

/// Why a model could not be loaded or run.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// A file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A file is not valid.
    #[error("{path}: {message}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What was wrong.
        message: String,
    },
    /// The heads refused the inputs.
    #[error("heads: {0}")]
    Heads(#[from] FusionError),
    /// The model's backbone could not be fetched or written.
    #[error("backbone: {0}")]
    Backbone(Box<crate::backbone::assets::AssetError>),
    /// The prior is not a usable direction.
    #[error("the prior {0:?} is not a finite, non-zero vector")]
    Prior([f64; 3]),
}

/// A loaded model.
#[derive(Clone, Debug)]
pub struct Model {
    /// The folder.
    pub dir: PathBuf,
    /// `manifest.json`.
    pub manifest: serde_json::Value,
    f32_blob: Vec<u8>,
    int8_blob: Vec<u8>,
    features: usize,
}

fn read(path: &Path) -> Result<Vec<u8>, ModelError> {
    std::fs::read(path).map_err(|source| ModelError::Io {
        path: path.to_path_buf(),
        source,
    })
}

impl Model {
    /// Loads and validates `dir` (the weights and the int8 blob parse and agree on
    /// dimensions, the manifest is JSON).
    pub fn load(dir: &Path) -> Result<Self, ModelError> {
        let manifest = read(&dir.join(MANIFEST))?;
        let f32_blob = Self::f32_blob_of(dir)?;
        let int8_blob = read(&dir.join(HEADS_INT8))?;
        Self::from_bytes(dir, &manifest, f32_blob, int8_blob)
    }

    /// The f32 blob of `dir`: written from [`WEIGHTS`], or [`HEADS_F32`] in a folder without
    /// it.
    fn f32_blob_of(dir: &Path) -> Result<Vec<u8>, ModelError> {
        let path = dir.join(WEIGHTS);
        let legacy = dir.join(HEADS_F32);
        if !path.exists() && legacy.exists() {
            return read(&legacy);
        }
        let invalid = |message: String| ModelError::Invalid {
            path: path.clone(),
            message,
        };
        HeadsWeights::from_safetensors(&read(&path)?)
            .map_err(|e| invalid(e.to_string()))?
            .to_f32_blob()
            .map_err(|e| invalid(e.to_string()))
    }

    /// [`Model::load`] on the files' bytes; `dir` names the folder in errors.
    pub fn from_bytes(
        dir: &Path,
        manifest: &[u8],
        f32_blob: Vec<u8>,
        int8_blob: Vec<u8>,
    ) -> Result<Self, ModelError> {
        let mpath = dir.join(MANIFEST);
        let manifest: serde_json::Value =
            serde_json::from_slice(manifest).map_err(|e| ModelError::Invalid {
                path: mpath.clone(),
                message: e.to_string(),
            })?;
        let parse = |bytes: &[u8], name: &str| {
            HeadsBlob::parse(bytes)
                .map(|b| b.dims())
                .map_err(|e| ModelError::Invalid {
                    path: dir.join(name),
                    message: format!("{e}"),
                })
        };
        let d32 = parse(&f32_blob, WEIGHTS)?;
        let d8 = parse(&int8_blob, HEADS_INT8)?;
        if d32 != d8 {
            return Err(ModelError::Invalid {
                path: dir.join(HEADS_INT8),
                message: format!("dimensions {d8:?} differ from the f32 blob's {d32:?}"),
            });
        }
        Ok(Self {
            dir: dir.to_path_buf(),
            manifest,
            f32_blob,
            int8_blob,
            features: d32.features,
        })
    }

    /// Feature dimension `C` the heads take.
    pub fn feature_dim(&self) -> usize {
        self.features
    }

    /// The backbone sha256 the model was trained with, if the manifest says.
    pub fn backbone_sha256(&self) -> Option<&str> {
        self.manifest
            .pointer("/backbone/sha256")
            .or_else(|| self.manifest.get("backbone_sha256"))
            .and_then(|v| v.as_str())
    }

    /// The fine-tuned backbone tail the model was trained with (`manifest.backbone.tail`, a
    /// file in the folder) and the sha256 of the full graph it makes, or `None` for a model on
    /// the pinned backbone as it is. See [`crate::backbone::finetuned_tail`].
    pub fn backbone_tail(&self) -> Result<Option<(PathBuf, String)>, ModelError> {
        let Some(name) = self.manifest.pointer("/backbone/tail") else {
            return Ok(None);
        };
        let bad = |message: &str| ModelError::Invalid {
            path: self.dir.join(MANIFEST),
            message: message.into(),
        };
        let name = name
            .as_str()
            .filter(|n| !n.is_empty() && Path::new(n).file_name() == Some(std::ffi::OsStr::new(n)))
            .ok_or_else(|| bad("backbone.tail must be a file name inside the model folder"))?;
        let sha = self
            .backbone_sha256()
            .filter(|s| s.len() == 64 && s.bytes().all(|b| b.is_ascii_hexdigit()))
            .ok_or_else(|| bad("backbone.tail needs backbone.sha256 (64 hex digits)"))?;
        Ok(Some((self.dir.join(name), sha.to_ascii_lowercase())))
    }

    /// The backbone file this model runs behind: the pinned Lite0 (fetched on first use) or,
    /// for a model with a fine-tuned tail, that graph (written into the cache on first use and
    /// checked against the manifest's sha256).
    pub fn ensure_backbone(
        &self,
        assets: &crate::backbone::assets::Assets,
        progress: &mut dyn FnMut(&str),
    ) -> Result<PathBuf, ModelError> {
        let path = match self.backbone_tail()? {
            Some((tail, sha)) => assets.ensure_finetuned_backbone(&tail, &sha, progress),
            None => assets.ensure_backbone(progress),
        };
        path.map_err(|e| ModelError::Backbone(Box::new(e)))
    }

    /// The GCHD bytes of a precision (what `gravcal model blob` writes for firmware).
    pub fn blob_bytes(&self, int8: bool) -> &[u8] {
        if int8 {
            &self.int8_blob
        } else {
            &self.f32_blob
        }
    }

    /// The blob of a precision.
    pub fn blob(&self, int8: bool) -> Result<HeadsBlob<'_>, ModelError> {
        let (bytes, name) = if int8 {
            (&self.int8_blob, HEADS_INT8)
        } else {
            (&self.f32_blob, WEIGHTS)
        };
        // Validated in `load`; parsing again is a cheap pass over bytes we own.
        HeadsBlob::parse(bytes).map_err(|e| ModelError::Invalid {
            path: self.dir.join(name),
            message: format!("{e}"),
        })
    }

    /// Heads and fusion on a prior (output camera frame) and backbone features.
    pub fn estimate(
        &self,
        g_prior: [f64; 3],
        features: &[f32],
        int8: bool,
    ) -> Result<Fused, ModelError> {
        let v = Vector3::new(g_prior[0] as f32, g_prior[1] as f32, g_prior[2] as f32);
        let n = v.norm();
        if !(n.is_finite() && n > 1e-6) {
            return Err(ModelError::Prior(g_prior));
        }
        let g = Unit::new_unchecked(v / n);
        let mut scratch = Box::new(Scratch::<MAX_FEATURES, MAX_HIDDEN>::new());
        Ok(estimate(
            &self.blob(int8)?,
            &g,
            Features::F32(features),
            &mut scratch,
        )?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::heads_blob::HeadsWeights;
    use gravcal_nostd::blob::Dims;

    fn small_dims() -> Dims {
        Dims {
            features: 8,
            prior_hidden: 4,
            corr_hidden: 4,
            img_hidden: 4,
        }
    }

    fn model(manifest: &str) -> Model {
        let dims = small_dims();
        let w = HeadsWeights::synthetic(dims, 1, 0.1);
        let f32_blob = w.to_f32_blob().unwrap();
        let int8_blob = w.to_int8_blob(&[0.01; 6]).unwrap();
        Model::from_bytes(Path::new("m"), manifest.as_bytes(), f32_blob, int8_blob).unwrap()
    }

    #[test]
    fn f32_blob_is_written_from_the_weights_or_read_from_an_older_folder() {
        let dims = small_dims();
        let w = HeadsWeights::synthetic(dims, 2, 0.1);
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path();
        std::fs::write(p.join(MANIFEST), "{}").unwrap();
        std::fs::write(p.join(HEADS_INT8), w.to_int8_blob(&[0.01; 6]).unwrap()).unwrap();
        std::fs::write(p.join(WEIGHTS), w.to_safetensors().unwrap()).unwrap();
        let m = Model::load(p).unwrap();
        assert_eq!(m.blob_bytes(false), w.to_f32_blob().unwrap().as_slice());
        assert_eq!(
            HeadsWeights::from_safetensors(&w.to_safetensors().unwrap()).unwrap(),
            w
        );
        // A folder of an older trainer: heads_f32.gchd without weights.safetensors.
        std::fs::remove_file(p.join(WEIGHTS)).unwrap();
        let other = HeadsWeights::synthetic(dims, 3, 0.1).to_f32_blob().unwrap();
        std::fs::write(p.join(HEADS_F32), &other).unwrap();
        assert_eq!(Model::load(p).unwrap().blob_bytes(false), other.as_slice());
        // Neither: the error names the weights file.
        std::fs::remove_file(p.join(HEADS_F32)).unwrap();
        let e = Model::load(p).unwrap_err().to_string();
        assert!(e.contains(WEIGHTS), "{e}");
        // Weights of other dimensions than the int8 blob's are refused.
        let small = HeadsWeights::synthetic(
            Dims {
                features: 6,
                ..dims
            },
            2,
            0.1,
        );
        std::fs::write(p.join(WEIGHTS), small.to_safetensors().unwrap()).unwrap();
        let e = Model::load(p).unwrap_err().to_string();
        assert!(e.contains("differ"), "{e}");
    }

    #[test]
    fn backbone_tail_reference_is_checked() {
        let sha = "ab".repeat(32);
        assert!(model("{}").backbone_tail().unwrap().is_none());
        let ok = model(&format!(
            r#"{{"backbone": {{"sha256": "{}", "tail": "backbone_tail.safetensors"}}}}"#,
            sha.to_uppercase()
        ));
        assert_eq!(
            ok.backbone_tail().unwrap(),
            Some((
                Path::new("m").join("backbone_tail.safetensors"),
                sha.clone()
            ))
        );
        for (manifest, want) in [
            (
                format!(r#"{{"backbone": {{"sha256": "{sha}", "tail": "../x.safetensors"}}}}"#),
                "a file name inside the model folder",
            ),
            (
                format!(r#"{{"backbone": {{"sha256": "{sha}", "tail": 3}}}}"#),
                "a file name inside the model folder",
            ),
            (
                r#"{"backbone": {"tail": "t.safetensors"}}"#.to_string(),
                "needs backbone.sha256",
            ),
            (
                r#"{"backbone": {"sha256": "zz", "tail": "t.safetensors"}}"#.to_string(),
                "needs backbone.sha256",
            ),
        ] {
            let e = model(&manifest).backbone_tail().unwrap_err().to_string();
            assert!(e.contains(want) && e.contains("manifest.json"), "{e}");
        }
    }
}
