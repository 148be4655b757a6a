//! The stem convolution (few input channels, NCHW in, channel-last out, clamp fused): a tract
//! op the runtime puts in place of tract's lowering of the network's first convolution.
//!
//! Why: tract lowers EfficientNet-Lite0's stem (3×3, stride 2, 3 → 32 channels on the
//! 224×224 input) to an explicit `Pad`, a lazy im2col feeding a matrix product with k = 27
//! (~8 GMAC/s here), a separate ReLU6 pass and a move of the 32-channel output to channel-last
//! for the depthwise convolution that follows: ~1.8-3.5 ms of a ~20 ms run. This op pads the
//! small input once into a scratch buffer, then computes 8 output points × 16 (AVX-512F) or
//! 8 (AVX2 + FMA) output channels per step with the weights broadcast per tap, clamps, and
//! writes channel-last, so the move cancels against the next op's. Other CPUs run a plain
//! loop. It takes any group-1 f32 convolution with at most [`MAX_INPUT_CHANNELS`] input
//! channels and constant weights (in Lite0: the stem only).

use std::sync::Arc;

use tract_onnx::prelude::*;
use tract_onnx::tract_core::internal::*;

use super::conv_substitution::{
    Kernel, conv_operands, output_tensor, same_bits, same_clamp, substitute,
};

/// Convolutions with more input channels than this are left to tract's matrix products.
pub const MAX_INPUT_CHANNELS: usize = 4;

/// Output points computed together: eight accumulators give the FMA units independent chains.
const POINTS: usize = 8;

/// Shapes, strides and padding of one stem convolution.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct StemGeometry {
    pub in_channels: usize,
    pub out_channels: usize,
    pub kernel: (usize, usize),
    pub stride: (usize, usize),
    /// Zero padding before and after, rows then columns.
    pub pad_before: (usize, usize),
    pub pad_after: (usize, usize),
    pub input: (usize, usize),
    pub output: (usize, usize),
}

impl StemGeometry {
    fn padded(&self) -> (usize, usize) {
        (
            self.input.0 + self.pad_before.0 + self.pad_after.0,
            self.input.1 + self.pad_before.1 + self.pad_after.1,
        )
    }

    fn taps(&self) -> usize {
        self.in_channels * self.kernel.0 * self.kernel.1
    }

    /// Every output point's window lies inside the padded input.
    fn is_consistent(&self) -> bool {
        let (hp, wp) = self.padded();
        let fits = |o: usize, s: usize, k: usize, n: usize| {
            o > 0 && s > 0 && k > 0 && (o - 1) * s + k <= n
        };
        self.in_channels > 0
            && self.out_channels > 0
            && fits(self.output.0, self.stride.0, self.kernel.0, hp)
            && fits(self.output.1, self.stride.1, self.kernel.1, wp)
    }
}

/// Group-1 convolution of `[N, C, H, W]` (or `[C, H, W]`) f32 data with few channels, written
/// `[N, OH, OW, O]` (or `[OH, OW, O]`), optionally clamped to `[lo, hi]`.
#[derive(Debug, Clone)]
pub struct StemConv {
    /// Weights, tap-major: `weights[((ci · kh + ky) · kw + kx) · O + o]`.
    weights: Arc<[f32]>,
    bias: Arc<[f32]>,
    geometry: StemGeometry,
    clamp: Option<(f32, f32)>,
}

impl PartialEq for StemConv {
    fn eq(&self, other: &Self) -> bool {
        self.geometry == other.geometry
            && same_bits(&self.weights, &other.weights)
            && same_bits(&self.bias, &other.bias)
            && same_clamp(self.clamp, other.clamp)
    }
}
impl Eq for StemConv {}

/// What a kernel needs for one image: the zero-padded input, weights and bias.
struct Image<'a> {
    padded: &'a [f32],
    weights: &'a [f32],
    bias: &'a [f32],
    /// Offset in `padded` of each tap relative to an output point's window origin.
    offsets: &'a [usize],
    g: &'a StemGeometry,
    lo: f32,
    hi: f32,
}

impl StemConv {
    /// An op from tap-major weights (`[C·kh·kw, O]`) and a bias per output channel; `None`
    /// when the lengths or the geometry do not fit.
    pub fn new(weights: Vec<f32>, bias: Vec<f32>, geometry: StemGeometry) -> Option<Self> {
        (geometry.is_consistent()
            && weights.len() == geometry.taps() * geometry.out_channels
            && bias.len() == geometry.out_channels)
            .then(|| StemConv {
                weights: weights.into(),
                bias: bias.into(),
                geometry,
                clamp: None,
            })
    }

