//! Host side of the heads-blob format: `Vec`-returning writers, int8 calibration, and seeded
//! synthetic heads for tests and the firmware demo.
//!
//! The format and its parser live in `gravcal_nostd::blob`; the allocation-free writer there
//! (`gravcal_nostd::blob::writer`, feature `blob-writer`) does the encoding, this module only
//! owns the buffers. The trainer exports through [`HeadsWeights::to_int8_blob`].
//!
//! **Synthetic weights are not a model.** [`HeadsWeights::synthetic`] draws seeded random
//! weights with the paper's initialisations (FiLM γ ≈ 1, β ≈ 0; τ bias −3); it exists so the
//! int8 path, the parser and the firmware can be tested before trained heads exist.

use gravcal_nostd::blob::writer::{self, LayerF32, WriteError};
use gravcal_nostd::blob::{Dims, HeadsBlob, LAYERS, LayerId, Precision, QMAX};
use gravcal_nostd::geometry::UnitVec3;
use gravcal_nostd::heads::{self, Features, HeadsError, Scratch};
use gravcal_nostd::nalgebra::{Unit, Vector3};

/// SplitMix64: a tiny seeded generator (deterministic across platforms).
#[derive(Clone, Debug)]
pub struct SplitMix64(pub u64);

impl SplitMix64 {
    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `[-a, a]`.
    pub fn uniform(&mut self, a: f32) -> f32 {
        ((self.next_u64() >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0) * a
    }

    /// A random unit vector (rejection sampling in the cube).
    pub fn unit(&mut self) -> UnitVec3 {
        loop {
            let v = Vector3::new(self.uniform(1.0), self.uniform(1.0), self.uniform(1.0));
            let n = v.norm();
            if n > 0.1 && n <= 1.0 {
                return Unit::new_normalize(v);
            }
        }
    }
}

/// Tensor-name stem of each layer in `weights.safetensors`, in `LayerId` order.
pub const LAYER_NAMES: [&str; 6] = ["prior1", "prior2", "corr1", "corr2", "img1", "img2"];

/// Why a `weights.safetensors` file could not be read or written.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct WeightsFileError(pub String);

/// The f32 weights of the six layers, in `gravcal_nostd::blob::LAYERS` order.
#[derive(Clone, Debug, PartialEq)]
pub struct HeadsWeights {
    /// Dimensions.
    pub dims: Dims,
    /// Per layer, `N×K` row-major.
    pub weights: [Vec<f32>; 6],
    /// Per layer, `N`.
    pub bias: [Vec<f32>; 6],
}

/// Why calibration failed.
#[derive(Debug, thiserror::Error)]
pub enum BlobBuildError {
    /// The writer rejected the weights.
    #[error("blob writer: {0:?}")]
    Write(WriteError),
    /// A calibration sample failed to run through the f32 heads.
    #[error("calibration inference: {0}")]
    Heads(#[from] HeadsError),
    /// The f32 blob did not parse back (a bug).
    #[error("f32 blob did not parse: {0}")]
    Parse(#[from] gravcal_nostd::blob::BlobError),
}

impl From<WriteError> for BlobBuildError {
    fn from(e: WriteError) -> Self {
        BlobBuildError::Write(e)
    }
}

impl HeadsWeights {
    /// Seeded random weights, uniform `±sqrt(3/K)`, small biases, with the paper's
    /// initialisations: FiLM γ bias 1 and β bias 0 (on top of random weights, scaled by
    /// `film_weight_scale`, 0 for an exact identity FiLM) and the τ logit bias −3.
    pub fn synthetic(dims: Dims, seed: u64, film_weight_scale: f32) -> Self {
        let mut rng = SplitMix64(seed);
        let mut weights: [Vec<f32>; 6] = Default::default();
        let mut bias: [Vec<f32>; 6] = Default::default();
        for (i, &id) in LAYERS.iter().enumerate() {
            let (k, n) = dims.shape(id);
            let a = (3.0 / k as f32).sqrt();
            weights[i] = (0..n * k).map(|_| rng.uniform(a)).collect();
            bias[i] = (0..n).map(|_| rng.uniform(0.1)).collect();
        }
        let c = dims.features;
        weights[1].iter_mut().for_each(|w| *w *= film_weight_scale);
        for (j, b) in bias[1].iter_mut().enumerate() {
            *b = if j < c { 1.0 } else { 0.0 };
        }
        bias[3][2] = -3.0;
        HeadsWeights {
            dims,
            weights,
            bias,
        }
    }

    fn layers(&self) -> [LayerF32<'_>; 6] {
        std::array::from_fn(|i| LayerF32 {
            weights: &self.weights[i],
            bias: &self.bias[i],
        })
    }

    /// The f32 blob.
    pub fn to_f32_blob(&self) -> Result<Vec<u8>, BlobBuildError> {
        let mut out = vec![0u8; self.dims.blob_len(Precision::F32)];
        writer::write_f32(&self.dims, &self.layers(), &mut out)?;
        Ok(out)
    }

    /// Per-layer activation scales `max|x| / 127` over `(prior, features)` samples, from the
    /// f32 heads (the inputs each layer sees, FiLM included).
    pub fn calibrate(&self, samples: &[(UnitVec3, Vec<f32>)]) -> Result<[f32; 6], BlobBuildError> {
        let bytes = self.to_f32_blob()?;
        let blob = HeadsBlob::parse(&bytes)?;
        let mut scratch = Box::new(Scratch::<
            { gravcal_nostd::blob::MAX_FEATURES },
            { gravcal_nostd::blob::MAX_HIDDEN },
        >::new());
        let mut maxabs = [0.0f32; 6];
        for (g, f) in samples {
            heads::infer_observed(&blob, g, Features::F32(f), &mut scratch, &mut |id, x| {
                let m = &mut maxabs[id as usize];
                *m = x.iter().fold(*m, |m, v| m.max(v.abs()));
            })?;
        }
        Ok(maxabs.map(|m| if m > 0.0 { m / QMAX as f32 } else { 1.0 }))
    }

    /// The int8 blob with the given activation scales (see [`Self::calibrate`]).
    pub fn to_int8_blob(&self, input_scales: &[f32; 6]) -> Result<Vec<u8>, BlobBuildError> {
        let mut out = vec![0u8; self.dims.blob_len(Precision::Int8)];
        writer::write_int8(&self.dims, &self.layers(), input_scales, &mut out)?;
        Ok(out)
    }
}

impl HeadsWeights {
    /// `weights.safetensors` bytes: F32 `<layer>.weight` `[N, K]` (row-major, `y = W x + b`)
    /// and `<layer>.bias` `[N]` for each layer of [`LAYER_NAMES`].
    pub fn to_safetensors(&self) -> Result<Vec<u8>, WeightsFileError> {
        let err = |e: safetensors::SafeTensorError| WeightsFileError(e.to_string());
        let le = |v: &[f32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
        let bytes: Vec<(String, Vec<u8>, Vec<usize>)> = LAYERS
            .iter()
            .enumerate()
            .flat_map(|(i, &id)| {
                let (k, n) = self.dims.shape(id);
                [
                    (
                        format!("{}.weight", LAYER_NAMES[i]),
                        le(&self.weights[i]),
                        vec![n, k],
                    ),
                    (
                        format!("{}.bias", LAYER_NAMES[i]),
                        le(&self.bias[i]),
                        vec![n],
                    ),
                ]
            })
            .collect();
        let views = bytes
            .iter()
            .map(|(name, b, shape)| {
                safetensors::tensor::TensorView::new(safetensors::Dtype::F32, shape.clone(), b)
                    .map(|v| (name.clone(), v))
                    .map_err(err)
            })
            .collect::<Result<Vec<_>, _>>()?;
        let meta = std::collections::HashMap::from([(
            "layout".to_string(),
            "gravcal heads, LayerId order; weight [N, K] row-major, y = W x + b; reads raw features"
                .to_string(),
        )]);
        safetensors::serialize(views, Some(meta)).map_err(err)
    }

    /// Reads [`HeadsWeights::to_safetensors`] bytes: every tensor present, F32, finite, with
    /// shapes that fit one [`Dims`].
    pub fn from_safetensors(bytes: &[u8]) -> Result<Self, WeightsFileError> {
        let bad = |m: String| WeightsFileError(m);
        let st = safetensors::SafeTensors::deserialize(bytes).map_err(|e| bad(e.to_string()))?;
        let get = |name: &str| -> Result<(Vec<usize>, Vec<f32>), WeightsFileError> {
            let t = st
                .tensor(name)
                .map_err(|e| bad(format!("tensor `{name}`: {e}")))?;
            if t.dtype() != safetensors::Dtype::F32 {
                return Err(bad(format!("tensor `{name}` is not f32")));
            }
            let v = crate::backbone::finetuned_tail::f32_from_le(t.data());
            if !v.iter().all(|x| x.is_finite()) {
                return Err(bad(format!("tensor `{name}` has non-finite values")));
            }
            Ok((t.shape().to_vec(), v))
        };
        let mut weights: [Vec<f32>; 6] = Default::default();
        let mut bias: [Vec<f32>; 6] = Default::default();
        let mut shapes = [(0usize, 0usize); 6];
        for i in 0..6 {
            let (ws, wv) = get(&format!("{}.weight", LAYER_NAMES[i]))?;
            let (bs, bv) = get(&format!("{}.bias", LAYER_NAMES[i]))?;
            let (&[n, k], &[nb]) = (ws.as_slice(), bs.as_slice()) else {
                return Err(bad(format!("layer {}: bad rank", LAYER_NAMES[i])));
            };
            if nb != n {
                return Err(bad(format!(
                    "layer {}: {nb} biases for {n} rows",
                    LAYER_NAMES[i]
                )));
            }
            shapes[i] = (k, n);
            weights[i] = wv;
            bias[i] = bv;
        }
        let dims = Dims {
            features: shapes[LayerId::Corr1 as usize].0,
            prior_hidden: shapes[LayerId::Prior1 as usize].1,
            corr_hidden: shapes[LayerId::Corr1 as usize].1,
            img_hidden: shapes[LayerId::Img1 as usize].1,
        };
        for (i, &id) in LAYERS.iter().enumerate() {
            if dims.shape(id) != shapes[i] {
                return Err(bad(format!(
                    "layer {}: shape {:?} does not fit dims {dims:?}",
                    LAYER_NAMES[i], shapes[i]
                )));
            }
        }
        Ok(HeadsWeights {
            dims,
            weights,
            bias,
        })
    }
}

/// Seeded synthetic features shaped like a ReLU6 backbone's pooled output (non-negative, about
/// 40% zeros, up to 4.8). Labelled synthetic: not from any image.
pub fn synthetic_features(rng: &mut SplitMix64, c: usize) -> Vec<f32> {
    (0..c)
        .map(|_| ((rng.uniform(1.0) + 0.6).max(0.0) * 3.0).min(6.0))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use gravcal_nostd::fusion;
    use gravcal_nostd::geometry::angle_deg;

    #[test]
    fn synthetic_blobs_parse_and_int8_tracks_f32() {
        let dims = Dims {
            features: 256,
            prior_hidden: 16,
            corr_hidden: 32,
            img_hidden: 32,
        };
        let w = HeadsWeights::synthetic(dims, 9, 0.1);
        let mut rng = SplitMix64(10);
        let samples: Vec<_> = (0..32)
            .map(|_| (rng.unit(), synthetic_features(&mut rng, 256)))
            .collect();
        let scales = w.calibrate(&samples).unwrap();
        let fb = w.to_f32_blob().unwrap();
        let qb = w.to_int8_blob(&scales).unwrap();
        let (bf, bq) = (
            HeadsBlob::parse(&fb).unwrap(),
            HeadsBlob::parse(&qb).unwrap(),
        );
        let mut s = Box::new(Scratch::<256, 32>::new());
        for (g, f) in samples.iter().take(8) {
            let a = fusion::estimate(&bf, g, Features::F32(f), &mut s).unwrap();
            let b = fusion::estimate(&bq, g, Features::F32(f), &mut s).unwrap();
            assert!(angle_deg(&a.g_cam, &b.g_cam) < 8.0);
            // τ bias −3 with small weights keeps the gate low at initialisation.
            assert!(a.tau < 0.5);
        }
    }
}
