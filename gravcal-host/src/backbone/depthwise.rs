//! Channel-last depthwise convolution with the ReLU6 clamp fused in: a tract op the runtime puts
//! in place of tract's own `DepthWiseConv` on x86-64.
//!
//! Why: in channel-last (NHWC) layout tract 0.23 has a vector kernel for the depthwise inner
//! loop on aarch64 and wasm only; on x86-64 it runs a generic loop compiled for the baseline
//! instruction set (SSE2, no FMA), ~6.5 GMAC/s here, a quarter of the backbone's time. This op
//! keeps accumulators in registers across the taps of four output points at once (64 channels
//! with AVX-512F, 16 with AVX2 + FMA; each tap's weights loaded once for the four) and picks the widest kernel the CPU has at run time, so the binary stays
//! portable (other CPUs run a plain loop). The clamp that follows every depthwise convolution of
//! EfficientNet-Lite (ReLU6) is applied before the store instead of in a separate pass.
//!
//! The rewrite ([`substitute_depthwise`], then [`super::epilogue_fusion::fuse_epilogues`]) works on the typed model: a
//! depthwise `Conv` (group = input channels = output channels, constant kernel and bias,
//! concrete shapes, f32) on NCHW data becomes `Move(C → last)`, [`DepthwiseNhwc`],
//! `Move(last → C)`; tract's declutter then cancels the moves against those of the
//! neighbouring channel-last convolutions. Results equal tract's op within float rounding
//! (FMA vs separate multiply and add): see the tests.

use std::sync::Arc;

use tract_onnx::prelude::*;
use tract_onnx::tract_core::internal::*;

use super::conv_substitution::{
    Kernel, conv_operands, output_tensor, same_bits, same_clamp, substitute,
};

/// Depthwise 2-D convolution of `[N, H, W, C]` f32 data, optionally clamped to `[lo, hi]`.
#[derive(Debug, Clone)]
pub struct DepthwiseNhwc {
    /// Taps, tap-major: `taps[(ky * kw + kx) * C + c]`.
    taps: Arc<[f32]>,
    /// One bias per channel.
    bias: Arc<[f32]>,
    geometry: Geometry,
    /// The activation applied before the store, if fused.
    clamp: Option<(f32, f32)>,
}

/// Shapes, strides and padding of one depthwise convolution.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Geometry {
    pub channels: usize,
    pub kernel: (usize, usize),
    pub stride: (usize, usize),
    /// Zero padding before the first row and column.
    pub pad_before: (usize, usize),
    pub input: (usize, usize),
    pub output: (usize, usize),
}

impl PartialEq for DepthwiseNhwc {
    fn eq(&self, other: &Self) -> bool {
        self.geometry == other.geometry
            && same_bits(&self.taps, &other.taps)
            && same_bits(&self.bias, &other.bias)
            && same_clamp(self.clamp, other.clamp)
    }
}
impl Eq for DepthwiseNhwc {}

impl DepthwiseNhwc {
    /// An op from tap-major taps (`[kh·kw, C]`) and a bias per channel; `None` when the
    /// lengths do not match the geometry.
    pub fn new(taps: Vec<f32>, bias: Vec<f32>, geometry: Geometry) -> Option<Self> {
        let c = geometry.channels;
        (c > 0 && taps.len() == geometry.kernel.0 * geometry.kernel.1 * c && bias.len() == c).then(
            || DepthwiseNhwc {
                taps: taps.into(),
                bias: bias.into(),
                geometry,
                clamp: None,
            },
        )
    }

    /// The same op with `clamp(lo, hi)` applied to its output.
    pub fn with_clamp(mut self, lo: f32, hi: f32) -> Self {
        let (lo, hi) = match self.clamp {
            Some((l, h)) => (l.max(lo), h.min(hi)),
            None => (lo, hi),
        };
        self.clamp = Some((lo, hi));
        self
    }

    pub fn geometry(&self) -> Geometry {
        self.geometry
    }

