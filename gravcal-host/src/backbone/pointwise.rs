//! Channel-last 1×1 (pointwise) convolution with its epilogue fused — bias, ReLU6 clamp,
//! residual add: a tract op the runtime puts in place of tract's lowering of 1×1 convolutions.
//!
//! Why: tract lowers each 1×1 convolution to a matrix product whose activation operand is
//! packed into panels first (`OptMatMulPack`, ~2-3 ms of a batch-1 Lite0 run here) and whose
//! kernels reach ~30 GMAC/s on average over Lite0's shapes (the small-k ones far less). Here
//! the activations are already `[pixels, K]` rows in channel-last layout, so the kernel reads
//! them in place: a tile of 12 pixels × 32 output channels (AVX-512F; 8 × 8 with AVX2 + FMA)
//! accumulates in registers over K, each activation broadcast once per tile and each weight
//! row loaded once per tile, then bias, clamp and residual are applied before the store.
//! Other CPUs run a plain loop.

use std::sync::Arc;

use tract_onnx::prelude::*;
use tract_onnx::tract_core::internal::*;

use super::conv_substitution::{
    Kernel, conv_operands, output_tensor, same_bits, same_clamp, substitute,
};

/// 1×1 convolution of `[…, K]` f32 rows to `[…, O]` rows; then, in this order, an optional
/// clamp and an optional residual (a second input of the output's shape) added.
#[derive(Debug, Clone)]
pub struct PointwiseNhwc {
    /// Weights, `weights[k · O + o]`.
    weights: Arc<[f32]>,
    bias: Arc<[f32]>,
    in_channels: usize,
    out_channels: usize,
    clamp: Option<(f32, f32)>,
    residual: bool,
}

impl PartialEq for PointwiseNhwc {
    fn eq(&self, other: &Self) -> bool {
        (self.in_channels, self.out_channels, self.residual)
            == (other.in_channels, other.out_channels, other.residual)
            && same_bits(&self.weights, &other.weights)
            && same_bits(&self.bias, &other.bias)
            && same_clamp(self.clamp, other.clamp)
    }
}
impl Eq for PointwiseNhwc {}

/// Pixels per AVX-512 tile: 12 × 2 accumulators, 2 weight registers, 1 broadcast.
const TILE_512: usize = 12;
/// Pixels per AVX2 tile: 8 accumulators.
const TILE_256: usize = 8;

/// What a kernel reads and writes for `pixels` rows.
struct Rows<'a> {
    x: &'a [f32],
    residual: Option<&'a [f32]>,
    out: &'a mut [f32],
    pixels: usize,
}

impl PointwiseNhwc {
    /// An op from weights `[K, O]` (row-major) and a bias per output channel; `None` when the
    /// lengths do not match.
    pub fn new(weights: Vec<f32>, bias: Vec<f32>, in_channels: usize) -> Option<Self> {
        let out_channels = bias.len();
        (in_channels > 0 && out_channels > 0 && weights.len() == in_channels * out_channels).then(
            || PointwiseNhwc {
                weights: weights.into(),
                bias: bias.into(),
                in_channels,
                out_channels,
                clamp: None,
                residual: false,
            },
        )
    }

    /// The same op with `clamp(lo, hi)` applied to its output; `None` once a residual is
    /// fused (the clamp would then come after the add, which this op does not do).
    pub fn with_clamp(mut self, lo: f32, hi: f32) -> Option<Self> {
        if self.residual {
            return None;
        }
        let (l, h) = self.clamp.unwrap_or((f32::NEG_INFINITY, f32::INFINITY));
        self.clamp = Some((l.max(lo), h.min(hi)));
        Some(self)
    }

    /// The same op adding a second input to its (clamped) output; `None` if it already does.
    pub fn with_residual(mut self) -> Option<Self> {
        if self.residual {
            return None;
        }
        self.residual = true;
        Some(self)
    }

    pub fn has_residual(&self) -> bool {
        self.residual
    }