    /// The same op with `clamp(lo, hi)` applied to its output.
    pub fn with_clamp(mut self, lo: f32, hi: f32) -> Self {
        let (l, h) = self.clamp.unwrap_or((f32::NEG_INFINITY, f32::INFINITY));
        self.clamp = Some((l.max(lo), h.min(hi)));
        self
    }

    pub fn geometry(&self) -> StemGeometry {
        self.geometry
    }

    /// Runs on `batch` images, `input` `[batch, C, H, W]`, `output` `[batch, OH, OW, O]`;
    /// errors when the lengths do not match.
    pub fn run(&self, input: &[f32], output: &mut [f32], batch: usize) -> TractResult<()> {
        let o = self.geometry.out_channels;
        self.run_with(
            input,
            output,
            batch,
            Kernel::best(|lanes| o.is_multiple_of(lanes)),
        )
    }

    fn run_with(
        &self,
        input: &[f32],
        output: &mut [f32],
        batch: usize,
        kernel: Kernel,
    ) -> TractResult<()> {
        let g = &self.geometry;
        let (c, (ih, iw), (oh, ow)) = (g.in_channels, g.input, g.output);
        let (hp, wp) = g.padded();
        let (kh, kw) = g.kernel;
        ensure!(input.len() == batch * c * ih * iw, "stem input length");
        ensure!(
            output.len() == batch * oh * ow * g.out_channels,
            "stem output length"
        );
        let offsets: Vec<usize> = (0..c)
            .flat_map(|ci| (0..kh).flat_map(move |ky| (0..kw).map(move |kx| (ci, ky, kx))))
            .map(|(ci, ky, kx)| (ci * hp + ky) * wp + kx)
            .collect();
        let (lo, hi) = self.clamp.unwrap_or((f32::NEG_INFINITY, f32::INFINITY));
        let mut padded: Vec<f32> = Vec::with_capacity(c * hp * wp);
        let image_len = c * ih * iw;
        let out_len = oh * ow * g.out_channels;
        for n in 0..batch {
            let src = &input[n * image_len..(n + 1) * image_len];
            let rows = |ci: usize| src[ci * ih * iw..(ci + 1) * ih * iw].chunks_exact(iw);
            if n == 0 {
                // Written once each: the zero border around the first image's rows.
                for ci in 0..c {
                    padded.resize(padded.len() + g.pad_before.0 * wp, 0.0);
                    for row in rows(ci) {
                        padded.resize(padded.len() + g.pad_before.1, 0.0);
                        padded.extend_from_slice(row);
                        padded.resize(padded.len() + g.pad_after.1, 0.0);
                    }
                    padded.resize(padded.len() + g.pad_after.0 * wp, 0.0);
                }
            } else {
                // The border stays zero; only the rows change.
                for ci in 0..c {
                    for (y, row) in rows(ci).enumerate() {
                        let at = ((ci * hp + y + g.pad_before.0) * wp) + g.pad_before.1;
                        padded[at..at + iw].copy_from_slice(row);
                    }
                }
            }
            ensure!(padded.len() == c * hp * wp, "stem padded input length");
            let img = Image {
                padded: &padded,
                weights: &self.weights,
                bias: &self.bias,
                offsets: &offsets,
                g,
                lo,
                hi,
            };
            let out = &mut output[n * out_len..(n + 1) * out_len];
            // Output rows split over the run's tract executor (one thread unless the
            // backbone was loaded with more); each row's values do not depend on the split.
            let row_len = ow * g.out_channels;
            let work = out_len * offsets.len();
            tract_linalg::multithread::par_chunks_mut(out, row_len, work, |first, rows| {
                match kernel {
                    // SAFETY (both): `run` checked the CPU features and that the output
                    // channels are a multiple of the vector width; `is_consistent` keeps
                    // every window inside the padded input; `rows` holds whole output rows
                    // from row `first` on.
                    #[cfg(target_arch = "x86_64")]
                    Kernel::Avx512 => unsafe { image_avx512(&img, rows, first) },
                    #[cfg(target_arch = "x86_64")]
                    Kernel::Avx2 => unsafe { image_avx2(&img, rows, first) },
                    Kernel::Portable => image_portable(&img, rows, first),
                }
                Ok(())
            })?;
        }
        Ok(())
    }
}