    /// Runs on `batch` images, `input` `[batch, H, W, C]`, `output` `[batch, OH, OW, C]`;
    /// errors when the lengths do not match.
    pub fn run(&self, input: &[f32], output: &mut [f32], batch: usize) -> TractResult<()> {
        self.run_with(input, output, batch, Kernel::best(|_| true))
    }

    fn run_with(
        &self,
        input: &[f32],
        output: &mut [f32],
        batch: usize,
        kernel: Kernel,
    ) -> TractResult<()> {
        let g = &self.geometry;
        let (ih, iw) = g.input;
        let (oh, ow) = g.output;
        let c = g.channels;
        ensure!(input.len() == batch * ih * iw * c, "depthwise input length");
        ensure!(
            output.len() == batch * oh * ow * c,
            "depthwise output length"
        );
        // Output rows split over the run's tract executor (one thread unless the backbone
        // was loaded with more); each row's values do not depend on the split.
        let work = output.len() * g.kernel.0 * g.kernel.1;
        tract_linalg::multithread::par_chunks_mut(output, ow * c, work, |first, chunk| {
            self.rows(input, first, chunk, kernel);
            Ok(())
        })
    }

    /// Output rows `first..` (counted over the batch) into `chunk`.
    fn rows(&self, input: &[f32], first: usize, chunk: &mut [f32], kernel: Kernel) {
        let g = &self.geometry;
        let (ih, iw) = g.input;
        let (oh, ow) = g.output;
        let (kh, kw) = g.kernel;
        let (sh, sw) = g.stride;
        let (ph, pw) = g.pad_before;
        let c = g.channels;
        let (lo, hi) = self.clamp.unwrap_or((f32::NEG_INFINITY, f32::INFINITY));
        // (input offset, tap offset) of every in-bounds tap, relative to the output point's
        // window origin; equal for every point of a run with the same column window.
        let mut list: Vec<(usize, usize)> = Vec::with_capacity(kh * kw);
        for (i, out_row) in chunk.chunks_exact_mut(ow * c).enumerate() {
            let (n, oy) = ((first + i) / oh, (first + i) % oh);
            let image = &input[n * ih * iw * c..(n + 1) * ih * iw * c];
            let (ky0, ky1) = valid_taps(oy, sh, ph, kh, ih);
            let mut ox = 0;
            while ox < ow {
                // The run of output columns sharing this column window.
                let (kx0, kx1) = valid_taps(ox, sw, pw, kw, iw);
                let mut end = ox + 1;
                while end < ow && valid_taps(end, sw, pw, kw, iw) == (kx0, kx1) {
                    end += 1;
                }
                list.clear();
                for ky in ky0..ky1 {
                    for kx in kx0..kx1 {
                        // Row oy·sh + ky − ph; the first column of the window,
                        // ox·sw + kx0 − pw, is the run's shift.
                        let row = oy * sh + ky - ph;
                        list.push(((row * iw + kx - kx0) * c, (ky * kw + kx) * c));
                    }
                }
                let run = Run {
                    image,
                    taps: &self.taps,
                    bias: &self.bias,
                    list: &list,
                    // `valid_taps` makes ox·sw + kx0 ≥ pw.
                    shift: (ox * sw + kx0 - pw) * c,
                    step: sw * c,
                    lo,
                    hi,
                };
                let out = &mut out_row[ox * c..end * c];
                match kernel {
                    // SAFETY (both): `run` checked the CPU features; every tap in `list` is
                    // in bounds for every point of the run, so `c` values are readable at
                    // each offset.
                    #[cfg(target_arch = "x86_64")]
                    Kernel::Avx512 => unsafe { run_avx512(&run, out, c) },
                    #[cfg(target_arch = "x86_64")]
                    Kernel::Avx2 => unsafe { run_avx2(&run, out, c) },
                    Kernel::Portable => run_portable(&run, out, c),
                }
                ox = end;
            }
        }
    }
}

/// A run of output points along a row that share their in-bounds taps.
struct Run<'a> {
    image: &'a [f32],
    taps: &'a [f32],
    bias: &'a [f32],
    list: &'a [(usize, usize)],
    /// Input offset of point `i`'s tap `(xo, _)`: `xo + shift + i·step`.
    shift: usize,
    step: usize,
    lo: f32,
    hi: f32,
}