    /// Runs on `pixels` rows: `x` `[pixels, K]`, `residual` and `out` `[pixels, O]`; errors
    /// when the lengths do not match.
    pub fn run(&self, x: &[f32], residual: Option<&[f32]>, out: &mut [f32]) -> TractResult<()> {
        self.run_with(x, residual, out, Kernel::best(|_| true))
    }

    fn run_with(
        &self,
        x: &[f32],
        residual: Option<&[f32]>,
        out: &mut [f32],
        kernel: Kernel,
    ) -> TractResult<()> {
        let (k, o) = (self.in_channels, self.out_channels);
        let pixels = x.len() / k;
        ensure!(x.len() == pixels * k, "pointwise input length");
        ensure!(out.len() == pixels * o, "pointwise output length");
        ensure!(
            residual.map(<[f32]>::len) == self.residual.then_some(pixels * o),
            "pointwise residual length"
        );
        // Pixels split over the run's tract executor (one thread unless the backbone was
        // loaded with more); each pixel's values do not depend on the split.
        let work = out.len() * k;
        tract_linalg::multithread::par_chunks_mut(out, o, work, |first, chunk| {
            let n = chunk.len() / o;
            let rows = Rows {
                x: &x[first * k..(first + n) * k],
                residual: residual.map(|r| &r[first * o..(first + n) * o]),
                out: chunk,
                pixels: n,
            };
            match kernel {
                // SAFETY (both): `run` checked the CPU features; the lengths are checked
                // above and the slices cut to the chunk.
                #[cfg(target_arch = "x86_64")]
                Kernel::Avx512 => unsafe { self.rows_avx512(rows) },
                #[cfg(target_arch = "x86_64")]
                Kernel::Avx2 => unsafe { self.rows_avx2(rows) },
                Kernel::Portable => self.rows_portable(rows),
            }
            Ok(())
        })
    }

    fn rows_portable(&self, rows: Rows) {
        let (k_n, o_n) = (self.in_channels, self.out_channels);
        let (lo, hi) = self.clamp.unwrap_or((f32::NEG_INFINITY, f32::INFINITY));
        for p in 0..rows.pixels {
            let out = &mut rows.out[p * o_n..][..o_n];
            out.copy_from_slice(&self.bias);
            for (k, &x) in rows.x[p * k_n..][..k_n].iter().enumerate() {
                for (o, w) in out.iter_mut().zip(&self.weights[k * o_n..][..o_n]) {
                    *o += x * w;
                }
            }
            for (i, o) in out.iter_mut().enumerate() {
                *o = o.max(lo).min(hi) + rows.residual.map_or(0.0, |r| r[p * o_n + i]);
            }
        }
    }

