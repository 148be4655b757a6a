//! Folding what follows GravCal's own convolution ops into their store: the ReLU6 clamp and
//! the residual add.
//!
//! After tract's declutter, EfficientNet-Lite's `Clip(0, 6)` is a `Max` with a constant 0 and a
//! `Min` with a constant 6, and a residual connection an `Add` of two tensors of one shape.
//! When one of our ops ([`DepthwiseNhwc`], [`StemConv`], [`PointwiseNhwc`]) feeds them alone,
//! the clamp (all three) and the add (pointwise only) are applied before the op's store
//! instead of in separate passes over memory.

use tract_onnx::prelude::*;
use tract_onnx::tract_core::ops::binary::TypedBinOp;
use tract_onnx::tract_core::ops::math::{Add, Max, Min};

use super::depthwise::DepthwiseNhwc;
use super::pointwise::PointwiseNhwc;
use super::stem_conv::StemConv;

/// The other input of `node`, a binary op, when one of its inputs is `from`.
fn other_input(node: &TypedNode, from: OutletId) -> Option<OutletId> {
    match node.inputs[..] {
        [a, b] if a == from => Some(b),
        [a, b] if b == from => Some(a),
        _ => None,
    }
}

/// The scalar operand of `node`, a binary op, when its other input is `from` and this one is a
/// constant of one value.
fn scalar_operand(model: &TypedModel, node: &TypedNode, from: OutletId) -> Option<f32> {
    let k = model
        .outlet_fact(other_input(node, from)?)
        .ok()?
        .konst
        .clone()?;
    let v = k.to_plain_array_view::<f32>().ok()?;
    let first = *v.iter().next()?;
    v.iter()
        .all(|&x| x.to_bits() == first.to_bits())
        .then_some(first)
}

/// The op with `clamp(lo, hi)` added, if it is one of ours and can take it.
fn clamped(node: &TypedNode, lo: f32, hi: f32) -> Option<Box<dyn TypedOp>> {
    if let Some(op) = node.op_as::<DepthwiseNhwc>() {
        return Some(Box::new(op.clone().with_clamp(lo, hi)));
    }
    if let Some(op) = node.op_as::<StemConv>() {
        return Some(Box::new(op.clone().with_clamp(lo, hi)));
    }
    if let Some(op) = node.op_as::<PointwiseNhwc>() {
        return op.clone().with_clamp(lo, hi).map(|op| Box::new(op) as _);
    }
    None
}

/// What to do with one of our ops and its only consumer `next`: the fused op and the extra
/// input it takes (the residual), or `None`.
fn fusion(
    model: &TypedModel,
    node: &TypedNode,
    next: &TypedNode,
) -> Option<(Box<dyn TypedOp>, Option<OutletId>)> {
    let bin = next.op_as::<TypedBinOp>()?;
    let from = OutletId::new(node.id, 0);
    let same_shape = |o: OutletId| {
        model.outlet_fact(o).ok().map(|f| f.shape.clone())
            == model.outlet_fact(from).ok().map(|f| f.shape.clone())
    };
    // A broadcasting operand would change the shape.
    if !same_shape(OutletId::new(next.id, 0)) {
        return None;
    }
    if bin.0.is::<Max>() || bin.0.is::<Min>() {
        let v = scalar_operand(model, next, from)?;
        return if bin.0.is::<Max>() {
            clamped(node, v, f32::INFINITY)
        } else {
            clamped(node, f32::NEG_INFINITY, v)
        }
        .map(|op| (op, None));
    }
    if bin.0.is::<Add>() {
        let op = node.op_as::<PointwiseNhwc>()?.clone().with_residual()?;
        let other = other_input(next, from)?;
        let fact = model.outlet_fact(other).ok()?;
        if fact.konst.is_some() || fact.datum_type != f32::datum_type() || !same_shape(other) {
            return None;
        }
        return Some((Box::new(op), Some(other)));
    }
    None
}

/// Folds every clamp and residual add `fusion` accepts into the op before it, repeatedly
/// (so a `Max` then a `Min` both fold). Run it after the declutter that follows `conv_nhwc`,
/// which brings them together. Returns how many it folded.
pub fn fuse_epilogues(model: &mut TypedModel) -> TractResult<usize> {
    let mut fused = 0;
    loop {
        let mut found = None;
        let outputs = model.output_outlets()?.to_vec();
        for id in model.eval_order()? {
            let node = model.node(id);
            let succ = &node.outputs[0].successors;
            if node.outputs.len() != 1 || succ.len() != 1 || outputs.contains(&OutletId::new(id, 0))
            {
                continue;
            }
            let next = model.node(succ[0].node);
            if let Some((op, extra)) = fusion(model, node, next) {
                found = Some((id, next.id, op, extra));
                break;
            }
        }
        let Some((op_id, next_id, op, extra)) = found else {
            return Ok(fused);
        };
        let mut patch = TypedModelPatch::default();
        let mut inputs = tvec![];
        for &i in model.node(op_id).inputs.iter().chain(extra.iter()) {
            inputs.push(patch.tap_model(model, i)?);
        }
        let y = patch.wire_node(model.node(op_id).name.clone(), op, &inputs)?;
        patch.shunt_outside(model, OutletId::new(next_id, 0), y[0])?;
        patch.apply(model)?;
        model.compact()?; // drops the old op and the folded one, now unused
        fused += 1;
    }
}