/// Range of kernel offsets `k` with `0 <= o·stride + k − pad < n`.
fn valid_taps(o: usize, stride: usize, pad: usize, k: usize, n: usize) -> (usize, usize) {
    let start = o * stride;
    let lo = pad.saturating_sub(start);
    let hi = (n + pad).saturating_sub(start).min(k);
    (lo, hi.max(lo))
}

fn run_portable(run: &Run, out: &mut [f32], c: usize) {
    for (i, out) in out.chunks_exact_mut(c).enumerate() {
        let shift = run.shift + i * run.step;
        out.copy_from_slice(&run.bias[..c]);
        for &(xo, wo) in run.list {
            let x = &run.image[xo + shift..xo + shift + c];
            let w = &run.taps[wo..wo + c];
            for ((o, x), w) in out.iter_mut().zip(x).zip(w) {
                *o += x * w;
            }
        }
        for o in out.iter_mut() {
            *o = o.max(run.lo).min(run.hi);
        }
    }
}

/// Output points four at a time (then one at a time), each block of up to 64 channels in
/// four registers per point (a last block of up to 32 or 16 channels in two or one, masked):
/// each tap's weights are loaded once for the four points, 1.25 loads per multiply-add
/// instead of 2, and 16 independent accumulations hide the multiply-add latency.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn run_avx512(run: &Run, out: &mut [f32], c: usize) {
    let n = out.len() / c;
    let o = out.as_mut_ptr();
    let mut i = 0;
    // SAFETY (all): points `i..i + P` are in the run and `o` has their `c` values each.
    unsafe {
        while i + 4 <= n {
            points_avx512::<4>(run, o, c, i);
            i += 4;
        }
        while i < n {
            points_avx512::<1>(run, o, c, i);
            i += 1;
        }
    }
}

/// Points `i..i + P` of the run, every channel.
///
/// # Safety
/// AVX-512F is present; the points are in the run; `out` holds the run's `c` values per point.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn points_avx512<const P: usize>(run: &Run, out: *mut f32, c: usize, i: usize) {
    let mut c0 = 0;
    // SAFETY (all): the callee's contract, with `c0 < c`.
    unsafe {
        while c0 < c {
            let rest = c - c0;
            if rest > 32 {
                channels_avx512::<P, 4>(run, out, c, i, c0);
                c0 += 64;
            } else if rest > 16 {
                channels_avx512::<P, 2>(run, out, c, i, c0);
                c0 += 32;
            } else {
                channels_avx512::<P, 1>(run, out, c, i, c0);
                c0 += 16;
            }
        }
    }
}

/// Channels `c0..c0 + 16 · R` (those below `c`) of points `i..i + P`.
///
/// # Safety
/// As [`points_avx512`], and `c0 < c`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn channels_avx512<const P: usize, const R: usize>(
    run: &Run,
    out: *mut f32,
    c: usize,
    i: usize,
    c0: usize,
) {
    use std::arch::x86_64::*;
    let (taps, bias) = (run.taps.as_ptr(), run.bias.as_ptr());
    let (lo, hi) = (_mm512_set1_ps(run.lo), _mm512_set1_ps(run.hi));
    let masks: [__mmask16; R] = std::array::from_fn(|r| {
        let valid = c.saturating_sub(c0 + 16 * r).min(16);
        (((1u32 << valid) - 1) & 0xffff) as __mmask16
    });
    // SAFETY: the masks keep every channel index below `c`; every tap in `run.list` is in
    // bounds for every point of the run (the caller's contract), so `c` values are readable
    // at each point's offset.
    unsafe {
        let img: [*const f32; P] =
            std::array::from_fn(|p| run.image.as_ptr().add(run.shift + (i + p) * run.step + c0));
        let b: [__m512; R] =
            std::array::from_fn(|r| _mm512_maskz_loadu_ps(masks[r], bias.add(c0 + 16 * r)));
        let mut acc = [b; P];
        for &(xo, wo) in run.list {
            let w: [__m512; R] = std::array::from_fn(|r| {
                _mm512_maskz_loadu_ps(masks[r], taps.add(wo + c0 + 16 * r))
            });
            for (p, acc) in acc.iter_mut().enumerate() {
                for r in 0..R {
                    let xv = _mm512_maskz_loadu_ps(masks[r], img[p].add(xo + 16 * r));
                    acc[r] = _mm512_fmadd_ps(xv, w[r], acc[r]);
                }
            }
        }
        for (p, acc) in acc.iter().enumerate() {
            for r in 0..R {
                let v = _mm512_min_ps(_mm512_max_ps(acc[r], lo), hi);
                _mm512_mask_storeu_ps(out.add((i + p) * c + c0 + 16 * r), masks[r], v);
            }
        }
    }
}

