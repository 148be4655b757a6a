//! Running a backbone ONNX file through tract.
//!
//! Any model with a `[N, 3, H, W]` float input and an `[N, C]` feature output works; `H`, `W`,
//! the normalization and the output names come from its [`Manifest`], and `C` is read from
//! the model. The batch size is fixed when the model is loaded (tract optimizes for concrete
//! shapes).

use std::path::{Path, PathBuf};
use std::sync::Arc;

use tract_onnx::prelude::*;

use super::conv_substitution::Kernel;
use super::manifest::{Manifest, ManifestError};
use super::{depthwise, epilogue_fusion, pointwise, stem_conv};

/// Why a backbone could not be loaded or run.
#[derive(Debug, thiserror::Error)]
pub enum BackboneError {
    #[error(transparent)]
    Manifest(#[from] ManifestError),
    #[error("cannot load backbone {path}: {message}")]
    Load { path: PathBuf, message: String },
    #[error("backbone {path}: {message}")]
    Shape { path: PathBuf, message: String },
    #[error(
        "backbone input has {found} values, expected {expected} (batch {batch} × 3 × {h} × {w})"
    )]
    InputLength {
        found: usize,
        expected: usize,
        batch: usize,
        h: usize,
        w: usize,
    },
    #[error("backbone inference failed: {0}")]
    Run(String),
    #[error("backbone {0} has no logits output (manifest `logits_output` is null)")]
    NoLogits(PathBuf),
}

/// Makes the C allocator keep freed buffers of up to 256 MiB in the process instead of
/// mapping and unmapping them on every backbone run (glibc maps blocks from ~128 KiB up
/// freshly, and every page of a fresh mapping faults on first touch: ~2 000 faults per
/// Lite0 run here, measured with `/usr/bin/time -v`, ten times fewer with this). The process
/// then holds on to its peak heap. Process-wide, so the `gravcal` binary calls it at start;
/// a no-op where the allocator is not glibc's.
pub fn retain_freed_buffers() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        const LIMIT: libc::c_int = 256 << 20;
        // SAFETY: mallopt only sets allocator parameters; called before any other thread
        // allocates (the start of main), and it fails gracefully (returns 0) on a bad value.
        unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, LIMIT);
            libc::mallopt(libc::M_TRIM_THRESHOLD, LIMIT);
        }
    }
}

/// How to run the model.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RuntimeOptions {
    /// Images per run.
    pub batch: usize,
    /// Threads for the plan's convolutions and matrix products (1: no thread pool).
    pub threads: usize,
    /// Run convolutions channel-last: tract's `conv_nhwc` rewrite before optimization.
    /// Default on: it makes tract's depthwise convolutions 2-3× faster (see BACKBONE.md).
    pub nhwc: bool,
    /// With `nhwc`: run the convolutions as GravCal's channel-last ops — 1×1 as
    /// [`pointwise::PointwiseNhwc`], depthwise as [`depthwise::DepthwiseNhwc`], a few-channel
    /// stem as [`stem_conv::StemConv`] (AVX-512 / AVX2 + FMA picked at run time; ReLU6 and
    /// residual adds fused by [`epilogue_fusion`]) — instead of tract's lowerings. Default on
    /// where those ops have a SIMD kernel (x86-64 with AVX2 + FMA or AVX-512), off elsewhere.
    pub gravcal_kernels: bool,
}

impl Default for RuntimeOptions {
    fn default() -> Self {
        RuntimeOptions {
            batch: 1,
            threads: 1,
            nhwc: true,
            // Only where our ops have a SIMD kernel (x86-64 with AVX2 + FMA or AVX-512);
            // elsewhere (aarch64: tract has NEON kernels) tract's own lowering.
            gravcal_kernels: Kernel::best(|_| true) != Kernel::Portable,
        }
    }
}

/// What one run gives, per image.
#[derive(Debug, Clone, PartialEq)]
pub struct BackboneOutput {
    /// `batch` feature vectors of length [`Backbone::feature_dim`].
    pub features: Vec<Vec<f32>>,
    /// `batch` logit vectors, if the model has that output.
    pub logits: Option<Vec<Vec<f32>>>,
}

