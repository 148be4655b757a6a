//! A fine-tuned backbone tail: the last MBConv blocks and the head convolution of the pinned
//! EfficientNet-Lite0, with weights from the trainer (the paper's recipe fine-tunes "the last
//! MBConv blocks and the 1×1 head convolution", section 5).
//!
//! A model folder that carries one ships only these weights (`backbone_tail.safetensors`,
//! BatchNorm folded), not a whole backbone: the full graph is the pinned checkpoint with
//! the tail swapped in, written by [`crate::backbone::onnx_writer`] into the cache on first use
//! ([`crate::backbone::assets::Assets::ensure_finetuned_backbone`]) and checked against the
//! sha256 the model's manifest pins. Tensor names are the checkpoint's layer names
//! (`_blocks.15._expand_conv.weight`, `_conv_head.bias`, ...), shapes as in [`Conv`]; the
//! safetensors metadata holds `format`, `first_block` and, for a tail with a spatial neck,
//! `neck_channels`.
//!
//! Two encodings, told apart by `format`:
//! - [`TAIL_FORMAT`] (`gravcal-backbone-tail-1`): every tensor F32, the weights themselves.
//! - [`TAIL_FORMAT_F16_DELTA`] (`gravcal-backbone-tail-2`, what the trainer writes): every
//!   tensor F16, the **difference to the pinned checkpoint's tail** (BatchNorm folded; a neck,
//!   which the checkpoint lacks, differs from zero). The reader adds the differences to the
//!   checkpoint in f32: `w = base + f32(f16(w_trained − base))`. Fine-tuning moves weights by
//!   a small fraction of their size, so the f16 rounding of the difference (relative 2⁻¹¹ of
//!   the difference) is far below the f32 rounding of a weight's training noise, at half the
//!   bytes (2.0 MB instead of 4.1 MB for block 15 + the head convolution). The trainer
//!   evaluates and pins exactly the rounded tail ([`BackboneTail::rounded_f16_delta`]).
//!
//! The optional **spatial neck** (beyond the paper; the trainer issue's "trainable spatial
//! reduction of the pre-pool map"): a 1×1 convolution `1280 → K` with ReLU6 after the head
//! convolution, whose `K × 7 × 7` map is flattened (`C, H, W` order) instead of globally
//! pooled, so the heads see where in the image each pattern is. Its tensors are `neck.weight`
//! `[K, 1280, 1, 1]` and `neck.bias` `[K]`.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use safetensors::{Dtype, SafeTensors, tensor::TensorView};

use super::efficientnet::{
    Activation, Block, Conv, EfficientNetLite, block_reference, conv_reference,
    pooled_head_reference,
};
use super::onnx_writer::{ExportOptions, Pooling};

/// Most neck channels a tail file may declare (the flattened feature must fit the heads:
/// `K · 7 · 7 ≤ gravcal_nostd::blob::MAX_FEATURES`).
pub const MAX_NECK_CHANNELS: usize = 64;

/// File name of the tail in a model folder.
pub const TAIL_FILE: &str = "backbone_tail.safetensors";
/// `format` metadata value of the f32 layout.
pub const TAIL_FORMAT: &str = "gravcal-backbone-tail-1";
/// `format` metadata value of the f16-difference layout (see the module docs).
pub const TAIL_FORMAT_F16_DELTA: &str = "gravcal-backbone-tail-2";

/// Why a tail could not be read or used.
#[derive(Debug, thiserror::Error)]
pub enum TailError {
    #[error("{path}: {message}")]
    Invalid { path: PathBuf, message: String },
    #[error("backbone tail from block {first_block}: the network has {count} blocks")]
    FirstBlock { first_block: usize, count: usize },
}

