//! The paper's heads (sections 4.2-4.5), evaluated in f32 or int8 from a [`HeadsBlob`].
//!
//! - **PriorMLP** `3 → H_p → ReLU → 2C`, giving γ (rows `0..C`) and β (rows `C..2C`);
//!   FiLM: `f̃ = γ ⊙ f + β`.
//! - **Correction head** `C → H_c → ReLU → 3` on `f̃`: `δx, δy = 45° · tanh(h1, h2)` (returned in
//!   radians), `τ = sigmoid(h3)`.
//! - **Image head** `C → H_i → ReLU → 3` on the *raw* features `f`, normalized to `g_img`.
//!
//! The dimensions come from the blob. The buffers are a caller-owned [`Scratch`] whose sizes are
//! compile-time maxima (`C ≥` features, `H ≥` every hidden width): no allocation, and the
//! firmware decides how much RAM to give. γ and β are never stored: each channel's pair is
//! computed and applied on the fly, so the FiLM needs `C` floats, not `3C`.
//!
//! # int8 path
//! Each layer quantizes its input with its per-tensor scale `s_x`
//! (`x_q = clamp(round_half_away(x / s_x), −127, 127)`, computed as `x · (1/s_x)`), takes the
//! `i32` dot product with the int8 weights (cannot overflow: see [`crate::blob`]), and rescales
//! `acc · (s_w[o] · s_x) + b[o]` in f32. ReLU, FiLM, tanh, sigmoid and the normalization are f32.
//! Every step is plain IEEE-754 single arithmetic in a fixed order (Rust does not contract to
//! FMA or reorder sums) and the transcendentals come from `libm`'s portable code, so the host and
//! a Cortex-M4F compute the same bits.
//!
//! # What the outputs guarantee
//! [`infer`] returns `Ok` only with finite `δx, δy ∈ [−45°, 45°]`, `τ ∈ [0, 1]` and a unit,
//! finite `g_img`; otherwise a typed [`HeadsError`].

use crate::blob::{HeadsBlob, Layer, LayerData, LayerId, QMAX, f32_at, f32s};
use crate::geometry::{UnitVec3, try_normalize};
use core::fmt;

/// The paper's `δ_max`: 45° in radians.
pub const DELTA_MAX_RAD: f32 = core::f32::consts::FRAC_PI_4;

/// Caller-owned working memory: `C` must be at least the blob's feature dimension, `H` at least
/// each of its hidden widths. `size_of` is `5·C + 5·H` bytes (plus padding).
pub struct Scratch<const C: usize, const H: usize> {
    film: [f32; C],
    q: [i8; C],
    hidden: [f32; H],
    q_hidden: [i8; H],
}

impl<const C: usize, const H: usize> Scratch<C, H> {
    /// Zeroed scratch (a `const fn`, so it can initialize a `static`).
    pub const fn new() -> Self {
        Scratch {
            film: [0.0; C],
            q: [0; C],
            hidden: [0.0; H],
            q_hidden: [0; H],
        }
    }
}

impl<const C: usize, const H: usize> Default for Scratch<C, H> {
    fn default() -> Self {
        Self::new()
    }
}

/// The backbone feature vector `f ∈ R^C`.
#[derive(Clone, Copy, Debug)]
pub enum Features<'f> {
    /// Float features.
    F32(&'f [f32]),
    /// Quantized features: `f[i] = values[i] · scale`. With an int8 blob whose image-head input
    /// scale is bit-identical to `scale`, they feed the image head without requantization.
    Int8 {
        /// Quantized values, `|v| ≤ 127` expected (−128 is accepted and read as −128).
        values: &'f [i8],
        /// Per-tensor scale, finite and `> 0`.
        scale: f32,
    },
}

impl Features<'_> {
    fn len(&self) -> usize {
        match self {
            Features::F32(f) => f.len(),
            Features::Int8 { values, .. } => values.len(),
        }
    }
}