/// A loaded, optimized backbone.
#[derive(Debug, Clone)]
pub struct Backbone {
    plan: Arc<TypedRunnableModel>,
    /// The thread pool of the plan when `threads > 1`.
    executor: Option<tract_linalg::multithread::Executor>,
    manifest: Manifest,
    path: PathBuf,
    options: RuntimeOptions,
    feature_dim: usize,
    feature_shape: Vec<usize>,
}

fn load_err(path: &Path) -> impl Fn(TractError) -> BackboneError + '_ {
    move |e| BackboneError::Load {
        path: path.to_path_buf(),
        message: format!("{e:#}"),
    }
}

impl Backbone {
    /// Loads `path` with the manifest beside it.
    pub fn load(path: &Path, options: RuntimeOptions) -> Result<Self, BackboneError> {
        let manifest = Manifest::for_model(path)?;
        Self::load_with_manifest(path, manifest, options)
    }

    /// Loads `path` with an explicit manifest.
    pub fn load_with_manifest(
        path: &Path,
        manifest: Manifest,
        options: RuntimeOptions,
    ) -> Result<Self, BackboneError> {
        let typed = Self::typed_model(path, &manifest, &options)?;
        let shape_err = |message: String| BackboneError::Shape {
            path: path.to_path_buf(),
            message,
        };
        let fact = typed.output_fact(0).map_err(load_err(path))?;
        let dims = fact.shape.as_concrete().ok_or_else(|| {
            shape_err(format!(
                "feature output shape {:?} is not concrete",
                fact.shape
            ))
        })?;
        // The pooled `[N, C]` feature, or an activation `[N, C, H, W]` (a block output cached
        // for fine-tuning later blocks): one frame's values are the rest of the shape.
        if !(dims.len() == 2 || dims.len() == 4)
            || dims[0] != options.batch
            || dims[1..].contains(&0)
        {
            return Err(shape_err(format!(
                "feature output `{}` has shape {dims:?}, expected [{}, C] or [{}, C, H, W]",
                manifest.feature_output, options.batch, options.batch
            )));
        }
        let feature_shape = dims[1..].to_vec();
        let feature_dim = feature_shape.iter().product();
        let executor = (options.threads > 1)
            .then(|| tract_linalg::multithread::Executor::multithread(options.threads));
        let run_options = RunOptions {
            executor: executor.clone(),
            ..Default::default()
        };
        let plan = typed
            .into_runnable_with_options(&run_options)
            .map_err(load_err(path))?;
        Ok(Backbone {
            plan,
            executor,
            manifest,
            path: path.to_path_buf(),
            options,
            feature_dim,
            feature_shape,
        })
    }

    /// The model as tract optimizes it for `batch` (exposed for profiling).
    pub fn typed_model(
        path: &Path,
        manifest: &Manifest,
        options: &RuntimeOptions,
    ) -> Result<TypedModel, BackboneError> {
        let batch = options.batch;
        let err = load_err(path);
        let mut model = tract_onnx::onnx().model_for_path(path).map_err(&err)?;
        model
            .set_input_fact(
                0,
                f32::fact([batch, 3, manifest.input_height, manifest.input_width]).into(),
            )
            .map_err(&err)?;
        let mut outputs = vec![manifest.feature_output.clone()];
        outputs.extend(manifest.logits_output.clone());
        model.select_outputs_by_name(&outputs).map_err(&err)?;
        let mut typed = model.into_typed().map_err(&err)?;
        let ours = options.nhwc && options.gravcal_kernels;
        if ours {
            // Before the first declutter, which turns 1×1 convolutions into einsums and moves
            // layouts around: here every convolution is still the ONNX file's NCHW `Conv`.
            depthwise::substitute_depthwise(&mut typed).map_err(&err)?;
            stem_conv::substitute_stems(&mut typed).map_err(&err)?;
            pointwise::substitute_pointwise(&mut typed).map_err(&err)?;
        }
        typed.declutter().map_err(&err)?;
        if options.nhwc {
            use tract_onnx::tract_core::transform::get_transform;
            let t =
                get_transform("conv_nhwc")
                    .map_err(&err)?
                    .ok_or_else(|| BackboneError::Load {
                        path: path.to_path_buf(),
                        message: "tract has no conv_nhwc transform".into(),
                    })?;
            t.transform(&mut typed).map_err(&err)?;
            typed.declutter().map_err(&err)?;
            if ours {
                epilogue_fusion::fuse_epilogues(&mut typed).map_err(&err)?;
            }
        }
        typed.optimize().map_err(&err)?;
        Ok(typed)
    }

    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    pub fn options(&self) -> RuntimeOptions {
        self.options
    }