/// Output rows `first..` of one image into `out` (whole rows).
fn image_portable(img: &Image, out: &mut [f32], first: usize) {
    let g = img.g;
    let (o_n, ow, (sh, sw)) = (g.out_channels, g.output.1, g.stride);
    let wp = g.padded().1;
    for (r, out_row) in out.chunks_exact_mut(ow * o_n).enumerate() {
        let oy = first + r;
        for ox in 0..ow {
            let base = oy * sh * wp + ox * sw;
            let out = &mut out_row[ox * o_n..][..o_n];
            out.copy_from_slice(img.bias);
            for (t, &off) in img.offsets.iter().enumerate() {
                let x = img.padded[base + off];
                let w = &img.weights[t * o_n..][..o_n];
                for (o, w) in out.iter_mut().zip(w) {
                    *o += x * w;
                }
            }
            for o in out.iter_mut() {
                *o = o.max(img.lo).min(img.hi);
            }
        }
    }
}

/// Defines a SIMD image kernel: `$lanes` output channels per register, [`POINTS`] output
/// points per step (then one at a time for the rest of the row).
macro_rules! simd_image_kernel {
    ($name:ident, $feature:literal, $lanes:literal, $vec:ty, $load:ident, $store:ident,
     $set1:ident, $fmadd:ident, $max:ident, $min:ident) => {
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = $feature)]
        unsafe fn $name(img: &Image, out: &mut [f32], first: usize) {
            use std::arch::x86_64::*;
            let g = img.g;
            let (o_n, ow, (sh, sw)) = (g.out_channels, g.output.1, g.stride);
            let rows = out.len() / (ow * o_n);
            let wp = g.padded().1;
            let (x, w, b, o) = (
                img.padded.as_ptr(),
                img.weights.as_ptr(),
                img.bias.as_ptr(),
                out.as_mut_ptr(),
            );
            let (lo, hi) = ($set1(img.lo), $set1(img.hi));
            // SAFETY: every window lies inside the padded input (`is_consistent`), every
            // output point has `o_n` values, and `o_n` is a multiple of the lane count.
            unsafe {
                for r in 0..rows {
                    let row = (first + r) * sh * wp;
                    for cb in (0..o_n).step_by($lanes) {
                        let mut ox = 0;
                        while ox + POINTS <= ow {
                            let mut acc: [$vec; POINTS] = [$load(b.add(cb)); POINTS];
                            for (t, &off) in img.offsets.iter().enumerate() {
                                let wv = $load(w.add(t * o_n + cb));
                                let p = x.add(row + ox * sw + off);
                                for (j, a) in acc.iter_mut().enumerate() {
                                    *a = $fmadd($set1(*p.add(j * sw)), wv, *a);
                                }
                            }
                            for (j, a) in acc.iter().enumerate() {
                                let dst = o.add((r * ow + ox + j) * o_n + cb);
                                $store(dst, $min($max(*a, lo), hi));
                            }
                            ox += POINTS;
                        }
                        while ox < ow {
                            let mut a: $vec = $load(b.add(cb));
                            for (t, &off) in img.offsets.iter().enumerate() {
                                let wv = $load(w.add(t * o_n + cb));
                                a = $fmadd($set1(*x.add(row + ox * sw + off)), wv, a);
                            }
                            $store(o.add((r * ow + ox) * o_n + cb), $min($max(a, lo), hi));
                            ox += 1;
                        }
                    }
                }
            }
        }
    };
}

simd_image_kernel!(
    image_avx512,
    "avx512f",
    16,
    __m512,
    _mm512_loadu_ps,
    _mm512_storeu_ps,
    _mm512_set1_ps,
    _mm512_fmadd_ps,
    _mm512_max_ps,
    _mm512_min_ps
);
simd_image_kernel!(
    image_avx2,
    "avx2,fma",
    8,
    __m256,
    _mm256_loadu_ps,
    _mm256_storeu_ps,
    _mm256_set1_ps,
    _mm256_fmadd_ps,
    _mm256_max_ps,
    _mm256_min_ps
);

impl Op for StemConv {
    fn name(&self) -> StaticName {
        "GravcalStemConv".into()
    }