/// What the heads produce, before fusion.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HeadsOutput {
    /// Pitch offset `δx = 45° · tanh(h1)`, radians.
    pub delta_x_rad: f32,
    /// Yaw offset `δy = 45° · tanh(h2)`, radians.
    pub delta_y_rad: f32,
    /// Gate `τ = sigmoid(h3)` in `[0, 1]`: 0 trusts the corrected prior, 1 the image.
    pub tau: f32,
    /// Image-only gravity direction, same frame as the prior.
    pub g_img: UnitVec3,
    /// Raw correction-head outputs `h1, h2, h3` (before tanh / sigmoid), for diagnostics and
    /// bit-exact parity checks.
    pub corr_logits: [f32; 3],
    /// Raw image-head output before normalization.
    pub img_raw: [f32; 3],
}

/// Why an inference failed. None of these can come from a validated blob alone: they are about
/// the inputs, the scratch, or activations that overflowed f32.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum HeadsError {
    /// `features.len()` is not the blob's `C`.
    FeatureLen {
        /// The blob's `C`.
        expected: usize,
        /// Length given.
        actual: usize,
    },
    /// The [`Scratch`] is smaller than the blob's dimensions.
    ScratchTooSmall {
        /// `C` the blob needs.
        features: usize,
        /// Largest hidden width the blob needs.
        hidden: usize,
    },
    /// A feature, the feature scale or the prior is NaN or infinite (or the scale `≤ 0`).
    NonFiniteInput,
    /// An activation became NaN or infinite (f32 overflow) at the output of this layer.
    NonFiniteActivation(LayerId),
    /// The image head's output has no direction (zero vector).
    DegenerateImageDirection,
}

impl fmt::Display for HeadsError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            HeadsError::FeatureLen { expected, actual } => {
                write!(
                    f,
                    "feature vector has {actual} values, the heads expect {expected}"
                )
            }
            HeadsError::ScratchTooSmall { features, hidden } => write!(
                f,
                "scratch too small: needs C >= {features} and H >= {hidden}"
            ),
            HeadsError::NonFiniteInput => write!(f, "non-finite feature, scale or prior"),
            HeadsError::NonFiniteActivation(l) => write!(f, "non-finite activation after {l:?}"),
            HeadsError::DegenerateImageDirection => write!(f, "image head output is zero"),
        }
    }
}

impl core::error::Error for HeadsError {}

/// `x_q = clamp(round_half_away(x · inv_scale), −127, 127)`; NaN maps to 0.
#[inline(always)]
pub fn quantize(x: f32, inv_scale: f32) -> i8 {
    let v = (x * inv_scale).clamp(-(QMAX as f32), QMAX as f32);
    // `as` truncates toward zero (and saturates; NaN → 0), so adding ±0.5 rounds half away.
    (v + 0.5f32.copysign(v)) as i8
}

fn quantize_into(x: &[f32], scale: f32, out: &mut [i8]) {
    let inv = 1.0 / scale;
    for (q, &v) in out.iter_mut().zip(x) {
        *q = quantize(v, inv);
    }
}

/// `Σ w[k] · x[k]` over one f32 row, summed in index order.
#[inline(always)]
fn dot_f32(row: &[u8], x: &[f32]) -> f32 {
    f32s(row).zip(x).fold(0.0, |acc, (w, &x)| acc + w * x)
}

/// `Σ w_q[k] · x_q[k]` over one int8 row. Cannot overflow for a validated blob.
#[inline(always)]
pub fn dot_i8(row: &[u8], xq: &[i8]) -> i32 {
    row.iter()
        .zip(xq)
        .fold(0i32, |acc, (&w, &x)| acc + (w as i8 as i32) * (x as i32))
}

/// Quantizes `x` into `q` if the layer is int8 (a no-op for f32 layers).
fn prepare(layer: &Layer<'_>, x: &[f32], q: &mut [i8]) {
    if let LayerData::Int8 { input_scale, .. } = layer.data {
        quantize_into(&x[..layer.inputs], input_scale, &mut q[..layer.inputs]);
    }
}

