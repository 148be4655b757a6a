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

use std::ops::Range;
use std::sync::Arc;

use tract_linalg::multithread;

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

/// What one task reads and writes: `pixels` rows of the input (and residual), and, of the
/// same rows of the output, the channels of panels `panels`.
struct Rows<'a> {
    x: &'a [f32],
    residual: Option<&'a [f32]>,
    /// The first of `pixels` output rows of `O` values; other tasks may write the other
    /// panels of these rows, so this task writes through a pointer, never a slice.
    out: *mut f32,
    pixels: usize,
    panels: Range<usize>,
}

/// The output buffer shared by the tasks of one run, which write disjoint parts of it.
#[derive(Clone, Copy)]
struct SharedOut(*mut f32);
// SAFETY: tasks write disjoint (pixel range × panel range) blocks, and `run_with` waits for
// all of them before the buffer is used again.
unsafe impl Send for SharedOut {}
unsafe impl Sync for SharedOut {}
impl SharedOut {
    /// The pointer `offset` values on (a method, so that closures capture the whole
    /// `Sync` wrapper, not its raw pointer field); writing through it is the caller's
    /// responsibility.
    fn at(self, offset: usize) -> *mut f32 {
        self.0.wrapping_add(offset)
    }
}

/// Pixels per task are a multiple of this (every tile size divides it), so that a split
/// does not leave tiles part-empty.
const TASK_PIXELS: usize = 24;
/// Tasks per thread when a run is split, for load balance.
const TASKS_PER_THREAD: usize = 4;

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
        let work = out.len() * k;
        let threads = multithread::current_executor_threads();
        let threshold = multithread::current_threading_element_threshold();
        let tasks = split(pixels, o.div_ceil(PANEL), threads, work / threshold.max(1));
        let shared = SharedOut(out.as_mut_ptr());
        let run = |(px, panels): (Range<usize>, Range<usize>)| {
            let rows = Rows {
                x: &x[px.start * k..px.end * k],
                residual: residual.map(|r| &r[px.start * o..px.end * o]),
                out: shared.at(px.start * o),
                pixels: px.len(),
                panels,
            };
            match kernel {
                // SAFETY (all): `run` checked the CPU features; the lengths are checked
                // above, the slices cut to the task's pixels, and the tasks' blocks of the
                // output are disjoint.
                #[cfg(target_arch = "x86_64")]
                Kernel::Avx512 => unsafe { self.rows_avx512(rows) },
                #[cfg(target_arch = "x86_64")]
                Kernel::Avx2 => unsafe { self.rows_avx2(rows) },
                Kernel::Portable => unsafe { self.rows_portable(rows) },
            }
        };
        // Over the run's tract executor (one thread unless the backbone was loaded with
        // more); each output value is the same whatever the split.
        use rayon::prelude::*;
        match multithread::current_tract_executor() {
            multithread::Executor::MultiThread(pool) if tasks.len() > 1 => {
                pool.install(|| tasks.into_par_iter().for_each(run))
            }
            multithread::Executor::RayonGlobal if tasks.len() > 1 => {
                tasks.into_par_iter().for_each(run)
            }
            _ => tasks.into_iter().for_each(run),
        }
        Ok(())
    }

    /// # Safety
    /// `rows.out` points at `rows.pixels` rows of `O` values that no other thread touches in
    /// the panels `rows.panels`.
    unsafe fn rows_portable(&self, rows: Rows) {
        let (k_n, o_n) = (self.in_channels, self.out_channels);
        let (lo, hi) = self.clamp.unwrap_or((f32::NEG_INFINITY, f32::INFINITY));
        let mut acc = [0.0f32; PANEL];
        for p in 0..rows.pixels {
            let x = &rows.x[p * k_n..][..k_n];
            for panel in rows.panels.clone() {
                let c0 = panel * PANEL;
                let valid = (o_n - c0).min(PANEL);
                acc.copy_from_slice(&self.bias[panel].0);
                for (&x, w) in x.iter().zip(&self.panels[panel * k_n..]) {
                    for (a, w) in acc.iter_mut().zip(&w.0) {
                        *a += x * w;
                    }
                }
                for (j, a) in acc[..valid].iter().enumerate() {
                    let at = p * o_n + c0 + j;
                    let v = a.max(lo).min(hi) + rows.residual.map_or(0.0, |r| r[at]);
                    // SAFETY: `at` is inside this task's rows and panels (the caller's contract).
                    unsafe { *rows.out.add(at) = v };
                }
            }
        }
    }

    /// Panels two at a time in tiles of [`TILE_512`] pixels, a last odd panel in tiles of
    /// [`TILE_512_ONE`]; the pixels left in tiles of [`TILE_REST`], then one at a time.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    unsafe fn rows_avx512(&self, rows: Rows) {
        let (mut panel, end) = (rows.panels.start, rows.panels.end);
        // SAFETY (all): the callee's contract — `panel + NP <= end`, `rows` from `run_with`.
        unsafe {
            while panel + 2 <= end {
                let p0 = self.tiles_avx512::<TILE_512, 2>(&rows, panel, 0);
                let p0 = self.tiles_avx512::<TILE_REST, 2>(&rows, panel, p0);
                self.tiles_avx512::<1, 2>(&rows, panel, p0);
                panel += 2;
            }
            if panel < end {
                let p0 = self.tiles_avx512::<TILE_512_ONE, 1>(&rows, panel, 0);
                let p0 = self.tiles_avx512::<TILE_REST, 1>(&rows, panel, p0);
                self.tiles_avx512::<1, 1>(&rows, panel, p0);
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
        rows: &Rows,
        panel: usize,
        mut p0: usize,
    ) -> usize {
        use std::arch::x86_64::*;
        let (k_n, o_n) = (self.in_channels, self.out_channels);
        let (lo, hi) = self.clamp.unwrap_or((f32::NEG_INFINITY, f32::INFINITY));
        let (vlo, vhi) = (_mm512_set1_ps(lo), _mm512_set1_ps(hi));
        let x = rows.x.as_ptr();
        let res = rows.residual.map(<[f32]>::as_ptr);
        let out = rows.out;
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
    unsafe fn rows_avx2(&self, rows: Rows) {
        // SAFETY (all): the callee's contract — `panel` one of the task's, `rows` from `run_with`.
        unsafe {
            for panel in rows.panels.clone() {
                if self.out_channels - panel * PANEL > PANEL / 2 {
                    let p0 = self.tiles_avx2::<TILE_256, 2>(&rows, panel, 0);
                    let p0 = self.tiles_avx2::<TILE_REST, 2>(&rows, panel, p0);
                    self.tiles_avx2::<1, 2>(&rows, panel, p0);
                } else {
                    let p0 = self.tiles_avx2::<TILE_256_HALF, 1>(&rows, panel, 0);
                    let p0 = self.tiles_avx2::<TILE_REST, 1>(&rows, panel, p0);
                    self.tiles_avx2::<1, 1>(&rows, panel, p0);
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
        rows: &Rows,
        panel: usize,
        mut p0: usize,
    ) -> usize {
        use std::arch::x86_64::*;
        let (k_n, o_n) = (self.in_channels, self.out_channels);
        let (lo, hi) = self.clamp.unwrap_or((f32::NEG_INFINITY, f32::INFINITY));
        let (vlo, vhi) = (_mm256_set1_ps(lo), _mm256_set1_ps(hi));
        let x = rows.x.as_ptr();
        let res = rows.residual.map(<[f32]>::as_ptr);
        let out = rows.out;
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

/// The tasks of a run over `pixels` rows and `panels` panels on `threads` threads with
/// `work_units` units of work (tract's threading threshold; under 2: one task): blocks of
/// (pixel range, panel range) covering everything once. Pixels split first, in multiples of
/// [`TASK_PIXELS`]; when there are too few (the 7 × 7 layers), panels split too, in even
/// counts (the AVX-512 tile takes two).
fn split(
    pixels: usize,
    panels: usize,
    threads: usize,
    work_units: usize,
) -> Vec<(Range<usize>, Range<usize>)> {
    let wanted = (TASKS_PER_THREAD * threads).min(work_units);
    if threads < 2 || wanted < 2 {
        return vec![(0..pixels, 0..panels)];
    }
    let by_pixels = (pixels / (2 * TASK_PIXELS)).clamp(1, wanted);
    let chunk = pixels.div_ceil(by_pixels).next_multiple_of(TASK_PIXELS);
    // Pairs of panels per task: small tasks (up to twice as many as wanted), so that the
    // threads' shares come out even (10 pairs over 8 wanted tasks: 10 tasks of one pair, not
    // 5 of two, which 2 threads would share 3 : 2).
    let by_panels = (2 * wanted / pixels.div_ceil(chunk)).max(1);
    let panel_chunk = 2 * (panels.div_ceil(2) / by_panels).max(1);
    let mut tasks = Vec::new();
    for p0 in (0..pixels).step_by(chunk) {
        for q0 in (0..panels).step_by(panel_chunk) {
            tasks.push((
                p0..(p0 + chunk).min(pixels),
                q0..(q0 + panel_chunk).min(panels),
            ));
        }
    }
    tasks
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
    use crate::backbone::conv_substitution::{check_kernels, test_values};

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
            check_kernels(&Kernel::all_here(), &want, i, |kernel, got| {
                op.run_with(&x, residual, got, kernel).unwrap()
            });
        }
    }

    #[test]
    fn splits_cover_every_block_once_with_even_panel_boundaries() {
        for &(pixels, panels, threads, units) in &[
            (12544, 6, 2, 1000),
            (49, 72, 2, 300),
            (49, 1, 2, 300),
            (196, 42, 3, 300),
            (1, 5, 2, 300),
            (784, 3, 2, 1),
            (30, 7, 1, 300),
        ] {
            let tasks = split(pixels, panels, threads, units);
            let mut seen = vec![0u8; pixels * panels];
            for (px, pn) in &tasks {
                assert!(
                    pn.start % 2 == 0 && px.start % TASK_PIXELS == 0,
                    "{tasks:?}"
                );
                for p in px.clone() {
                    for q in pn.clone() {
                        seen[p * panels + q] += 1;
                    }
                }
            }
            assert!(seen.iter().all(|&n| n == 1), "{pixels} {panels}: {tasks:?}");
            assert!(tasks.len() <= 4 * (TASKS_PER_THREAD * threads).max(1));
            if threads < 2 || units < 2 {
                assert_eq!(tasks.len(), 1);
            }
        }
        // A 7 × 7 layer on two threads splits its panels, not its 49 pixels, into an even
        // number of equal tasks.
        for panels in [20, 72, 80] {
            let tasks = split(49, panels, 2, 300);
            assert!(tasks.len() >= 2 && tasks.iter().all(|(px, _)| *px == (0..49)));
            assert!(
                tasks.len().is_multiple_of(2)
                    && tasks.iter().all(|(_, p)| p.len() == tasks[0].1.len()),
                "{panels}: {tasks:?}"
            );
        }
    }

    #[test]
    fn threads_give_the_same_bits() {
        let (pixels, k, o) = (49, 40, 200);
        let op = PointwiseNhwc::new(test_values(k * o, 1), test_values(o, 2), k)
            .unwrap()
            .with_clamp(0.0, 6.0)
            .unwrap();
        let x = test_values(pixels * k, 3);
        for kernel in Kernel::all_here() {
            let mut one = vec![f32::NAN; pixels * o];
            op.run_with(&x, None, &mut one, kernel).unwrap();
            let mut two = vec![f32::NAN; pixels * o];
            multithread::multithread_tract_scope(multithread::Executor::multithread(2), || {
                op.run_with(&x, None, &mut two, kernel)
            })
            .unwrap();
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&one), bits(&two), "{kernel:?}");
        }
    }

    #[test]
    fn mismatched_lengths_are_refused() {
        assert!(PointwiseNhwc::new(vec![0.0; 11], vec![0.0; 4], 3).is_none());
        assert!(PointwiseNhwc::new(vec![0.0; 12], vec![0.0; 4], 0).is_none());
        assert!(PointwiseNhwc::new(vec![0.0; 12], vec![0.0; 4], 3).is_some());
    }
}