    fn info(&self) -> TractResult<Vec<String>> {
        let g = &self.geometry;
        Ok(vec![format!(
            "{} -> {} channels, kernel {:?} stride {:?} pad {:?}/{:?} in {:?} out {:?} clamp {:?}",
            g.in_channels,
            g.out_channels,
            g.kernel,
            g.stride,
            g.pad_before,
            g.pad_after,
            g.input,
            g.output,
            self.clamp
        )])
    }

    fn validation(&self) -> Validation {
        Validation::Rounding
    }

    tract_onnx::tract_core::op_as_typed_op!();
}

impl EvalOp for StemConv {
    fn eval(&self, _ctx: &EvalContext, inputs: TVec<TValue>) -> TractResult<TVec<TValue>> {
        let input = inputs[0].to_plain_array_view::<f32>()?;
        let input = input
            .as_slice()
            .ok_or_else(|| format_err!("stem input is not contiguous"))?;
        let shape = inputs[0].shape();
        let batch = if shape.len() == 4 { shape[0] } else { 1 };
        let out_shape = self.output_shape(shape)?;
        // SAFETY: `run` writes every output value (or fails).
        unsafe { output_tensor(&out_shape, |out| self.run(input, out, batch)) }
    }

    tract_onnx::tract_core::op_out_of_plan!();
}

impl StemConv {
    /// `[N, OH, OW, O]` (or `[OH, OW, O]`) for an input `[N, C, H, W]` (or `[C, H, W]`).
    fn output_shape(&self, input: &[usize]) -> TractResult<TVec<usize>> {
        let g = &self.geometry;
        let r = input.len();
        ensure!(
            (r == 3 || r == 4) && input[r - 3..] == [g.in_channels, g.input.0, g.input.1],
            "stem input {input:?} does not match {g:?}"
        );
        let mut out: TVec<usize> = input[..r - 3].into();
        out.extend([g.output.0, g.output.1, g.out_channels]);
        Ok(out)
    }
}

impl TypedOp for StemConv {
    tract_onnx::tract_core::as_op!();

    fn output_facts(&self, inputs: &[&TypedFact]) -> TractResult<TVec<TypedFact>> {
        let shape = inputs[0]
            .shape
            .as_concrete()
            .ok_or_else(|| format_err!("stem input shape is not concrete"))?;
        Ok(tvec!(f32::fact(self.output_shape(shape)?)))
    }
}

/// The op for a group-1 convolution with at most [`MAX_INPUT_CHANNELS`] input channels and
/// a kernel larger than 1×1, if `node` is one `conv_operands` accepts.
fn stem_of(model: &TypedModel, node: &TypedNode) -> TractResult<Option<StemConv>> {
    let Some(conv) = conv_operands(model, node)? else {
        return Ok(None);
    };
    let (c, o) = (conv.spec.input_channels, conv.spec.output_channels);
    let (kh, kw) = (conv.spec.kernel_shape[0], conv.spec.kernel_shape[1]);
    if conv.group != 1 || c > MAX_INPUT_CHANNELS || kh * kw == 1 {
        return Ok(None);
    }
    let taps = c * kh * kw;
    // [1][O][C·kh·kw], output-major; the op wants tap-major.
    let weights: Vec<f32> = (0..taps)
        .flat_map(|t| (0..o).map(move |oc| (t, oc)))
        .map(|(t, oc)| conv.kernel[oc * taps + t])
        .collect();
    let [(pt, pb, oh), (pl, pr, ow)] = conv.padding();
    let geometry = StemGeometry {
        in_channels: c,
        out_channels: o,
        kernel: (kh, kw),
        stride: conv.strides(),
        pad_before: (pt, pl),
        pad_after: (pb, pr),
        input: conv.input_hw(),
        output: (oh, ow),
    };
    Ok(StemConv::new(weights, conv.bias, geometry))
}