/// Output points four at a time (then one at a time), channels 16 at a time in two
/// registers per point, then 8 in one, then one at a time: as [`run_avx512`], each tap's
/// weights loaded once for the four points.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn run_avx2(run: &Run, out: &mut [f32], c: usize) {
    let n = out.len() / c;
    let o = out.as_mut_ptr();
    let mut i = 0;
    // SAFETY (all): points `i..i + P` are in the run and `o` has their `c` values each.
    unsafe {
        while i + 4 <= n {
            points_avx2::<4>(run, o, c, i);
            i += 4;
        }
        while i < n {
            points_avx2::<1>(run, o, c, i);
            i += 1;
        }
    }
}

/// Points `i..i + P` of the run, every channel.
///
/// # Safety
/// AVX2 and FMA are present; the points are in the run; `out` holds the run's `c` values
/// per point.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn points_avx2<const P: usize>(run: &Run, out: *mut f32, c: usize, i: usize) {
    let mut c0 = 0;
    // SAFETY (all): the callee's contract, with `c0 + 8 · R <= c` (resp. `c0 < c`).
    unsafe {
        while c0 + 16 <= c {
            channels_avx2::<P, 2>(run, out, c, i, c0);
            c0 += 16;
        }
        if c0 + 8 <= c {
            channels_avx2::<P, 1>(run, out, c, i, c0);
            c0 += 8;
        }
        for p in i..i + P {
            let img = run.image.as_ptr().add(run.shift + p * run.step);
            for ch in c0..c {
                let mut acc = *run.bias.get_unchecked(ch);
                for &(xo, wo) in run.list {
                    acc = (*img.add(xo + ch)).mul_add(*run.taps.get_unchecked(wo + ch), acc);
                }
                *out.add(p * c + ch) = acc.max(run.lo).min(run.hi);
            }
        }
    }
}

/// Channels `c0..c0 + 8 · R` of points `i..i + P`.
///
/// # Safety
/// As [`points_avx2`], and `c0 + 8 · R <= c`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn channels_avx2<const P: usize, const R: usize>(
    run: &Run,
    out: *mut f32,
    c: usize,
    i: usize,
    c0: usize,
) {
    use std::arch::x86_64::*;
    let (taps, bias) = (run.taps.as_ptr(), run.bias.as_ptr());
    let (lo, hi) = (_mm256_set1_ps(run.lo), _mm256_set1_ps(run.hi));
    // SAFETY: `c0 + 8 · R <= c` keeps every channel index below `c`; every tap in
    // `run.list` is in bounds for every point of the run (the caller's contract).
    unsafe {
        let img: [*const f32; P] =
            std::array::from_fn(|p| run.image.as_ptr().add(run.shift + (i + p) * run.step + c0));
        let b: [__m256; R] = std::array::from_fn(|r| _mm256_loadu_ps(bias.add(c0 + 8 * r)));
        let mut acc = [b; P];
        for &(xo, wo) in run.list {
            let w: [__m256; R] =
                std::array::from_fn(|r| _mm256_loadu_ps(taps.add(wo + c0 + 8 * r)));
            for (p, acc) in acc.iter_mut().enumerate() {
                for r in 0..R {
                    let xv = _mm256_loadu_ps(img[p].add(xo + 8 * r));
                    acc[r] = _mm256_fmadd_ps(xv, w[r], acc[r]);
                }
            }
        }
        for (p, acc) in acc.iter().enumerate() {
            for (r, acc) in acc.iter().enumerate() {
                let v = _mm256_min_ps(_mm256_max_ps(*acc, lo), hi);
                _mm256_storeu_ps(out.add((i + p) * c + c0 + 8 * r), v);
            }
        }
    }
}

