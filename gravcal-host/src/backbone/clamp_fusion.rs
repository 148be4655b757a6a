//! Folding the ReLU6 that follows GravCal's own convolution ops into them.
//!
//! After tract's declutter, EfficientNet-Lite's `Clip(0, 6)` is a `Max` with a constant 0 and a
//! `Min` with a constant 6; when one of our ops ([`DepthwiseNhwc`], [`StemConv`]) feeds them
//! alone, the clamp is applied before the op's store instead of in two passes over memory.

use tract_onnx::prelude::*;
use tract_onnx::tract_core::ops::binary::TypedBinOp;
use tract_onnx::tract_core::ops::math::{Max, Min};

use super::depthwise::DepthwiseNhwc;
use super::stem_conv::StemConv;

/// The scalar operand of `node`, a binary op, when its other input is `from` and this one is a
/// constant of one value.
fn scalar_operand(model: &TypedModel, node: &TypedNode, from: OutletId) -> Option<f32> {
    if node.inputs.len() != 2 {
        return None;
    }
    let other = if node.inputs[0] == from {
        node.inputs[1]
    } else if node.inputs[1] == from {
        node.inputs[0]
    } else {
        return None;
    };
    let k = model.outlet_fact(other).ok()?.konst.clone()?;
    let v = k.to_plain_array_view::<f32>().ok()?;
    let first = *v.iter().next()?;
    v.iter()
        .all(|&x| x.to_bits() == first.to_bits())
        .then_some(first)
}

/// The op with `clamp(lo, hi)` added, if it is one of ours.
fn clamped(node: &TypedNode, lo: f32, hi: f32) -> Option<Box<dyn TypedOp>> {
    if let Some(op) = node.op_as::<DepthwiseNhwc>() {
        return Some(Box::new(op.clone().with_clamp(lo, hi)));
    }
    if let Some(op) = node.op_as::<StemConv>() {
        return Some(Box::new(op.clone().with_clamp(lo, hi)));
    }
    None
}

/// Folds a `Max` with a constant and/or a `Min` with a constant that is the only consumer of a
/// [`DepthwiseNhwc`] or [`StemConv`] output into the op's clamp (ReLU6 in EfficientNet-Lite).
/// Run it after the declutter that follows `conv_nhwc`, which brings them together. Returns
/// how many it folded.
pub fn fuse_clamps(model: &mut TypedModel) -> TractResult<usize> {
    let mut fused = 0;
    loop {
        let mut found = None;
        for id in model.eval_order()? {
            let node = model.node(id);
            if clamped(node, f32::NEG_INFINITY, f32::INFINITY).is_none() {
                continue;
            }
            let succ = &node.outputs[0].successors;
            if succ.len() != 1 || model.output_outlets()?.contains(&OutletId::new(id, 0)) {
                continue;
            }
            let next = model.node(succ[0].node);
            let Some(bin) = next.op_as::<TypedBinOp>() else {
                continue;
            };
            let Some(v) = scalar_operand(model, next, OutletId::new(id, 0)) else {
                continue;
            };
            let out_fact = model.outlet_fact(OutletId::new(next.id, 0))?;
            if out_fact.shape != model.outlet_fact(OutletId::new(id, 0))?.shape {
                continue; // a broadcasting constant would change the shape
            }
            let op = if bin.0.is::<Max>() {
                clamped(node, v, f32::INFINITY)
            } else if bin.0.is::<Min>() {
                clamped(node, f32::NEG_INFINITY, v)
            } else {
                continue;
            };
            let Some(op) = op else { continue };
            found = Some((id, next.id, op));
            break;
        }
        let Some((op_id, bin_id, op)) = found else {
            return Ok(fused);
        };
        let mut patch = TypedModelPatch::default();
        let input = patch.tap_model(model, model.node(op_id).inputs[0])?;
        let y = patch.wire_node(model.node(op_id).name.clone(), op, &[input])?;
        patch.shunt_outside(model, OutletId::new(bin_id, 0), y[0])?;
        patch.apply(model)?;
        model.compact()?; // drops the old op and the folded one, now unused
        fused += 1;
    }
}
