//! What GravCal's own convolution ops in the tract plan share: reading a convolution's
//! constant operands from the typed model, putting an op in its place, the choice of CPU
//! kernel, and the bit-exact equality tract asks of every op.
//!
//! The ops themselves are [`super::pointwise`], [`super::depthwise`] and [`super::stem_conv`];
//! [`super::runtime`] runs the substitutions before tract's first declutter, when every
//! convolution is still the ONNX file's NCHW `Conv`.

use std::sync::Arc;

use tract_onnx::prelude::*;
use tract_onnx::tract_core::internal::*;
use tract_onnx::tract_core::ops::cast::Cast;
use tract_onnx::tract_core::ops::cnn::{Conv, PoolSpec};
use tract_onnx::tract_core::ops::nn::DataFormat;

/// Which implementation of an op's inner loop runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Kernel {
    #[cfg(target_arch = "x86_64")]
    Avx512,
    #[cfg(target_arch = "x86_64")]
    Avx2,
    Portable,
}

impl Kernel {
    /// Every kernel this CPU can run, the portable one first (for tests).
    #[cfg(test)]
    pub(crate) fn all_here() -> Vec<Kernel> {
        let mut kernels = vec![Kernel::Portable];
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
            {
                kernels.push(Kernel::Avx2);
            }
            if std::arch::is_x86_feature_detected!("avx512f") {
                kernels.push(Kernel::Avx512);
            }
        }
        kernels
    }

    /// Lanes of one vector register (1 for the portable loops).
    #[cfg(test)]
    pub(crate) fn lanes(self) -> usize {
        match self {
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx512 => 16,
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2 => 8,
            Kernel::Portable => 1,
        }
    }

    /// The widest kernel this CPU runs whose vector width (16 lanes for AVX-512, 8 for AVX2)
    /// `lanes_ok` accepts.
    pub(crate) fn best(lanes_ok: impl Fn(usize) -> bool) -> Kernel {
        #[cfg(target_arch = "x86_64")]
        {
            if lanes_ok(16) && std::arch::is_x86_feature_detected!("avx512f") {
                return Kernel::Avx512;
            }
            if lanes_ok(8)
                && std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
            {
                return Kernel::Avx2;
            }
        }
        let _ = lanes_ok;
        Kernel::Portable
    }
}

/// Bit-for-bit equality of weights (tract compares ops with `Eq`, which `f32` is not).
pub(crate) fn same_bits(a: &[f32], b: &[f32]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
}

/// Bit-for-bit equality of two optional clamps.
pub(crate) fn same_clamp(a: Option<(f32, f32)>, b: Option<(f32, f32)>) -> bool {
    a.map(|(l, h)| (l.to_bits(), h.to_bits())) == b.map(|(l, h)| (l.to_bits(), h.to_bits()))
}

/// The f32 value of `outlet` if it is a constant, possibly behind a `Cast` (before tract's
/// declutter folds it, the ONNX bias reaches a convolution through one).
fn constant_f32(model: &TypedModel, outlet: OutletId) -> TractResult<Option<Arc<Tensor>>> {
    let mut value = model.outlet_fact(outlet)?.konst.clone();
    if value.is_none() {
        let node = model.node(outlet.node);
        if node.op_is::<Cast>() && node.inputs.len() == 1 {
            value = model.outlet_fact(node.inputs[0])?.konst.clone();
        }
    }
    Ok(match value {
        Some(t) if t.datum_type() == f32::datum_type() => Some(t),
        Some(t) => Some(t.cast_to::<f32>()?.into_owned().into_arc_tensor()),
        None => None,
    })
}

/// A 2-D f32 convolution on NCHW (or CHW) data with constant weights and bias.
pub(crate) struct ConvOperands<'a> {
    pub spec: &'a PoolSpec,
    pub group: usize,
    /// The input shape; its last two axes are H and W.
    pub shape: &'a [usize],
    /// Weights `[group][O / group][I / group · kh · kw]`, flattened.
    pub kernel: Vec<f32>,
    /// One bias per output channel.
    pub bias: Vec<f32>,
}

impl ConvOperands<'_> {
    /// Input height and width.
    pub fn input_hw(&self) -> (usize, usize) {
        let r = self.shape.len();
        (self.shape[r - 2], self.shape[r - 1])
    }

    /// Per spatial axis: padding before, padding after, output size.
    pub fn padding(&self) -> [(usize, usize, usize); 2] {
        let p = self
            .spec
            .computed_padding(&self.shape[self.shape.len() - 2..]);
        [0, 1].map(|i| (p[i].pad_before, p[i].pad_after, p[i].convoluted))
    }

    pub fn strides(&self) -> (usize, usize) {
        let s = self.spec.strides();
        (s[0], s[1])
    }
}