    /// Output channels in chunks of 32 (two registers; the last chunk masked), pixels in
    /// tiles of [`TILE_512`] then one at a time.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    unsafe fn rows_avx512(&self, rows: Rows) {
        use std::arch::x86_64::*;
        let (k_n, o_n) = (self.in_channels, self.out_channels);
        let (lo, hi) = self.clamp.unwrap_or((f32::NEG_INFINITY, f32::INFINITY));
        let (vlo, vhi) = (_mm512_set1_ps(lo), _mm512_set1_ps(hi));
        let (x, w, b) = (rows.x.as_ptr(), self.weights.as_ptr(), self.bias.as_ptr());
        let res = rows.residual.map(<[f32]>::as_ptr);
        let out = rows.out.as_mut_ptr();
        let mask = |n: usize| -> __mmask16 { if n >= 16 { 0xffff } else { (1u16 << n) - 1 } };
        // SAFETY: the masks keep every weight, bias, residual and output access inside its
        // row of `o_n` values; pixel and `k` indices stay below `pixels` and `k_n`.
        unsafe {
            let finish = |acc: __m512, m: __mmask16, at: usize| {
                let mut v = _mm512_min_ps(_mm512_max_ps(acc, vlo), vhi);
                if let Some(r) = res {
                    v = _mm512_add_ps(v, _mm512_maskz_loadu_ps(m, r.add(at)));
                }
                _mm512_mask_storeu_ps(out.add(at), m, v);
            };
            let mut c0 = 0;
            while c0 < o_n {
                let (m0, m1) = (mask(o_n - c0), mask((o_n - c0).saturating_sub(16)));
                let (b0, b1) = (
                    _mm512_maskz_loadu_ps(m0, b.add(c0)),
                    _mm512_maskz_loadu_ps(m1, b.add(c0 + 16)),
                );
                let mut p0 = 0;
                while p0 + TILE_512 <= rows.pixels {
                    let mut a0 = [b0; TILE_512];
                    let mut a1 = [b1; TILE_512];
                    let xr = x.add(p0 * k_n);
                    for k in 0..k_n {
                        let wr = w.add(k * o_n + c0);
                        let w0 = _mm512_maskz_loadu_ps(m0, wr);
                        let w1 = _mm512_maskz_loadu_ps(m1, wr.add(16));
                        for j in 0..TILE_512 {
                            let xv = _mm512_set1_ps(*xr.add(j * k_n + k));
                            a0[j] = _mm512_fmadd_ps(xv, w0, a0[j]);
                            a1[j] = _mm512_fmadd_ps(xv, w1, a1[j]);
                        }
                    }
                    for j in 0..TILE_512 {
                        let at = (p0 + j) * o_n + c0;
                        finish(a0[j], m0, at);
                        if m1 != 0 {
                            finish(a1[j], m1, at + 16);
                        }
                    }
                    p0 += TILE_512;
                }
                while p0 < rows.pixels {
                    let (mut a0, mut a1) = (b0, b1);
                    let xr = x.add(p0 * k_n);
                    for k in 0..k_n {
                        let wr = w.add(k * o_n + c0);
                        let xv = _mm512_set1_ps(*xr.add(k));
                        a0 = _mm512_fmadd_ps(xv, _mm512_maskz_loadu_ps(m0, wr), a0);
                        a1 = _mm512_fmadd_ps(xv, _mm512_maskz_loadu_ps(m1, wr.add(16)), a1);
                    }
                    let at = p0 * o_n + c0;
                    finish(a0, m0, at);
                    if m1 != 0 {
                        finish(a1, m1, at + 16);
                    }
                    p0 += 1;
                }
                c0 += 32;
            }
        }
    }

    /// Output channels in chunks of 8 (the rest one at a time), pixels in tiles of
    /// [`TILE_256`] then one at a time.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn rows_avx2(&self, rows: Rows) {
        use std::arch::x86_64::*;
        let (k_n, o_n) = (self.in_channels, self.out_channels);
        let (lo, hi) = self.clamp.unwrap_or((f32::NEG_INFINITY, f32::INFINITY));
        let (vlo, vhi) = (_mm256_set1_ps(lo), _mm256_set1_ps(hi));
        let (x, w, b) = (rows.x.as_ptr(), self.weights.as_ptr(), self.bias.as_ptr());
        let res = rows.residual.map(<[f32]>::as_ptr);
        let out = rows.out.as_mut_ptr();
        // SAFETY: `c0 + 8 <= o_n` (then `c < o_n`) keeps every weight, bias, residual and
        // output access inside its row; pixel and `k` indices stay below `pixels` and `k_n`.
        unsafe {
            let finish = |acc: __m256, at: usize| {
                let mut v = _mm256_min_ps(_mm256_max_ps(acc, vlo), vhi);
                if let Some(r) = res {
                    v = _mm256_add_ps(v, _mm256_loadu_ps(r.add(at)));
                }
                _mm256_storeu_ps(out.add(at), v);
            };
            let mut c0 = 0;
            while c0 + 8 <= o_n {
                let b0 = _mm256_loadu_ps(b.add(c0));
                let mut p0 = 0;
                while p0 + TILE_256 <= rows.pixels {
                    let mut a = [b0; TILE_256];
                    let xr = x.add(p0 * k_n);
                    for k in 0..k_n {
                        let wv = _mm256_loadu_ps(w.add(k * o_n + c0));
                        for (j, acc) in a.iter_mut().enumerate() {
                            *acc = _mm256_fmadd_ps(_mm256_set1_ps(*xr.add(j * k_n + k)), wv, *acc);
                        }
                    }
                    for (j, acc) in a.iter().enumerate() {
                        finish(*acc, (p0 + j) * o_n + c0);
                    }
                    p0 += TILE_256;
                }
                while p0 < rows.pixels {
                    let mut acc = b0;
                    let xr = x.add(p0 * k_n);
                    for k in 0..k_n {
                        let wv = _mm256_loadu_ps(w.add(k * o_n + c0));
                        acc = _mm256_fmadd_ps(_mm256_set1_ps(*xr.add(k)), wv, acc);
                    }
                    finish(acc, p0 * o_n + c0);
                    p0 += 1;
                }
                c0 += 8;
            }
            for c in c0..o_n {
                for p in 0..rows.pixels {
                    let mut acc = *b.add(c);
                    for k in 0..k_n {
                        acc = (*x.add(p * k_n + k)).mul_add(*w.add(k * o_n + c), acc);
                    }
                    let v = acc.max(lo).min(hi) + res.map_or(0.0, |r| *r.add(p * o_n + c));
                    *out.add(p * o_n + c) = v;
                }
            }
        }
    }
}