impl Op for DepthwiseNhwc {
    fn name(&self) -> StaticName {
        "GravcalDepthwiseNhwc".into()
    }

    fn info(&self) -> TractResult<Vec<String>> {
        let g = &self.geometry;
        Ok(vec![format!(
            "C {} kernel {:?} stride {:?} pad {:?} in {:?} out {:?} clamp {:?}",
            g.channels, g.kernel, g.stride, g.pad_before, g.input, g.output, self.clamp
        )])
    }

    fn validation(&self) -> Validation {
        Validation::Rounding
    }

    tract_onnx::tract_core::op_as_typed_op!();
}

impl EvalOp for DepthwiseNhwc {
    fn eval(&self, _ctx: &EvalContext, inputs: TVec<TValue>) -> TractResult<TVec<TValue>> {
        let input = inputs[0].to_plain_array_view::<f32>()?;
        let input = input
            .as_slice()
            .ok_or_else(|| format_err!("depthwise input is not contiguous"))?;
        let shape = inputs[0].shape();
        let batch = if shape.len() == 4 { shape[0] } else { 1 };
        let g = &self.geometry;
        let mut out_shape: TVec<usize> = shape.into();
        let r = out_shape.len();
        out_shape[r - 3] = g.output.0;
        out_shape[r - 2] = g.output.1;
        // SAFETY: `run` writes every output value (or fails).
        unsafe { output_tensor(&out_shape, |out| self.run(input, out, batch)) }
    }

    tract_onnx::tract_core::op_out_of_plan!();
}

impl TypedOp for DepthwiseNhwc {
    tract_onnx::tract_core::as_op!();

    fn output_facts(&self, inputs: &[&TypedFact]) -> TractResult<TVec<TypedFact>> {
        let g = &self.geometry;
        let shape = inputs[0]
            .shape
            .as_concrete()
            .ok_or_else(|| format_err!("depthwise input shape is not concrete"))?;
        let r = shape.len();
        ensure!(
            (r == 3 || r == 4) && shape[r - 3..] == [g.input.0, g.input.1, g.channels],
            "depthwise input {shape:?} does not match {g:?}"
        );
        let mut out: TVec<usize> = shape.into();
        out[r - 3] = g.output.0;
        out[r - 2] = g.output.1;
        Ok(tvec!(f32::fact(out)))
    }
}

/// The op for a depthwise convolution (group = input channels = output channels), if `node`
/// is one `conv_operands` accepts.
fn depthwise_of(model: &TypedModel, node: &TypedNode) -> TractResult<Option<DepthwiseNhwc>> {
    let Some(conv) = conv_operands(model, node)? else {
        return Ok(None);
    };
    let c = conv.spec.input_channels;
    if conv.group != c || conv.spec.output_channels != c {
        return Ok(None);
    }
    let (kh, kw) = (conv.spec.kernel_shape[0], conv.spec.kernel_shape[1]);
    // [C][1][kh·kw]: channel-major; the op wants tap-major.
    let taps: Vec<f32> = (0..kh * kw)
        .flat_map(|t| (0..c).map(move |ch| (t, ch)))
        .map(|(t, ch)| conv.kernel[ch * kh * kw + t])
        .collect();
    let [(ph, _, oh), (pw, _, ow)] = conv.padding();
    let geometry = Geometry {
        channels: c,
        kernel: (kh, kw),
        stride: conv.strides(),
        pad_before: (ph, pw),
        input: conv.input_hw(),
        output: (oh, ow),
    };
    Ok(DepthwiseNhwc::new(taps, conv.bias, geometry))
}