/// Output `o` of `layer` (pre-activation), reading `x` (f32 layer) or `xq` (int8 layer, already
/// [`prepare`]d).
#[inline(always)]
fn row_value(layer: &Layer<'_>, o: usize, x: &[f32], xq: &[i8]) -> f32 {
    let k = layer.inputs;
    match layer.data {
        LayerData::F32 { weights, bias } => {
            dot_f32(&weights[4 * o * k..4 * (o + 1) * k], &x[..k]) + f32_at(bias, o)
        }
        LayerData::Int8 {
            input_scale,
            weight_scales,
            bias,
            weights,
        } => {
            let acc = dot_i8(&weights[o * k..(o + 1) * k], &xq[..k]);
            acc as f32 * (f32_at(weight_scales, o) * input_scale) + f32_at(bias, o)
        }
    }
}

/// Four int8 rows against one quantized input: each input byte is loaded once for four
/// multiply-accumulates. Integer sums are exact, so this equals four [`dot_i8`] calls bit for
/// bit; on a Cortex-M4 the whole inference drops from 6.56 to 3.74 instructions per MAC (2.30
/// with the `arm-dsp` kernel below, 2.02 with `dsp::dot4_pairs`, which `rows4_i8` uses when the
/// feature is on).
#[cfg(not(all(feature = "arm-dsp", target_arch = "arm")))]
#[inline(always)]
pub fn dot4_i8(rows: [&[u8]; 4], xq: &[i8]) -> [i32; 4] {
    let n = xq.len();
    let (r0, r1, r2, r3) = (&rows[0][..n], &rows[1][..n], &rows[2][..n], &rows[3][..n]);
    let mut a = [0i32; 4];
    // Zipped iterators: pointer increments, no index, so the five pointers, four accumulators
    // and the loop end fit in the M4's registers without spilling.
    for ((((&x, &w0), &w1), &w2), &w3) in xq.iter().zip(r0).zip(r1).zip(r2).zip(r3) {
        let x = x as i32;
        a[0] += (w0 as i8 as i32) * x;
        a[1] += (w1 as i8 as i32) * x;
        a[2] += (w2 as i8 as i32) * x;
        a[3] += (w3 as i8 as i32) * x;
    }
    a
}

/// Four int8 rows against one quantized input, with the ARMv7E-M DSP instructions (feature
/// `arm-dsp`): per four inputs one word load of the input and of each row, `SXTB16` to split
/// bytes 0/2 and 1/3 into signed halfword pairs, and two `SMLAD` (two 16×16 multiply-adds
/// each). Integer sums are exact, so this equals the portable kernel bit for bit.
#[cfg(all(feature = "arm-dsp", target_arch = "arm"))]
#[inline(always)]
pub fn dot4_i8(rows: [&[u8]; 4], xq: &[i8]) -> [i32; 4] {
    use crate::dsp::{smlad, sxtb16_pair};
    let n = xq.len();
    let (r0, r1, r2, r3) = (&rows[0][..n], &rows[1][..n], &rows[2][..n], &rows[3][..n]);
    let m = n / 4 * 4;
    let word = |b: &[u8]| u32::from_le_bytes([b[0], b[1], b[2], b[3]]);
    let (mut a0, mut a1, mut a2, mut a3) = (0i32, 0i32, 0i32, 0i32);
    for ((((x, w0), w1), w2), w3) in xq[..m]
        .chunks_exact(4)
        .zip(r0[..m].chunks_exact(4))
        .zip(r1[..m].chunks_exact(4))
        .zip(r2[..m].chunks_exact(4))
        .zip(r3[..m].chunks_exact(4))
    {
        let (xe, xo) = sxtb16_pair(u32::from_le_bytes([
            x[0] as u8, x[1] as u8, x[2] as u8, x[3] as u8,
        ]));
        let (e, o) = sxtb16_pair(word(w0));
        a0 = smlad(o, xo, smlad(e, xe, a0));
        let (e, o) = sxtb16_pair(word(w1));
        a1 = smlad(o, xo, smlad(e, xe, a1));
        let (e, o) = sxtb16_pair(word(w2));
        a2 = smlad(o, xo, smlad(e, xe, a2));
        let (e, o) = sxtb16_pair(word(w3));
        a3 = smlad(o, xo, smlad(e, xe, a3));
    }
    let mut a = [a0, a1, a2, a3];
    for k in m..n {
        let x = xq[k] as i32;
        a[0] += (r0[k] as i8 as i32) * x;
        a[1] += (r1[k] as i8 as i32) * x;
        a[2] += (r2[k] as i8 as i32) * x;
        a[3] += (r3[k] as i8 as i32) * x;
    }
    a
}

