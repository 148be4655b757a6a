//! Seeded synthetic heads for the unit tests (std is available under `cfg(test)`).
extern crate std;
use crate::blob::writer::{self, LayerF32};
use crate::blob::{Dims, LAYERS, LayerId, Precision, QMAX};
use crate::geometry::UnitVec3;
use crate::heads::{self, Features, Scratch};
use nalgebra::{Unit, Vector3};
use std::vec::Vec;

/// SplitMix64: tiny, seeded, good enough for test weights.
pub struct Rng(pub u64);
impl Rng {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [-a, a].
    pub fn uniform(&mut self, a: f32) -> f32 {
        ((self.next_u64() >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0) * a
    }
    pub fn unit(&mut self) -> UnitVec3 {
        loop {
            let v = Vector3::new(self.uniform(1.0), self.uniform(1.0), self.uniform(1.0));
            if v.norm() > 0.1 {
                return Unit::new_normalize(v);
            }
        }
    }
}

pub struct Model {
    pub dims: Dims,
    pub w: [Vec<f32>; 6],
    pub b: [Vec<f32>; 6],
}

impl Model {
    /// Uniform ±sqrt(3/K) weights (unit-variance activations), small biases.
    pub fn random(dims: Dims, seed: u64) -> Self {
        let mut rng = Rng(seed);
        let mut w: [Vec<f32>; 6] = Default::default();
        let mut b: [Vec<f32>; 6] = Default::default();
        for (i, &id) in LAYERS.iter().enumerate() {
            let (k, n) = dims.shape(id);
            let a = libm::sqrtf(3.0 / k as f32);
            w[i] = (0..n * k).map(|_| rng.uniform(a)).collect();
            b[i] = (0..n).map(|_| rng.uniform(0.1)).collect();
        }
        // FiLM starts near identity: γ ≈ 1, β ≈ 0 (paper 4.2).
        let c = dims.features;
        for (j, v) in b[1].iter_mut().enumerate() {
            *v += if j < c { 1.0 } else { 0.0 };
        }
        Model { dims, w, b }
    }

    /// The paper's initialisation of the FiLM generator's output layer: γ = 1, β = 0 exactly.
    pub fn with_identity_film(mut self) -> Self {
        let c = self.dims.features;
        self.w[1].iter_mut().for_each(|v| *v = 0.0);
        for (j, v) in self.b[1].iter_mut().enumerate() {
            *v = if j < c { 1.0 } else { 0.0 };
        }
        self
    }

    pub fn layers(&self) -> [LayerF32<'_>; 6] {
        core::array::from_fn(|i| LayerF32 {
            weights: &self.w[i],
            bias: &self.b[i],
        })
    }

    pub fn f32_blob(&self) -> Vec<u8> {
        let mut out = std::vec![0u8; self.dims.blob_len(Precision::F32)];
        writer::write_f32(&self.dims, &self.layers(), &mut out).unwrap();
        out
    }

    /// int8 blob with activation scales max|x|/127 over `calib` (prior, features) pairs.
    pub fn int8_blob(&self, calib: &[(UnitVec3, Vec<f32>)]) -> Vec<u8> {
        let f32_blob = self.f32_blob();
        let blob = crate::blob::HeadsBlob::parse(&f32_blob).unwrap();
        let mut maxabs = [0.0f32; 6];
        let mut scratch = std::boxed::Box::new(Scratch::<512, 128>::new());
        for (g, f) in calib {
            heads::infer_observed(&blob, g, Features::F32(f), &mut scratch, &mut |id, x| {
                let m = &mut maxabs[id as usize];
                *m = x.iter().fold(*m, |m, v| m.max(v.abs()));
            })
            .unwrap();
        }
        let scales: [f32; 6] = core::array::from_fn(|i| {
            if maxabs[i] > 0.0 {
                maxabs[i] / QMAX as f32
            } else {
                1.0
            }
        });
        let mut out = std::vec![0u8; self.dims.blob_len(Precision::Int8)];
        writer::write_int8(&self.dims, &self.layers(), &scales, &mut out).unwrap();
        out
    }
}

/// Features like a ReLU6 backbone's pooled output: non-negative, a few large.
pub fn features(rng: &mut Rng, c: usize) -> Vec<f32> {
    (0..c)
        .map(|_| (rng.uniform(1.0) + 0.6).max(0.0) * 3.0)
        .collect()
}

pub fn small_dims() -> Dims {
    Dims {
        features: 96,
        prior_hidden: 16,
        corr_hidden: 32,
        img_hidden: 24,
    }
}

#[allow(dead_code)]
pub fn layer_index(id: LayerId) -> usize {
    id as usize
}