/// Replaces every convolution `stem_of` accepts by [`StemConv`] (NCHW in, channel-last out)
/// and a `Move` back to channels-first. Returns how many it replaced.
pub fn substitute_stems(model: &mut TypedModel) -> TractResult<usize> {
    substitute(model, false, stem_of)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backbone::conv_substitution::{check_kernels, test_values};

    /// Direct definition on the unpadded input, in f64.
    fn reference(op: &StemConv, input: &[f32], batch: usize) -> Vec<f32> {
        let g = op.geometry;
        let (c, o_n) = (g.in_channels, g.out_channels);
        let mut out = vec![0.0; batch * g.output.0 * g.output.1 * o_n];
        for n in 0..batch {
            for oy in 0..g.output.0 {
                for ox in 0..g.output.1 {
                    for o in 0..o_n {
                        let mut acc = op.bias[o] as f64;
                        for ci in 0..c {
                            for ky in 0..g.kernel.0 {
                                for kx in 0..g.kernel.1 {
                                    let iy =
                                        (oy * g.stride.0 + ky) as isize - g.pad_before.0 as isize;
                                    let ix =
                                        (ox * g.stride.1 + kx) as isize - g.pad_before.1 as isize;
                                    if iy < 0
                                        || ix < 0
                                        || iy >= g.input.0 as isize
                                        || ix >= g.input.1 as isize
                                    {
                                        continue;
                                    }
                                    let x = input[((n * c + ci) * g.input.0 + iy as usize)
                                        * g.input.1
                                        + ix as usize];
                                    let t = (ci * g.kernel.0 + ky) * g.kernel.1 + kx;
                                    acc += x as f64 * op.weights[t * o_n + o] as f64;
                                }
                            }
                        }
                        let (lo, hi) = op.clamp.unwrap_or((f32::NEG_INFINITY, f32::INFINITY));
                        out[((n * g.output.0 + oy) * g.output.1 + ox) * o_n + o] =
                            (acc as f32).max(lo).min(hi);
                    }
                }
            }
        }
        out
    }

    #[test]
    fn matches_the_definition_for_every_kernel_here() {
        // (in, out, kernel, stride, pad before, pad after, input): the Lite0 stem's shape at
        // a small size (TF "same": the extra row/column after), odd sizes and channel counts
        // below one register and with a row shorter than eight points.
        for (i, &(c, o, k, s, pb, pa, hw)) in [
            (3, 32, 3, 2, (0, 0), (1, 1), (16, 16)),
            (3, 32, 3, 2, (1, 1), (1, 1), (13, 21)),
            (1, 16, 5, 1, (2, 2), (2, 2), (9, 7)),
            (4, 8, 3, 1, (0, 1), (1, 0), (5, 6)),
            (2, 5, 3, 2, (1, 1), (1, 1), (8, 8)),
        ]
        .iter()
        .enumerate()
        {
            let out = |n: usize, a: usize, b: usize| (n + a + b - k) / s + 1;
            let g = StemGeometry {
                in_channels: c,
                out_channels: o,
                kernel: (k, k),
                stride: (s, s),
                pad_before: pb,
                pad_after: pa,
                input: hw,
                output: (out(hw.0, pb.0, pa.0), out(hw.1, pb.1, pa.1)),
            };
            let mut op = StemConv::new(
                test_values(c * k * k * o, i as u32),
                test_values(o, 50 + i as u32),
                g,
            )
            .unwrap();
            if i % 2 == 0 {
                op = op.with_clamp(0.0, 6.0).with_clamp(f32::NEG_INFINITY, 0.3);
                assert_eq!(op.clamp, Some((0.0, 0.3)));
            }
            let batch = 2;
            let input = test_values(batch * c * hw.0 * hw.1, 90 + i as u32);
            let want = reference(&op, &input, batch);
            let kernels: Vec<Kernel> = Kernel::all_here()
                .into_iter()
                .filter(|k| o.is_multiple_of(k.lanes()))
                .collect();
            eprintln!("case {i}: kernels {kernels:?}");
            check_kernels(&kernels, &want, i, |kernel, got| {
                op.run_with(&input, got, batch, kernel).unwrap()
            });
        }
    }

    #[test]
    fn inconsistent_geometry_or_lengths_are_refused() {
        let g = StemGeometry {
            in_channels: 3,
            out_channels: 8,
            kernel: (3, 3),
            stride: (2, 2),
            pad_before: (0, 0),
            pad_after: (1, 1),
            input: (8, 8),
            output: (4, 4),
        };
        assert!(StemConv::new(vec![0.0; 27 * 8], vec![0.0; 8], g).is_some());
        assert!(StemConv::new(vec![0.0; 27 * 8 - 1], vec![0.0; 8], g).is_none());
        assert!(StemConv::new(vec![0.0; 27 * 8], vec![0.0; 7], g).is_none());
        let too_big = StemGeometry {
            output: (5, 4),
            ..g
        };
        assert!(StemConv::new(vec![0.0; 27 * 8], vec![0.0; 8], too_big).is_none());
    }
}