/// Outputs `idx` of an int8 layer (pre-activation), four rows per pass over the input.
#[inline(always)]
fn rows4_i8(layer: &Layer<'_>, idx: [usize; 4], xq: &[i8]) -> [f32; 4] {
    let LayerData::Int8 {
        input_scale,
        weight_scales,
        bias,
        weights,
    } = layer.data
    else {
        return idx.map(|o| row_value(layer, o, &[], xq));
    };
    let k = layer.inputs;
    let portable = || dot4_i8(idx.map(|o| &weights[o * k..(o + 1) * k]), &xq[..k]);
    // With `arm-dsp` the hand-scheduled loop takes the usual row pairs (o, o + 1), (p, p + 1).
    #[cfg(all(feature = "arm-dsp", target_arch = "arm"))]
    let acc = if idx[1] == idx[0] + 1 && idx[3] == idx[2] + 1 {
        crate::dsp::dot4_pairs(weights, k, idx[0], idx[2], &xq[..k])
    } else {
        None
    }
    .unwrap_or_else(portable);
    #[cfg(not(all(feature = "arm-dsp", target_arch = "arm")))]
    let acc = portable();
    core::array::from_fn(|j| {
        let o = idx[j];
        acc[j] as f32 * (f32_at(weight_scales, o) * input_scale) + f32_at(bias, o)
    })
}

/// Evaluates a whole layer on prepared inputs into `out[..N]`, optionally with ReLU; checks
/// that every output is finite.
fn dense(
    layer: &Layer<'_>,
    x: &[f32],
    xq: &[i8],
    out: &mut [f32],
    relu: bool,
) -> Result<(), HeadsError> {
    let n = layer.outputs;
    let out = &mut out[..n];
    let blocked = if matches!(layer.data, LayerData::Int8 { .. }) {
        n / 4 * 4
    } else {
        0
    };
    for o in (0..blocked).step_by(4) {
        let v = rows4_i8(layer, [o, o + 1, o + 2, o + 3], xq);
        out[o..o + 4].copy_from_slice(&v);
    }
    for (o, y) in out.iter_mut().enumerate().skip(blocked) {
        *y = row_value(layer, o, x, xq);
    }
    let mut finite = true;
    for y in out.iter_mut() {
        finite &= y.is_finite();
        if relu {
            *y = y.max(0.0);
        }
    }
    if finite {
        Ok(())
    } else {
        Err(HeadsError::NonFiniteActivation(layer.id))
    }
}

/// `1 / (1 + e^−x)`, in `[0, 1]` for every finite `x`.
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + libm::expf(-x))
}

/// Runs the three heads on `features` and the prior `g_prior` (both in the camera frame).
pub fn infer<const C: usize, const H: usize>(
    blob: &HeadsBlob<'_>,
    g_prior: &UnitVec3,
    features: Features<'_>,
    scratch: &mut Scratch<C, H>,
) -> Result<HeadsOutput, HeadsError> {
    infer_observed(blob, g_prior, features, scratch, &mut |_, _| {})
}