fn invalid(path: &Path, message: impl Into<String>) -> TailError {
    TailError::Invalid {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

/// Blocks `first_block..` and the head convolution of an EfficientNet-Lite.
#[derive(Debug, Clone, PartialEq)]
pub struct BackboneTail {
    /// Index of the first block of the tail (its input is the activation after block
    /// `first_block − 1`, what `gravcal dataset build --features-at` caches).
    pub first_block: usize,
    pub blocks: Vec<Block>,
    pub head: Conv,
    /// The spatial neck (flattened, not pooled), if any.
    pub neck: Option<Conv>,
}

/// Name of the neck layer.
pub const NECK_NAME: &str = "neck";

impl BackboneTail {
    /// The tail of `net` from `first_block` (a copy of its weights).
    pub fn of(net: &EfficientNetLite, first_block: usize) -> Result<Self, TailError> {
        if first_block == 0 || first_block >= net.blocks.len() {
            return Err(TailError::FirstBlock {
                first_block,
                count: net.blocks.len(),
            });
        }
        Ok(BackboneTail {
            first_block,
            blocks: net.blocks[first_block..].to_vec(),
            head: net.head.clone(),
            neck: None,
        })
    }

    /// Every convolution, in order.
    pub fn convs(&self) -> Vec<&Conv> {
        let mut v = Vec::new();
        for b in &self.blocks {
            v.extend(b.expand.as_ref());
            v.push(&b.depthwise);
            v.push(&b.project);
        }
        v.push(&self.head);
        v.extend(self.neck.as_ref());
        v
    }

    /// Every convolution, in order, mutable.
    pub fn convs_mut(&mut self) -> Vec<&mut Conv> {
        let mut v = Vec::new();
        for b in &mut self.blocks {
            v.extend(b.expand.as_mut());
            v.push(&mut b.depthwise);
            v.push(&mut b.project);
        }
        v.push(&mut self.head);
        v.extend(self.neck.as_mut());
        v
    }

    /// The export options of the full graph with this tail: the feature output only (the
    /// ImageNet classifier no longer matches a fine-tuned head convolution), and with a neck,
    /// the neck and flattening in place of global pooling.
    pub fn export_options(&self) -> ExportOptions {
        ExportOptions {
            logits: false,
            neck: self.neck.iter().cloned().collect(),
            pooling: if self.neck.is_some() {
                Pooling::Flatten
            } else {
                Pooling::Global
            },
            ..ExportOptions::default()
        }
    }

    /// A zero-initialised neck `head channels → k` (ReLU6), to be given trained weights.
    pub fn empty_neck(&self, k: usize) -> Conv {
        Conv {
            name: NECK_NAME.into(),
            in_ch: self.head.out_ch,
            out_ch: k,
            groups: 1,
            kernel: 1,
            stride: 1,
            weight: vec![0.0; k * self.head.out_ch],
            bias: vec![0.0; k],
            relu6: true,
        }
    }

    /// Number of weights and biases.
    pub fn parameters(&self) -> usize {
        self.convs()
            .iter()
            .map(|c| c.weight.len() + c.bias.len())
            .sum()
    }

    /// The pooled feature of the tail on the activation `x` that enters block `first_block`
    /// (the direct reference forward pass of [`super::efficientnet`]).
    pub fn forward_reference(&self, x: &Activation) -> Vec<f32> {
        let mut x = x.clone();
        for b in &self.blocks {
            x = block_reference(&x, b);
        }
        match &self.neck {
            Some(n) => conv_reference(&conv_reference(&x, &self.head), n).data,
            None => pooled_head_reference(&x, &self.head),
        }
    }

    /// `net` with this tail in place of its own (same layer shapes required).
    pub fn apply_to(&self, net: &EfficientNetLite) -> Result<EfficientNetLite, TailError> {
        let base = BackboneTail::of(net, self.first_block)?;
        let mut out = net.clone();
        for (a, b) in base.convs().iter().zip(self.convs()) {
            if a.name != b.name
                || a.weight.len() != b.weight.len()
                || a.bias.len() != b.bias.len()
                || (a.in_ch, a.out_ch, a.groups, a.kernel, a.stride, a.relu6)
                    != (b.in_ch, b.out_ch, b.groups, b.kernel, b.stride, b.relu6)
            {
                return Err(invalid(
                    Path::new(&b.name),
                    format!(
                        "layer `{}` does not match the backbone's `{}`",
                        b.name, a.name
                    ),
                ));
            }
        }
        out.blocks.truncate(self.first_block);
        out.blocks.extend(self.blocks.iter().cloned());
        out.head = self.head.clone();
        Ok(out)
    }

    /// The safetensors bytes, f32 ([`TAIL_FORMAT`]).
    pub fn to_safetensors(&self) -> Result<Vec<u8>, TailError> {
        self.serialize(TAIL_FORMAT, Dtype::F32, |_, v| {
            v.iter().flat_map(|x| x.to_le_bytes()).collect()
        })
    }

    /// The safetensors bytes as f16 differences to the tail of `net`, the pinned checkpoint
    /// ([`TAIL_FORMAT_F16_DELTA`]). Reading them back onto `net` gives
    /// [`BackboneTail::rounded_f16_delta`], not `self` exactly.
    pub fn to_safetensors_f16_delta(&self, net: &EfficientNetLite) -> Result<Vec<u8>, TailError> {
        let base = self.base_in(net)?;
        for (i, c) in self.convs().into_iter().enumerate() {
            let values = c.weight.iter().chain(&c.bias);
            if values
                .zip(base.conv_values(i))
                .any(|(x, b)| !half::f16::from_f32(x - b).is_finite())
            {
                return Err(invalid(
                    Path::new(&c.name),
                    format!(
                        "layer `{}` differs from the checkpoint by more than f16 holds",
                        c.name
                    ),
                ));
            }
        }
        self.serialize(TAIL_FORMAT_F16_DELTA, Dtype::F16, |i, v| {
            let b = base.conv_values(i);
            v.iter()
                .zip(b)
                .flat_map(|(x, b)| half::f16::from_f32(x - b).to_le_bytes())
                .collect()
        })
    }

    /// What [`BackboneTail::to_safetensors_f16_delta`] stores, read back: every weight `w` as
    /// `base + f32(f16(w − base))` with `base` the same weight of `net`'s tail.
    pub fn rounded_f16_delta(&self, net: &EfficientNetLite) -> Result<Self, TailError> {
        let base = self.base_in(net)?;
        let mut out = self.clone();
        for (i, c) in out.convs_mut().into_iter().enumerate() {
            let (bw, bb) = base.conv_pair(i);
            for (v, b) in c.weight.iter_mut().zip(bw).chain(c.bias.iter_mut().zip(bb)) {
                *v = b + half::f16::from_f32(*v - b).to_f32();
            }
        }
        Ok(out)
    }

    /// The tail of `net` with this tail's structure (and a zero neck where this has one),
    /// checked to match layer by layer.
    fn base_in(&self, net: &EfficientNetLite) -> Result<Self, TailError> {
        let mut base = BackboneTail::of(net, self.first_block)?;
        if let Some(n) = &self.neck {
            base.neck = Some(base.empty_neck(n.out_ch));
        }
        for (a, b) in base.convs().iter().zip(self.convs()) {
            if a.name != b.name || a.weight.len() != b.weight.len() || a.bias.len() != b.bias.len()
            {
                return Err(invalid(
                    Path::new(&b.name),
                    format!(
                        "layer `{}` does not match the backbone's `{}`",
                        b.name, a.name
                    ),
                ));
            }
        }
        Ok(base)
    }

    /// Weights then bias of conv `i` (in [`BackboneTail::convs`] order), as one sequence.
    fn conv_values(&self, i: usize) -> impl Iterator<Item = f32> + '_ {
        let (w, b) = self.conv_pair(i);
        w.iter().chain(b).copied()
    }

    fn conv_pair(&self, i: usize) -> (&[f32], &[f32]) {
        let c = self.convs()[i];
        (&c.weight, &c.bias)
    }

    /// Writes every conv's weight and bias as tensors; `encode(i, values)` gives the bytes of
    /// conv `i`'s weights followed by its bias, in `dtype`.
    fn serialize(
        &self,
        format: &str,
        dtype: Dtype,
        encode: impl Fn(usize, &[f32]) -> Vec<u8>,
    ) -> Result<Vec<u8>, TailError> {
        let width = dtype.bitsize() / 8;
        let mut bufs: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
        for (i, c) in self.convs().into_iter().enumerate() {
            let shape = vec![c.out_ch, c.in_ch / c.groups, c.kernel, c.kernel];
            let values: Vec<f32> = c.weight.iter().chain(&c.bias).copied().collect();
            let mut bytes = encode(i, &values);
            let b = bytes.split_off(c.weight.len() * width);
            bufs.push((format!("{}.weight", c.name), shape, bytes));
            bufs.push((format!("{}.bias", c.name), vec![c.out_ch], b));
        }
        let mut meta_entries = vec![
            ("format".to_string(), format.to_string()),
            ("first_block".to_string(), self.first_block.to_string()),
        ];
        if let Some(n) = &self.neck {
            meta_entries.push(("neck_channels".to_string(), n.out_ch.to_string()));
        }
        let mut views = Vec::new();
        for (name, shape, bytes) in &bufs {
            let v = TensorView::new(dtype, shape.clone(), bytes)
                .map_err(|e| invalid(Path::new(name), e.to_string()))?;
            views.push((name.as_str(), v));
        }
        let meta: HashMap<String, String> = meta_entries.into_iter().collect();
        let bytes = safetensors::serialize(views, Some(meta))
            .map_err(|e| invalid(Path::new("tail"), e.to_string()))?;
        sorted_metadata(bytes).map_err(|e| invalid(Path::new("tail"), e))
    }

    /// Reads a tail written by [`BackboneTail::to_safetensors`] or
    /// [`BackboneTail::to_safetensors_f16_delta`] onto the layer structure of `net` (names,
    /// shapes, strides, activations come from `net`; the file must hold every weight of the
    /// tail, finite, with the right shape and dtype). `path` names the file in errors.
    pub fn from_safetensors(
        bytes: &[u8],
        net: &EfficientNetLite,
        path: &Path,
    ) -> Result<Self, TailError> {
        let (_, meta) =
            SafeTensors::read_metadata(bytes).map_err(|e| invalid(path, e.to_string()))?;
        let meta = meta.metadata().clone().unwrap_or_default();
        let delta = match meta.get("format").map(String::as_str) {
            Some(TAIL_FORMAT) => false,
            Some(TAIL_FORMAT_F16_DELTA) => true,
            _ => {
                return Err(invalid(
                    path,
                    format!(
                        "metadata `format` is not `{TAIL_FORMAT}` or `{TAIL_FORMAT_F16_DELTA}`"
                    ),
                ));
            }
        };
        let first_block: usize = meta
            .get("first_block")
            .and_then(|s| s.parse().ok())
            .ok_or_else(|| invalid(path, "metadata `first_block` is missing or not a number"))?;
        let st = SafeTensors::deserialize(bytes).map_err(|e| invalid(path, e.to_string()))?;
        let mut tail = BackboneTail::of(net, first_block)?;
        if let Some(k) = meta.get("neck_channels") {
            let k: usize = k
                .parse()
                .ok()
                .filter(|k| (1..=MAX_NECK_CHANNELS).contains(k))
                .ok_or_else(|| {
                    invalid(
                        path,
                        format!("metadata `neck_channels` `{k}`: expected 1..={MAX_NECK_CHANNELS}"),
                    )
                })?;
            tail.neck = Some(tail.empty_neck(k));
        }
        let dtype = if delta { Dtype::F16 } else { Dtype::F32 };
        for c in tail.convs_mut() {
            let shape = [c.out_ch, c.in_ch / c.groups, c.kernel, c.kernel];
            let w = read_tensor(&st, &format!("{}.weight", c.name), &shape, dtype, path)?;
            let b = read_tensor(&st, &format!("{}.bias", c.name), &[c.out_ch], dtype, path)?;
            if delta {
                c.weight.iter_mut().zip(w).for_each(|(v, d)| *v += d);
                c.bias.iter_mut().zip(b).for_each(|(v, d)| *v += d);
            } else {
                (c.weight, c.bias) = (w, b);
            }
        }
        if st.len() != 2 * tail.convs().len() {
            return Err(invalid(
                path,
                format!("{} tensors, expected {}", st.len(), 2 * tail.convs().len()),
            ));
        }
        Ok(tail)
    }
}

/// `bytes` (a safetensors file) with the keys of its `__metadata__` in sorted order, so that
/// the same tail always gives the same bytes: the safetensors writer takes the metadata as a
/// `HashMap` and writes it in that map's (per-process random) iteration order. Reordering keys
/// keeps the header's length, so the tensor data and offsets are untouched.
fn sorted_metadata(mut bytes: Vec<u8>) -> Result<Vec<u8>, String> {
    let len = bytes
        .get(..8)
        .map(|b| u64::from_le_bytes(b.try_into().unwrap_or_default()) as usize)
        .filter(|&n| 8 + n <= bytes.len())
        .ok_or("safetensors header length out of range")?;
    let header = &bytes[8..8 + len];
    let mut json: serde_json::Map<String, serde_json::Value> =
        serde_json::from_slice(header).map_err(|e| format!("safetensors header: {e}"))?;
    if let Some(serde_json::Value::Object(meta)) = json.get_mut("__metadata__") {
        meta.sort_keys();
    }
    let mut text = serde_json::to_vec(&json).map_err(|e| e.to_string())?;
    if text.len() > len {
        return Err("safetensors header grew when sorting its metadata".into());
    }
    text.resize(len, b' ');
    bytes[8..8 + len].copy_from_slice(&text);
    Ok(bytes)
}

/// The values of tensor `name`, which must have `shape` and `dtype` (F32 or F16) and be finite.
fn read_tensor(
    st: &SafeTensors<'_>,
    name: &str,
    shape: &[usize],
    dtype: Dtype,
    path: &Path,
) -> Result<Vec<f32>, TailError> {
    let t = st
        .tensor(name)
        .map_err(|_| invalid(path, format!("tensor `{name}` is missing")))?;
    if t.dtype() != dtype || t.shape() != shape {
        return Err(invalid(
            path,
            format!(
                "tensor `{name}` is {:?} {:?}, expected {dtype:?} {shape:?}",
                t.dtype(),
                t.shape()
            ),
        ));
    }
    let v = if dtype == Dtype::F16 {
        t.data()
            .chunks_exact(2)
            .map(|b| half::f16::from_le_bytes([b[0], b[1]]).to_f32())
            .collect()
    } else {
        f32_from_le(t.data())
    };
    if !v.iter().all(|x: &f32| x.is_finite()) {
        return Err(invalid(
            path,
            format!("tensor `{name}` has non-finite values"),
        ));
    }
    Ok(v)
}

/// Little-endian f32 values of a tensor's bytes (a trailing partial value is ignored).
pub fn f32_from_le(data: &[u8]) -> Vec<f32> {
    data.chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect()
}