/// Replaces every depthwise convolution `depthwise_of` accepts by `Move`, [`DepthwiseNhwc`],
/// `Move`. Returns how many it replaced.
pub fn substitute_depthwise(model: &mut TypedModel) -> TractResult<usize> {
    substitute(model, true, depthwise_of)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backbone::conv_substitution::{check_kernels, test_values};

    /// Direct definition: every output point the bias plus every in-bounds tap.
    fn reference(op: &DepthwiseNhwc, input: &[f32], batch: usize) -> Vec<f32> {
        let g = op.geometry;
        let c = g.channels;
        let mut out = vec![0.0; batch * g.output.0 * g.output.1 * c];
        for n in 0..batch {
            for oy in 0..g.output.0 {
                for ox in 0..g.output.1 {
                    for ch in 0..c {
                        let mut acc = op.bias[ch] as f64;
                        for ky in 0..g.kernel.0 {
                            for kx in 0..g.kernel.1 {
                                let iy = (oy * g.stride.0 + ky) as isize - g.pad_before.0 as isize;
                                let ix = (ox * g.stride.1 + kx) as isize - g.pad_before.1 as isize;
                                if iy < 0
                                    || ix < 0
                                    || iy >= g.input.0 as isize
                                    || ix >= g.input.1 as isize
                                {
                                    continue;
                                }
                                let x = input[((n * g.input.0 + iy as usize) * g.input.1
                                    + ix as usize)
                                    * c
                                    + ch];
                                acc += x as f64 * op.taps[(ky * g.kernel.1 + kx) * c + ch] as f64;
                            }
                        }
                        let (lo, hi) = op.clamp.unwrap_or((f32::NEG_INFINITY, f32::INFINITY));
                        out[((n * g.output.0 + oy) * g.output.1 + ox) * c + ch] =
                            (acc as f32).max(lo).min(hi);
                    }
                }
            }
        }
        out
    }

    #[test]
    fn matches_the_definition_on_odd_shapes_strides_and_pads() {
        // Channel counts below, at and past one register block, and with a remainder.
        for (i, &(c, k, s, pad, hw)) in [
            (1, 3, 1, (1, 1), (5, 7)),
            (16, 3, 2, (0, 0), (9, 8)),
            (32, 5, 1, (2, 2), (6, 6)),
            (45, 5, 2, (1, 2), (11, 10)),
            (96, 3, 2, (0, 1), (8, 8)),
            (144, 3, 1, (1, 1), (7, 13)),
            (240, 5, 1, (2, 2), (9, 9)),
        ]
        .iter()
        .enumerate()
        {
            let out = |n: usize| (n + 2 * pad.0 + 1 - k).div_ceil(s).max(1);
            let (oh, ow) = (out(hw.0), out(hw.1));
            let g = Geometry {
                channels: c,
                kernel: (k, k),
                stride: (s, s),
                pad_before: pad,
                input: hw,
                output: (oh, ow),
            };
            let mut op = DepthwiseNhwc::new(
                test_values(k * k * c, i as u32),
                test_values(c, 100 + i as u32),
                g,
            )
            .unwrap();
            if i % 2 == 1 {
                op = op.with_clamp(0.0, 6.0).with_clamp(-1.0, 0.5);
                assert_eq!(op.clamp, Some((0.0, 0.5)));
            }
            let batch = 2;
            let input = test_values(batch * hw.0 * hw.1 * c, 200 + i as u32);
            let want = reference(&op, &input, batch);
            let kernels = Kernel::all_here();
            eprintln!("kernels tested here: {kernels:?}");
            check_kernels(&kernels, &want, i, |kernel, got| {
                op.run_with(&input, got, batch, kernel).unwrap()
            });
        }
    }

    #[test]
    fn lengths_that_do_not_match_the_geometry_are_refused() {
        let g = Geometry {
            channels: 4,
            kernel: (3, 3),
            stride: (1, 1),
            pad_before: (1, 1),
            input: (4, 4),
            output: (4, 4),
        };
        assert!(DepthwiseNhwc::new(vec![0.0; 35], vec![0.0; 4], g).is_none());
        assert!(DepthwiseNhwc::new(vec![0.0; 36], vec![0.0; 3], g).is_none());
        assert!(DepthwiseNhwc::new(vec![0.0; 36], vec![0.0; 4], g).is_some());
    }
}
