//! Channel-last 1×1 (pointwise) convolution with its epilogue fused — bias, ReLU6 clamp,
//! residual add: a tract op the runtime puts in place of tract's lowering of 1×1 convolutions.
//!
//! Why: tract lowers each 1×1 convolution to a matrix product whose activation operand is
//! packed into panels first (`OptMatMulPack`, ~2-3 ms of a batch-1 Lite0 run here) and whose
//! kernels reach ~30 GMAC/s on average over Lite0's shapes (the small-k ones far less). Here
//! the activations are already `[pixels, K]` rows in channel-last layout, so the kernel reads
//! them in place; the weights are packed once, when the op is made, into panels of 16 output
//! channels (`[panel][K][16]`, one 64-byte line per input channel, zero past the last
//! channel), so that a tile reads one contiguous stream per panel. Strided weight rows had
//! aliased in the L1 cache: rows 4-5 KiB apart (O = 1152, 1280) fall into a handful of sets.
//! A tile of 12 pixels × 2 panels (AVX-512F; 6 × 2 half-panels with AVX2 + FMA) accumulates in
//! registers over K, each activation broadcast once per tile; a last odd panel gets a tile of
//! 24 pixels × 1 panel (AVX2: 12 × 1 half-panel), so a 16- or 40-channel output does not
//! compute a zero half. Bias, clamp and residual are applied before the store. Every output
//! is `bias` then one fused multiply-add per input channel in order, whatever the kernel,
//! tile or thread split (the portable loop multiplies and adds separately). Other CPUs run a
//! plain loop.

use std::sync::Arc;

use tract_onnx::prelude::*;
use tract_onnx::tract_core::internal::*;

use super::conv_substitution::{
    Kernel, conv_operands, output_tensor, same_bits, same_clamp, substitute,
};

/// Output channels per weight panel: one AVX-512 register, one cache line.
const PANEL: usize = 16;

/// One input channel's weights for the [`PANEL`] output channels of a panel.
#[derive(Debug, Clone, Copy)]
#[repr(C, align(64))]
struct Line([f32; PANEL]);

/// 1×1 convolution of `[…, K]` f32 rows to `[…, O]` rows; then, in this order, an optional
/// clamp and an optional residual (a second input of the output's shape) added.
#[derive(Debug, Clone)]
pub struct PointwiseNhwc {
    /// Weights in panels: `panels[p · K + k].0[j]` is input channel `k`'s weight for output
    /// channel `p · PANEL + j` (zero from `O` on).
    panels: Arc<[Line]>,
    /// Bias per output channel, zero-padded to whole panels.
    bias: Arc<[Line]>,
    in_channels: usize,
    out_channels: usize,
    clamp: Option<(f32, f32)>,
    residual: bool,
}

impl PartialEq for PointwiseNhwc {
    fn eq(&self, other: &Self) -> bool {
        let flat = |lines: &[Line]| lines.iter().flat_map(|l| l.0).collect::<Vec<_>>();
        (self.in_channels, self.out_channels, self.residual)
            == (other.in_channels, other.out_channels, other.residual)
            && same_bits(&flat(&self.panels), &flat(&other.panels))
            && same_bits(&flat(&self.bias), &flat(&other.bias))
            && same_clamp(self.clamp, other.clamp)
    }
}
impl Eq for PointwiseNhwc {}