impl Op for PointwiseNhwc {
    fn name(&self) -> StaticName {
        "GravcalPointwiseNhwc".into()
    }

    fn info(&self) -> TractResult<Vec<String>> {
        Ok(vec![format!(
            "{} -> {} channels, clamp {:?}, residual {}",
            self.in_channels, self.out_channels, self.clamp, self.residual
        )])
    }

    fn validation(&self) -> Validation {
        Validation::Rounding
    }

    tract_onnx::tract_core::op_as_typed_op!();
}

impl EvalOp for PointwiseNhwc {
    fn eval(&self, _ctx: &EvalContext, inputs: TVec<TValue>) -> TractResult<TVec<TValue>> {
        let x = inputs[0].to_plain_array_view::<f32>()?;
        let x = x
            .as_slice()
            .ok_or_else(|| format_err!("pointwise input is not contiguous"))?;
        let residual = if self.residual {
            let r = inputs
                .get(1)
                .ok_or_else(|| format_err!("pointwise residual input missing"))?;
            Some(r.to_plain_array_view::<f32>()?)
        } else {
            None
        };
        let residual = match &residual {
            Some(r) => Some(
                r.as_slice()
                    .ok_or_else(|| format_err!("pointwise residual is not contiguous"))?,
            ),
            None => None,
        };
        let mut shape: TVec<usize> = inputs[0].shape().into();
        *shape
            .last_mut()
            .ok_or_else(|| format_err!("scalar input"))? = self.out_channels;
        // SAFETY: `run` writes every output value (or fails).
        unsafe { output_tensor(&shape, |out| self.run(x, residual, out)) }
    }

    tract_onnx::tract_core::op_out_of_plan!();
}

impl TypedOp for PointwiseNhwc {
    tract_onnx::tract_core::as_op!();

    fn output_facts(&self, inputs: &[&TypedFact]) -> TractResult<TVec<TypedFact>> {
        let shape = inputs[0]
            .shape
            .as_concrete()
            .ok_or_else(|| format_err!("pointwise input shape is not concrete"))?;
        ensure!(
            shape.last() == Some(&self.in_channels),
            "pointwise input {shape:?} does not end in {} channels",
            self.in_channels
        );
        let mut out: TVec<usize> = shape.into();
        *out.last_mut().unwrap_or(&mut 0) = self.out_channels;
        if self.residual {
            ensure!(
                inputs.len() == 2 && inputs[1].shape.as_concrete() == Some(&out[..]),
                "pointwise residual must have the output's shape {out:?}"
            );
        }
        Ok(tvec!(f32::fact(out)))
    }
}