/// [`infer`], calling `observe(layer, input)` with the f32 input of each layer before it runs
/// (`Corr1` sees `f̃`, `Img1` sees `f`): the hook for calibrating int8 activation scales.
pub fn infer_observed<const C: usize, const H: usize>(
    blob: &HeadsBlob<'_>,
    g_prior: &UnitVec3,
    features: Features<'_>,
    scratch: &mut Scratch<C, H>,
    observe: &mut dyn FnMut(LayerId, &[f32]),
) -> Result<HeadsOutput, HeadsError> {
    let dims = blob.dims();
    let c = dims.features;
    let hmax = dims.prior_hidden.max(dims.corr_hidden).max(dims.img_hidden);
    if features.len() != c {
        return Err(HeadsError::FeatureLen {
            expected: c,
            actual: features.len(),
        });
    }
    if c > C || hmax > H {
        return Err(HeadsError::ScratchTooSmall {
            features: c,
            hidden: hmax,
        });
    }
    if !g_prior.iter().all(|v| v.is_finite()) {
        return Err(HeadsError::NonFiniteInput);
    }
    let Scratch {
        film,
        q,
        hidden,
        q_hidden,
    } = scratch;
    let film = &mut film[..c];

    // f as f32 into `film` (the FiLM later rewrites it in place into f̃).
    let mut direct_q = false;
    match features {
        Features::F32(f) => {
            if !f.iter().all(|v| v.is_finite()) {
                return Err(HeadsError::NonFiniteInput);
            }
            film.copy_from_slice(f);
        }
        Features::Int8 { values, scale } => {
            if !(scale.is_finite() && scale > 0.0) {
                return Err(HeadsError::NonFiniteInput);
            }
            for (d, &v) in film.iter_mut().zip(values) {
                *d = v as f32 * scale;
            }
            if let LayerData::Int8 { input_scale, .. } = blob.layer(LayerId::Img1).data
                && input_scale.to_bits() == scale.to_bits()
            {
                q[..c].copy_from_slice(values);
                direct_q = true;
            }
        }
    }

    // Image head on the raw features.
    let img1 = blob.layer(LayerId::Img1);
    observe(LayerId::Img1, film);
    if !direct_q {
        prepare(img1, film, q);
    }
    dense(img1, film, q, hidden, true)?;
    let img2 = blob.layer(LayerId::Img2);
    observe(LayerId::Img2, &hidden[..img2.inputs]);
    prepare(img2, hidden, q_hidden);
    let mut img_raw = [0.0f32; 3];
    dense(img2, hidden, q_hidden, &mut img_raw, false)?;

    // PriorMLP hidden layer on the prior.
    let g = [g_prior.x, g_prior.y, g_prior.z];
    let prior1 = blob.layer(LayerId::Prior1);
    observe(LayerId::Prior1, &g);
    let mut gq = [0i8; 3];
    prepare(prior1, &g, &mut gq);
    dense(prior1, &g, &gq, hidden, true)?;

    // FiLM: γ_c and β_c are rows c and C + c of the PriorMLP's second layer.
    let prior2 = blob.layer(LayerId::Prior2);
    observe(LayerId::Prior2, &hidden[..prior2.inputs]);
    prepare(prior2, hidden, q_hidden);
    let mut finite = true;
    // int8: channels in pairs, γ and β rows of both in one pass over the hidden vector.
    let paired = if matches!(prior2.data, LayerData::Int8 { .. }) {
        c / 2 * 2
    } else {
        0
    };
    for ch in (0..paired).step_by(2) {
        let [g0, g1, b0, b1] = rows4_i8(prior2, [ch, ch + 1, c + ch, c + ch + 1], q_hidden);
        let v0 = g0 * film[ch] + b0;
        let v1 = g1 * film[ch + 1] + b1;
        finite &= v0.is_finite() && v1.is_finite();
        film[ch] = v0;
        film[ch + 1] = v1;
    }
    for (ch, fv) in film.iter_mut().enumerate().skip(paired) {
        let gamma = row_value(prior2, ch, hidden, q_hidden);
        let beta = row_value(prior2, c + ch, hidden, q_hidden);
        let v = gamma * *fv + beta;
        finite &= v.is_finite();
        *fv = v;
    }
    if !finite {
        return Err(HeadsError::NonFiniteActivation(LayerId::Prior2));
    }

    // Correction head on f̃.
    let corr1 = blob.layer(LayerId::Corr1);
    observe(LayerId::Corr1, film);
    prepare(corr1, film, q);
    dense(corr1, film, q, hidden, true)?;
    let corr2 = blob.layer(LayerId::Corr2);
    observe(LayerId::Corr2, &hidden[..corr2.inputs]);
    prepare(corr2, hidden, q_hidden);
    let mut h = [0.0f32; 3];
    dense(corr2, hidden, q_hidden, &mut h, false)?;

    let g_img = try_normalize(&img_raw.into()).ok_or(HeadsError::DegenerateImageDirection)?;
    Ok(HeadsOutput {
        delta_x_rad: DELTA_MAX_RAD * libm::tanhf(h[0]),
        delta_y_rad: DELTA_MAX_RAD * libm::tanhf(h[1]),
        tau: sigmoid(h[2]),
        g_img,
        corr_logits: h,
        img_raw,
    })
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use crate::blob::{Dims, HeadsBlob};
    use crate::fusion;
    use crate::geometry::angle_deg;
    use crate::test_support::{Model, Rng, features, small_dims};
    use std::vec::Vec;

    fn calib(seed: u64, n: usize, c: usize) -> Vec<(UnitVec3, Vec<f32>)> {
        let mut rng = Rng(seed);
        (0..n)
            .map(|_| (rng.unit(), features(&mut rng, c)))
            .collect()
    }

    #[test]
    fn identity_film_passes_features_through_exactly() {
        let m = Model::random(small_dims(), 11).with_identity_film();
        let data = calib(5, 4, 96);
        for bytes in [m.f32_blob(), m.int8_blob(&data)] {
            let blob = HeadsBlob::parse(&bytes).unwrap();
            let mut s = Scratch::<96, 32>::new();
            for (g, f) in &data {
                let mut film = Vec::new();
                infer_observed(&blob, g, Features::F32(f), &mut s, &mut |id, x| {
                    if id == LayerId::Corr1 {
                        film = x.to_vec();
                    }
                })
                .unwrap();
                assert_eq!(&film, f, "{:?}", blob.precision());
            }
        }
    }

    /// The paper's equations written out in f64 straight from the weight arrays, as an
    /// independent reference for the f32 path: FiLM rows 0..C are γ and C..2C β, the
    /// correction head reads f̃ and the image head raw f, δ = 45°·tanh, τ = sigmoid.
    #[test]
    fn f32_heads_match_an_f64_reference_of_the_paper() {
        let m = Model::random(small_dims(), 51);
        let d = m.dims;
        let lin = |i: usize, x: &[f64], relu: bool| -> Vec<f64> {
            let (k, n) = d.shape(crate::blob::LAYERS[i]);
            (0..n)
                .map(|o| {
                    let v = (0..k).map(|j| m.w[i][o * k + j] as f64 * x[j]).sum::<f64>()
                        + m.b[i][o] as f64;
                    if relu { v.max(0.0) } else { v }
                })
                .collect()
        };
        let bytes = m.f32_blob();
        let blob = HeadsBlob::parse(&bytes).unwrap();
        let mut s = Scratch::<96, 32>::new();
        for (g, f) in calib(52, 10, 96) {
            let f64s: Vec<f64> = f.iter().map(|&v| v as f64).collect();
            let hp = lin(0, &[g.x as f64, g.y as f64, g.z as f64], true);
            let gb = lin(1, &hp, false);
            let c = d.features;
            let film: Vec<f64> = (0..c).map(|i| gb[i] * f64s[i] + gb[c + i]).collect();
            let h = lin(3, &lin(2, &film, true), false);
            let img = lin(5, &lin(4, &f64s, true), false);
            let n = (img[0] * img[0] + img[1] * img[1] + img[2] * img[2]).sqrt();
            let out = infer(&blob, &g, Features::F32(&f), &mut s).unwrap();
            let close = |a: f32, b: f64| (a as f64 - b).abs() < 1e-4 * (1.0 + b.abs());
            assert!(close(
                out.delta_x_rad,
                core::f64::consts::FRAC_PI_4 * h[0].tanh()
            ));
            assert!(close(
                out.delta_y_rad,
                core::f64::consts::FRAC_PI_4 * h[1].tanh()
            ));
            assert!(close(out.tau, 1.0 / (1.0 + (-h[2]).exp())));
            for (a, b) in out.g_img.iter().zip(&img) {
                assert!(close(*a, b / n));
            }
        }
    }

    #[test]
    fn tau_bias_minus_three_gives_about_0_047() {
        let mut m = Model::random(small_dims(), 12);
        let h = m.dims.corr_hidden;
        m.w[3][2 * h..3 * h].iter_mut().for_each(|v| *v = 0.0);
        m.b[3][2] = -3.0;
        let data = calib(6, 3, 96);
        for bytes in [m.f32_blob(), m.int8_blob(&data)] {
            let blob = HeadsBlob::parse(&bytes).unwrap();
            let mut s = Scratch::<128, 64>::new();
            let out = infer(&blob, &data[0].0, Features::F32(&data[0].1), &mut s).unwrap();
            assert!((out.tau - 0.047_425_87).abs() < 1e-6, "{}", out.tau);
        }
    }

    /// The stated tolerance of the int8 path against f32, on seeded random weights with
    /// activation scales calibrated on other seeded samples: mean fused error < 1.5°, worst
    /// (over g_cam, g_img, g_corr) < 8°, |Δτ| < 0.05.
    // Measured (rustc 1.95, these seeds): C=96: mean 0.89°, worst 5.8°, |Δτ| 0.034;
    // C=320: mean 0.86°, worst 3.5°, |Δτ| 0.016. Random (untrained) weights are a harsh case:
    // nothing makes the 3-vector outputs well conditioned.
    const TOL_MEAN_DEG: f32 = 1.5;
    const TOL_WORST_DEG: f32 = 8.0;
    const TOL_TAU: f32 = 0.05;

    #[test]
    fn int8_agrees_with_f32_within_stated_tolerance() {
        for (dims, seed) in [
            (small_dims(), 21u64),
            (
                Dims {
                    features: 320,
                    prior_hidden: 32,
                    corr_hidden: 64,
                    img_hidden: 64,
                },
                22,
            ),
        ] {
            let m = Model::random(dims, seed);
            let fb = m.f32_blob();
            let qb = m.int8_blob(&calib(seed + 100, 64, dims.features));
            let (bf, bq) = (
                HeadsBlob::parse(&fb).unwrap(),
                HeadsBlob::parse(&qb).unwrap(),
            );
            let mut s = Scratch::<320, 64>::new();
            let (mut sum, mut worst, mut worst_tau) = (0.0f32, 0.0f32, 0.0f32);
            let test = calib(seed + 200, 100, dims.features);
            for (g, f) in &test {
                let a = fusion::estimate(&bf, g, Features::F32(f), &mut s).unwrap();
                let b = fusion::estimate(&bq, g, Features::F32(f), &mut s).unwrap();
                let e = angle_deg(&a.g_cam, &b.g_cam);
                sum += e;
                worst = worst.max(e);
                worst = worst.max(angle_deg(&a.g_img, &b.g_img));
                worst = worst.max(angle_deg(&a.g_corr, &b.g_corr));
                worst_tau = worst_tau.max((a.tau - b.tau).abs());
                assert!((b.g_cam.norm() - 1.0).abs() < 1e-6);
            }
            let mean = sum / test.len() as f32;
            std::println!(
                "{dims:?}: mean {mean:.3}°, worst {worst:.3}°, worst |Δτ| {worst_tau:.4}"
            );
            assert!(
                mean < TOL_MEAN_DEG && worst < TOL_WORST_DEG && worst_tau < TOL_TAU,
                "{dims:?}"
            );
        }
    }

    #[test]
    fn int8_features_with_matching_scale_skip_requantization() {
        let m = Model::random(small_dims(), 31);
        let data = calib(32, 8, 96);
        let qb = m.int8_blob(&data);
        let blob = HeadsBlob::parse(&qb).unwrap();
        let LayerData::Int8 { input_scale, .. } = blob.layer(LayerId::Img1).data else {
            panic!()
        };
        let f = &data[0].1;
        let fq: Vec<i8> = f.iter().map(|&v| quantize(v, 1.0 / input_scale)).collect();
        let deq: Vec<f32> = fq.iter().map(|&v| v as f32 * input_scale).collect();
        let mut s = Scratch::<96, 32>::new();
        let a = infer(
            &blob,
            &data[0].0,
            Features::Int8 {
                values: &fq,
                scale: input_scale,
            },
            &mut s,
        )
        .unwrap();
        let b = infer(&blob, &data[0].0, Features::F32(&deq), &mut s).unwrap();
        assert_eq!(a.img_raw, b.img_raw);
    }

    #[test]
    fn bad_inputs_give_typed_errors_and_outputs_stay_bounded() {
        let m = Model::random(small_dims(), 41);
        let fb = m.f32_blob();
        let blob = HeadsBlob::parse(&fb).unwrap();
        let g = Rng(1).unit();
        let mut s = Scratch::<96, 32>::new();
        let f = std::vec![0.5f32; 96];
        assert_eq!(
            infer(&blob, &g, Features::F32(&f[..95]), &mut s),
            Err(HeadsError::FeatureLen {
                expected: 96,
                actual: 95
            })
        );
        let mut small = Scratch::<64, 32>::new();
        assert!(matches!(
            infer(&blob, &g, Features::F32(&f), &mut small),
            Err(HeadsError::ScratchTooSmall { .. })
        ));
        let mut bad = f.clone();
        bad[3] = f32::NAN;
        assert_eq!(
            infer(&blob, &g, Features::F32(&bad), &mut s),
            Err(HeadsError::NonFiniteInput)
        );
        // Finite weights and features whose products overflow f32.
        let mut huge = Model::random(small_dims(), 42);
        huge.w[4].iter_mut().for_each(|v| *v = 1e30);
        let hb = huge.f32_blob();
        let hblob = HeadsBlob::parse(&hb).unwrap();
        let f_big = std::vec![1e10f32; 96];
        assert_eq!(
            infer(&hblob, &g, Features::F32(&f_big), &mut s),
            Err(HeadsError::NonFiniteActivation(LayerId::Img1))
        );
        // Huge but finite logits saturate: deltas stay within ±45°, τ within [0, 1].
        let big = std::vec![1e6f32; 96];
        if let Ok(o) = infer(&blob, &g, Features::F32(&big), &mut s) {
            assert!(o.delta_x_rad.abs() <= DELTA_MAX_RAD && o.delta_y_rad.abs() <= DELTA_MAX_RAD);
            assert!((0.0..=1.0).contains(&o.tau));
            assert!((o.g_img.norm() - 1.0).abs() < 1e-6);
        }
    }

    #[test]
    fn quantize_rounds_half_away_and_saturates() {
        assert_eq!(quantize(0.5, 1.0), 1);
        assert_eq!(quantize(-0.5, 1.0), -1);
        assert_eq!(quantize(0.49, 1.0), 0);
        assert_eq!(quantize(1e9, 1.0), 127);
        assert_eq!(quantize(-1e9, 1.0), -127);
        assert_eq!(quantize(f32::NAN, 1.0), 0);
    }
}