/// Pixels per AVX-512 tile of two panels: 12 × 2 accumulators, 2 weight registers, 1 broadcast.
const TILE_512: usize = 12;
/// Pixels per AVX-512 tile of one panel: 24 accumulators.
const TILE_512_ONE: usize = 24;
/// Pixels per AVX2 tile of a whole panel (two registers): 12 accumulators of 16.
const TILE_256: usize = 6;
/// Pixels per AVX2 tile of a half panel: 12 accumulators.
const TILE_256_HALF: usize = 12;
/// Pixels per tile for what is left after the full tiles, before single pixels.
const TILE_REST: usize = 4;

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
        let (k_n, o_n) = (in_channels, bias.len());
        if k_n == 0 || o_n == 0 || weights.len() != k_n * o_n {
            return None;
        }
        let n_panels = o_n.div_ceil(PANEL);
        let line = |values: &dyn Fn(usize) -> f32, p: usize| {
            Line(std::array::from_fn(|j| {
                let o = p * PANEL + j;
                if o < o_n { values(o) } else { 0.0 }
            }))
        };
        let panels: Arc<[Line]> = (0..n_panels * k_n)
            .map(|i| line(&|o| weights[(i % k_n) * o_n + o], i / k_n))
            .collect();
        let bias: Arc<[Line]> = (0..n_panels).map(|p| line(&|o| bias[o], p)).collect();
        Some(PointwiseNhwc {
            panels,
            bias,
            in_channels,
            out_channels: o_n,
            clamp: None,
            residual: false,
        })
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
            let x = &rows.x[p * k_n..][..k_n];
            for (panel, (out, bias)) in out.chunks_mut(PANEL).zip(self.bias.iter()).enumerate() {
                out.copy_from_slice(&bias.0[..out.len()]);
                for (&x, w) in x.iter().zip(&self.panels[panel * k_n..]) {
                    for (o, w) in out.iter_mut().zip(&w.0) {
                        *o += x * w;
                    }
                }
            }
            for (i, o) in out.iter_mut().enumerate() {
                *o = o.max(lo).min(hi) + rows.residual.map_or(0.0, |r| r[p * o_n + i]);
            }
        }
    }

    /// Panels two at a time in tiles of [`TILE_512`] pixels, a last odd panel in tiles of
    /// [`TILE_512_ONE`]; the pixels left in tiles of [`TILE_REST`], then one at a time.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    unsafe fn rows_avx512(&self, mut rows: Rows) {
        let n_panels = self.out_channels.div_ceil(PANEL);
        let mut panel = 0;
        // SAFETY (all): the callee's contract — `panel + NP <= n_panels`, `rows` from `run_with`.
        unsafe {
            while panel + 2 <= n_panels {
                let p0 = self.tiles_avx512::<TILE_512, 2>(&mut rows, panel, 0);
                let p0 = self.tiles_avx512::<TILE_REST, 2>(&mut rows, panel, p0);
                self.tiles_avx512::<1, 2>(&mut rows, panel, p0);
                panel += 2;
            }
            if panel < n_panels {
                let p0 = self.tiles_avx512::<TILE_512_ONE, 1>(&mut rows, panel, 0);
                let p0 = self.tiles_avx512::<TILE_REST, 1>(&mut rows, panel, p0);
                self.tiles_avx512::<1, 1>(&mut rows, panel, p0);
            }
        }
    }

    /// Output channels of panels `panel..panel + NP` for pixels from `p0` on, in tiles of
    /// `T` pixels while a whole tile fits; returns the first pixel not done.
    ///
    /// # Safety
    /// AVX-512F is present; `panel + NP` panels exist; `rows` was checked by `run_with`.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    #[inline]
    unsafe fn tiles_avx512<const T: usize, const NP: usize>(
        &self,
        rows: &mut Rows,
        panel: usize,
        mut p0: usize,
    ) -> usize {
        use std::arch::x86_64::*;
        let (k_n, o_n) = (self.in_channels, self.out_channels);
        let (lo, hi) = self.clamp.unwrap_or((f32::NEG_INFINITY, f32::INFINITY));
        let (vlo, vhi) = (_mm512_set1_ps(lo), _mm512_set1_ps(hi));
        let x = rows.x.as_ptr();
        let res = rows.residual.map(<[f32]>::as_ptr);
        let out = rows.out.as_mut_ptr();
        // Output channels of each panel that exist, as a lane mask.
        let masks: [__mmask16; NP] = std::array::from_fn(|n| {
            let valid = (o_n - (panel + n) * PANEL).min(PANEL);
            (((1u32 << valid) - 1) & 0xffff) as __mmask16
        });
        // SAFETY: panel lines `(panel + n) · K + k` exist for `n < NP`, `k < K`; pixel indices
        // stay below `pixels` and `k` below `K`; the masks keep residual and output accesses
        // inside each pixel's row of `O` values.
        unsafe {
            let w: [*const f32; NP] =
                std::array::from_fn(|n| self.panels.as_ptr().add((panel + n) * k_n).cast());
            let bias: [__m512; NP] =
                std::array::from_fn(|n| _mm512_load_ps(self.bias[panel + n].0.as_ptr()));
            while p0 + T <= rows.pixels {
                let mut acc = [bias; T];
                let xr = x.add(p0 * k_n);
                for k in 0..k_n {
                    let wv: [__m512; NP] =
                        std::array::from_fn(|n| _mm512_load_ps(w[n].add(k * PANEL)));
                    for (j, acc) in acc.iter_mut().enumerate() {
                        let xv = _mm512_set1_ps(*xr.add(j * k_n + k));
                        for n in 0..NP {
                            acc[n] = _mm512_fmadd_ps(xv, wv[n], acc[n]);
                        }
                    }
                }
                for (j, acc) in acc.iter().enumerate() {
                    for n in 0..NP {
                        let at = (p0 + j) * o_n + (panel + n) * PANEL;
                        let mut v = _mm512_min_ps(_mm512_max_ps(acc[n], vlo), vhi);
                        if let Some(r) = res {
                            v = _mm512_add_ps(v, _mm512_maskz_loadu_ps(masks[n], r.add(at)));
                        }
                        _mm512_mask_storeu_ps(out.add(at), masks[n], v);
                    }
                }
                p0 += T;
            }
        }
        p0
    }

    /// Whole panels in tiles of [`TILE_256`] pixels, a last panel of at most 8 channels in
    /// tiles of [`TILE_256_HALF`]; the pixels left in tiles of [`TILE_REST`], then one at a
    /// time.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn rows_avx2(&self, mut rows: Rows) {
        let n_panels = self.out_channels.div_ceil(PANEL);
        // SAFETY (all): the callee's contract — `panel < n_panels`, `rows` from `run_with`.
        unsafe {
            for panel in 0..n_panels {
                if self.out_channels - panel * PANEL > PANEL / 2 {
                    let p0 = self.tiles_avx2::<TILE_256, 2>(&mut rows, panel, 0);
                    let p0 = self.tiles_avx2::<TILE_REST, 2>(&mut rows, panel, p0);
                    self.tiles_avx2::<1, 2>(&mut rows, panel, p0);
                } else {
                    let p0 = self.tiles_avx2::<TILE_256_HALF, 1>(&mut rows, panel, 0);
                    let p0 = self.tiles_avx2::<TILE_REST, 1>(&mut rows, panel, p0);
                    self.tiles_avx2::<1, 1>(&mut rows, panel, p0);
                }
            }
        }
    }

    /// The first `8 · H` output channels of panel `panel` for pixels from `p0` on, in tiles
    /// of `T` pixels while a whole tile fits; returns the first pixel not done.
    ///
    /// # Safety
    /// AVX2 and FMA are present; the panel exists and its channels past `8 · H` do not;
    /// `rows` was checked by `run_with`.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    unsafe fn tiles_avx2<const T: usize, const H: usize>(
        &self,
        rows: &mut Rows,
        panel: usize,
        mut p0: usize,
    ) -> usize {
        use std::arch::x86_64::*;
        let (k_n, o_n) = (self.in_channels, self.out_channels);
        let (lo, hi) = self.clamp.unwrap_or((f32::NEG_INFINITY, f32::INFINITY));
        let (vlo, vhi) = (_mm256_set1_ps(lo), _mm256_set1_ps(hi));
        let x = rows.x.as_ptr();
        let res = rows.residual.map(<[f32]>::as_ptr);
        let out = rows.out.as_mut_ptr();
        // Output channels of each half that exist, as a lane mask (all ones: -1).
        let masks: [__m256i; H] = std::array::from_fn(|h| {
            let valid = (o_n - panel * PANEL - h * 8).min(8) as i32;
            _mm256_cmpgt_epi32(
                _mm256_set1_epi32(valid),
                _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7),
            )
        });
        // SAFETY: panel lines `panel · K + k` exist for `k < K`; pixel indices stay below
        // `pixels` and `k` below `K`; the masks keep residual and output accesses inside
        // each pixel's row of `O` values.
        unsafe {
            let w: *const f32 = self.panels.as_ptr().add(panel * k_n).cast();
            let bias: [__m256; H] =
                std::array::from_fn(|h| _mm256_load_ps(self.bias[panel].0.as_ptr().add(h * 8)));
            while p0 + T <= rows.pixels {
                let mut acc = [bias; T];
                let xr = x.add(p0 * k_n);
                for k in 0..k_n {
                    let wv: [__m256; H] =
                        std::array::from_fn(|h| _mm256_load_ps(w.add(k * PANEL + h * 8)));
                    for (j, acc) in acc.iter_mut().enumerate() {
                        let xv = _mm256_set1_ps(*xr.add(j * k_n + k));
                        for h in 0..H {
                            acc[h] = _mm256_fmadd_ps(xv, wv[h], acc[h]);
                        }
                    }
                }
                for (j, acc) in acc.iter().enumerate() {
                    for h in 0..H {
                        let at = (p0 + j) * o_n + panel * PANEL + h * 8;
                        let mut v = _mm256_min_ps(_mm256_max_ps(acc[h], vlo), vhi);
                        if let Some(r) = res {
                            v = _mm256_add_ps(v, _mm256_maskload_ps(r.add(at), masks[h]));
                        }
                        _mm256_maskstore_ps(out.add(at), masks[h], v);
                    }
                }
                p0 += T;
            }
        }
        p0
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
            (53, 5, 24),
            (29, 12, 48),
            (17, 9, 8),
            (31, 20, 56),
        ]
        .iter()
        .enumerate()
        {
            let (weights, bias) = (test_values(k * o, i as u32), test_values(o, 10 + i as u32));
            let mut op = PointwiseNhwc::new(weights.clone(), bias.clone(), k).unwrap();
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
                    let acc = (0..k).fold(bias[oc] as f64, |a, ci| {
                        a + x[p * k + ci] as f64 * weights[ci * o + oc] as f64
                    });
                    (acc as f32).max(lo).min(hi) + residual.map_or(0.0, |r| r[idx])
                })
                .collect();
            let mut simd: Option<Vec<u32>> = None;
            for kernel in Kernel::all_here() {
                let mut got = vec![f32::NAN; pixels * o];
                op.run_with(&x, residual, &mut got, kernel).unwrap();
                let worst = max_abs_diff(&got, &want);
                assert!(
                    worst < 1e-5,
                    "case {i} {kernel:?}: worst difference {worst}"
                );
                // The SIMD kernels compute the same fused multiply-adds in the same order.
                if kernel != Kernel::Portable {
                    let bits: Vec<u32> = got.iter().map(|v| v.to_bits()).collect();
                    assert_eq!(simd.get_or_insert_with(|| bits.clone()), &bits, "case {i}");
                }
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