/// The operands of `node` if it is a 2-D, undilated, unquantized f32 `Conv` on NCHW or CHW
/// data with a concrete input shape and constant weights and bias.
pub(crate) fn conv_operands<'a>(
    model: &'a TypedModel,
    node: &'a TypedNode,
) -> TractResult<Option<ConvOperands<'a>>> {
    let Some(conv) = node.op_as::<Conv>() else {
        return Ok(None);
    };
    let spec = &conv.pool_spec;
    if conv.q_params.is_some()
        || !matches!(spec.data_format, DataFormat::NCHW | DataFormat::CHW)
        || spec.kernel_shape.len() != 2
        || spec.dilations().iter().any(|&d| d != 1)
        || node.inputs.len() != 3
    {
        return Ok(None);
    }
    let fact = model.outlet_fact(node.inputs[0])?;
    let (Some(shape), true) = (
        fact.shape.as_concrete(),
        fact.datum_type == f32::datum_type(),
    ) else {
        return Ok(None);
    };
    // NCHW, or CHW once tract has dropped a batch axis of 1.
    let r = shape.len();
    if r != spec.data_format.shape(shape)?.rank() || shape[r - 3] != spec.input_channels {
        return Ok(None);
    }
    let (Some(kernel), Some(bias)) = (
        constant_f32(model, node.inputs[1])?,
        constant_f32(model, node.inputs[2])?,
    ) else {
        return Ok(None);
    };
    let o = spec.output_channels;
    let k = conv.kernel_fmt.kernel_as_group_o_ihw(&kernel, conv.group)?;
    let kernel: Vec<f32> = k.to_plain_array_view::<f32>()?.iter().copied().collect();
    let taps = spec.kernel_shape.iter().product::<usize>();
    if kernel.len() != o * spec.input_channels / conv.group.max(1) * taps {
        return Ok(None);
    }
    let b = bias.to_plain_array_view::<f32>()?;
    let bias: Vec<f32> = match b.len() {
        1 => vec![b.iter().copied().next().unwrap_or(0.0); o],
        n if n == o => b.iter().copied().collect(),
        _ => return Ok(None),
    };
    Ok(Some(ConvOperands {
        spec,
        group: conv.group,
        shape,
        kernel,
        bias,
    }))
}

/// Puts the op `find` gives for a node in the node's place, for every node it gives one for:
/// `Move(C → last)` before it unless `channels_last_input` is false (the op reads NCHW),
/// and `Move(last → C)` after it, so the graph around keeps its layout (tract's declutter
/// then cancels the moves between neighbours). Returns how many nodes were replaced.
pub(crate) fn substitute<T: TypedOp>(
    model: &mut TypedModel,
    channels_last_input: bool,
    find: impl Fn(&TypedModel, &TypedNode) -> TractResult<Option<T>>,
) -> TractResult<usize> {
    let mut replaced = 0;
    for id in model.eval_order()? {
        let node = model.node(id);
        let Some(op) = find(model, node)? else {
            continue;
        };
        let name = node.name.clone();
        let rank = model.outlet_fact(node.inputs[0])?.rank();
        let (c_axis, last) = (rank - 3, rank - 1);
        let mut patch = TypedModelPatch::default();
        let mut x = tvec![patch.tap_model(model, node.inputs[0])?];
        if channels_last_input {
            x = patch.wire_node(format!("{name}.nhwc_in"), AxisOp::Move(c_axis, last), &x)?;
        }
        let y = patch.wire_node(&name, op, &x)?;
        let y = patch.wire_node(format!("{name}.nhwc_out"), AxisOp::Move(last, c_axis), &y)?;
        patch.shunt_outside(model, id.into(), y[0])?;
        patch.apply(model)?;
        replaced += 1;
    }
    model.compact()?;
    Ok(replaced)
}

/// An op's f32 output of `shape`, filled by `fill` (not zeroed first: that would be one more
/// pass over every activation).
///
/// # Safety
/// `fill` must write every value of the slice it is given before anything reads it.
pub(crate) unsafe fn output_tensor(
    shape: &[usize],
    fill: impl FnOnce(&mut [f32]) -> TractResult<()>,
) -> TractResult<TVec<TValue>> {
    // SAFETY: the caller's `fill` writes every value (this function's contract).
    let mut out = unsafe { Tensor::uninitialized::<f32>(shape)? };
    let mut view = out.to_plain_array_view_mut::<f32>()?;
    let slice = view
        .as_slice_mut()
        .ok_or_else(|| format_err!("op output is not contiguous"))?;
    fill(slice)?;
    Ok(tvec!(out.into_tvalue()))
}

/// Runs an op with each of `kernels` into a NaN-filled output of `want.len()` values and
/// checks every result against `want` (the op's f64 definition) within 1e-5, and that the
/// SIMD kernels give the same bits: they compute the same fused multiply-adds in the same
/// order. `case` names the test case in failures.
#[cfg(test)]
pub(crate) fn check_kernels(
    kernels: &[Kernel],
    want: &[f32],
    case: usize,
    mut run: impl FnMut(Kernel, &mut [f32]),
) {
    let mut simd: Option<Vec<u32>> = None;
    for &kernel in kernels {
        let mut got = vec![f32::NAN; want.len()];
        run(kernel, &mut got);
        let worst = max_abs_diff(&got, want);
        assert!(
            worst < 1e-5,
            "case {case} {kernel:?}: worst difference {worst}"
        );
        if kernel != Kernel::Portable {
            let bits: Vec<u32> = got.iter().map(|v| v.to_bits()).collect();
            assert_eq!(
                simd.get_or_insert_with(|| bits.clone()),
                &bits,
                "case {case} {kernel:?}"
            );
        }
    }
}

/// Deterministic values in [-1, 1] for the ops' tests.
#[cfg(test)]
pub(crate) fn test_values(n: usize, seed: u32) -> Vec<f32> {
    let mut s = seed.wrapping_mul(2654435761).wrapping_add(1);
    (0..n)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 17;
            s ^= s << 5;
            (s % 2001) as f32 / 1000.0 - 1.0
        })
        .collect()
}

/// The largest absolute difference between two equally long outputs, for the ops' tests;
/// infinite where either holds a NaN (the tests fill outputs with NaN first, so a value an op
/// failed to write shows, where `f32::max` would skip it).
#[cfg(test)]
fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| {
            let d = (x - y).abs();
            if d.is_nan() { f32::INFINITY } else { d }
        })
        .fold(0.0f32, f32::max)
}