    /// Width C of the feature vector.
    pub fn feature_dim(&self) -> usize {
        self.feature_dim
    }

    /// Shape of one frame's feature: `[C]`, or `[C, H, W]` for an activation output.
    pub fn feature_shape(&self) -> &[usize] {
        &self.feature_shape
    }

    /// Number of values one run takes: `batch × 3 × H × W`.
    pub fn input_len(&self) -> usize {
        self.options.batch * 3 * self.manifest.input_height * self.manifest.input_width
    }

    /// Runs a batch of normalized NCHW images (see [`crate::backbone::remap`]).
    pub fn run(&self, input: &[f32]) -> Result<BackboneOutput, BackboneError> {
        let (h, w, n) = (
            self.manifest.input_height,
            self.manifest.input_width,
            self.options.batch,
        );
        if input.len() != self.input_len() {
            return Err(BackboneError::InputLength {
                found: input.len(),
                expected: self.input_len(),
                batch: n,
                h,
                w,
            });
        }
        let tensor = Tensor::from_shape(&[n, 3, h, w], input)
            .map_err(|e| BackboneError::Run(format!("{e:#}")))?;
        let run = || -> Result<BackboneOutput, BackboneError> {
            let out = self
                .plan
                .run(tvec!(tensor.into()))
                .map_err(|e| BackboneError::Run(format!("{e:#}")))?;
            let rows = |t: &TValue| -> Result<Vec<Vec<f32>>, BackboneError> {
                let view = t
                    .to_plain_array_view::<f32>()
                    .map_err(|e| BackboneError::Run(format!("{e:#}")))?;
                let c = view.len() / n.max(1);
                let flat: Vec<f32> = view.iter().copied().collect();
                Ok(flat.chunks_exact(c.max(1)).map(<[f32]>::to_vec).collect())
            };
            let features = rows(&out[0])?;
            let logits = if self.manifest.logits_output.is_some() && out.len() > 1 {
                Some(rows(&out[1])?)
            } else {
                None
            };
            Ok(BackboneOutput { features, logits })
        };
        match &self.executor {
            // The whole run on a worker of the plan's pool: each op's parallel part then
            // starts from inside the pool instead of waking it from outside and sleeping
            // until it is done (two thread hand-offs per op, which at batch 1 cost more
            // than the second thread gained).
            Some(tract_linalg::multithread::Executor::MultiThread(pool)) => pool.install(run),
            _ => run(),
        }
    }

    /// The optimized tract plan (for profiling).
    pub fn plan(&self) -> &Arc<TypedRunnableModel> {
        &self.plan
    }

    /// Path of the ONNX file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// ImageNet class probabilities (softmax of the logits) of one image; errors when the
    /// model has no logits output.
    pub fn classify(&self, input: &[f32]) -> Result<Vec<f32>, BackboneError> {
        let out = self.run(input)?;
        let logits = out
            .logits
            .and_then(|l| l.into_iter().next())
            .ok_or_else(|| BackboneError::NoLogits(self.path.clone()))?;
        Ok(softmax(&logits))
    }
}

/// Numerically stable softmax.
pub fn softmax(logits: &[f32]) -> Vec<f32> {
    let max = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let exp: Vec<f32> = logits.iter().map(|v| (v - max).exp()).collect();
    let sum: f32 = exp.iter().sum();
    exp.into_iter().map(|e| e / sum).collect()
}

/// Indices and probabilities of the `k` most probable classes, most probable first.
pub fn top_k(probs: &[f32], k: usize) -> Vec<(usize, f32)> {
    let mut idx: Vec<(usize, f32)> = probs.iter().copied().enumerate().collect();
    idx.sort_by(|a, b| b.1.total_cmp(&a.1));
    idx.truncate(k);
    idx
}