/// The op for a group-1, stride-1, unpadded 1×1 convolution, if `node` is one
/// `conv_operands` accepts.
fn pointwise_of(model: &TypedModel, node: &TypedNode) -> TractResult<Option<PointwiseNhwc>> {
    let Some(conv) = conv_operands(model, node)? else {
        return Ok(None);
    };
    let (c, o) = (conv.spec.input_channels, conv.spec.output_channels);
    let (ih, iw) = conv.input_hw();
    if conv.group != 1
        || conv.spec.kernel_shape.iter().any(|&k| k != 1)
        || conv.strides() != (1, 1)
        || conv.padding() != [(0, 0, ih), (0, 0, iw)]
    {
        return Ok(None);
    }
    // [1][O][K], output-major; the op wants [K, O].
    let weights: Vec<f32> = (0..c)
        .flat_map(|ci| (0..o).map(move |oc| (ci, oc)))
        .map(|(ci, oc)| conv.kernel[oc * c + ci])
        .collect();
    Ok(PointwiseNhwc::new(weights, conv.bias, c))
}

/// Replaces every convolution `pointwise_of` accepts by `Move`, [`PointwiseNhwc`], `Move`.
/// Returns how many it replaced.
pub fn substitute_pointwise(model: &mut TypedModel) -> TractResult<usize> {
    substitute(model, true, pointwise_of)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backbone::conv_substitution::{max_abs_diff, test_values};

    #[test]
    fn matches_the_definition_for_every_kernel_here() {
        // Pixel counts below and past a tile, channel counts below, at and past a register,
        // with and without clamp and residual.
        for (i, &(pixels, k, o)) in [
            (1, 3, 5),
            (13, 16, 16),
            (25, 24, 40),
            (30, 7, 96),
            (49, 33, 17),
            (12, 8, 32),
        ]
        .iter()
        .enumerate()
        {
            let mut op = PointwiseNhwc::new(
                test_values(k * o, i as u32),
                test_values(o, 10 + i as u32),
                k,
            )
            .unwrap();
            if i % 2 == 0 {
                op = op
                    .with_clamp(0.0, 6.0)
                    .unwrap()
                    .with_clamp(-1.0, 0.4)
                    .unwrap();
                assert_eq!(op.clamp, Some((0.0, 0.4)));
            }
            if i % 3 != 1 {
                op = op.with_residual().unwrap();
                assert!(op.clone().with_residual().is_none());
                assert!(op.clone().with_clamp(0.0, 6.0).is_none());
            }
            let x = test_values(pixels * k, 20 + i as u32);
            let r = test_values(pixels * o, 30 + i as u32);
            let residual = op.residual.then_some(&r[..]);
            let (lo, hi) = op.clamp.unwrap_or((f32::NEG_INFINITY, f32::INFINITY));
            let want: Vec<f32> = (0..pixels * o)
                .map(|idx| {
                    let (p, oc) = (idx / o, idx % o);
                    let acc = (0..k).fold(op.bias[oc] as f64, |a, ci| {
                        a + x[p * k + ci] as f64 * op.weights[ci * o + oc] as f64
                    });
                    (acc as f32).max(lo).min(hi) + residual.map_or(0.0, |r| r[idx])
                })
                .collect();
            let kernels = Kernel::all_here();
            for kernel in kernels {
                let mut got = vec![f32::NAN; pixels * o];
                op.run_with(&x, residual, &mut got, kernel).unwrap();
                let worst = max_abs_diff(&got, &want);
                assert!(
                    worst < 1e-5,
                    "case {i} {kernel:?}: worst difference {worst}"
                );
            }
        }
    }

    #[test]
    fn mismatched_lengths_are_refused() {
        assert!(PointwiseNhwc::new(vec![0.0; 11], vec![0.0; 4], 3).is_none());
        assert!(PointwiseNhwc::new(vec![0.0; 12], vec![0.0; 4], 0).is_none());
        assert!(PointwiseNhwc::new(vec![0.0; 12], vec![0.0; 4], 3).is_some());
    }
}
