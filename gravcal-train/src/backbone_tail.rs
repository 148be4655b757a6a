//! The trainable backbone tail in burn: the last stride-1 MBConv blocks and the 1×1 head
//! convolution of EfficientNet-Lite0, started from the pinned ImageNet weights (BatchNorm
//! folded, i.e. frozen in inference mode) and fine-tuned with the heads (the paper's recipe,
//! section 5). Its input is the cached activation after block `first_block − 1`
//! (`gravcal dataset build --features-at`), its output the globally pooled feature.
//!
//! Layout is channels-last (`[B, H, W, C]`): every 1×1 convolution is then one matrix product
//! (a burn [`Linear`] with weight `[C_in, C_out]`), and the depthwise convolution is a sum of
//! `k²` shifted slices times per-channel weights. Only stride-1 blocks are supported (blocks 12
//! to 15 of Lite0), where TF "same" padding is symmetric `k / 2`.
//!
//! [`TailModel::from_host`] and [`TailModel::to_host`] copy weights from and to
//! [`gravcal_host::backbone::finetuned_tail::BackboneTail`], which writes them into the
//! backbone ONNX.

use crate::dense::{linear_from_rows, linear_to_rows};
use crate::error::TrainError;
use burn::module::Param;
use burn::nn::Linear;
use burn::prelude::*;
use burn::tensor::TensorData;
use gravcal_host::backbone::assets::Assets;
use gravcal_host::backbone::efficientnet::{Conv, EfficientNetLite};
use gravcal_host::backbone::finetuned_tail::BackboneTail;
use gravcal_host::backbone::onnx_writer::{efficientnet_to_onnx, encode};
use gravcal_host::heads_blob::SplitMix64;

/// A depthwise `k×k` convolution, stride 1, zero padding `k / 2`, channels-last.
#[derive(Module, Debug)]
pub struct Depthwise {
    /// `[k·k, C]`: tap `(dy, dx)` at row `dy·k + dx`.
    pub weight: Param<Tensor<2>>,
    /// `[C]`.
    pub bias: Param<Tensor<1>>,
}

impl Depthwise {
    fn kernel(&self) -> usize {
        let [kk, _] = self.weight.val().dims();
        (kk as f64).sqrt().round() as usize
    }

    /// `x` `[B, H, W, C]` → `[B, H, W, C]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let [b, h, w, c] = x.dims();
        let k = self.kernel();
        let p = k / 2;
        let device = x.device();
        let zrow = Tensor::<4>::zeros([b, p, w, c], &device);
        let x = Tensor::cat(vec![zrow.clone(), x, zrow], 1);
        let zcol = Tensor::<4>::zeros([b, h + 2 * p, p, c], &device);
        let x = Tensor::cat(vec![zcol.clone(), x, zcol], 2);
        let wt = self.weight.val();
        let mut acc: Option<Tensor<4>> = None;
        for dy in 0..k {
            for dx in 0..k {
                let tap = wt
                    .clone()
                    .slice([dy * k + dx..dy * k + dx + 1, 0..c])
                    .reshape([1, 1, 1, c]);
                let term = x.clone().slice([0..b, dy..dy + h, dx..dx + w, 0..c]) * tap;
                acc = Some(match acc {
                    Some(a) => a + term,
                    None => term,
                });
            }
        }
        let bias = self.bias.val().reshape([1, 1, 1, c]);
        match acc {
            Some(a) => a + bias,
            None => bias.expand([b, h, w, c]),
        }
    }
}

/// One MBConv block (no squeeze-excitation): expand 1×1 + ReLU6, depthwise + ReLU6, project
/// 1×1, residual when the shapes allow.
#[derive(Module, Debug)]
pub struct TailBlock {
    /// 1×1 expansion (absent when the expansion ratio is 1).
    pub expand: Option<Linear>,
    /// Depthwise.
    pub depthwise: Depthwise,
    /// 1×1 projection.
    pub project: Linear,
    /// Residual add.
    #[module(skip)]
    pub residual: bool,
}

fn relu6(x: Tensor<4>) -> Tensor<4> {
    x.clamp(0.0, 6.0)
}

impl TailBlock {
    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let input = x.clone();
        let mut y = x;
        if let Some(e) = &self.expand {
            y = relu6(e.forward(y));
        }
        y = relu6(self.depthwise.forward(y));
        y = self.project.forward(y);
        if self.residual { y + input } else { y }
    }
}

/// The tail: blocks, the head convolution (+ ReLU6) and global average pooling, or, with a
/// spatial neck, the neck (+ ReLU6) and flattening in `C, H, W` order (as the ONNX graph).
#[derive(Module, Debug)]
pub struct TailModel {
    /// MBConv blocks `first_block..`.
    pub blocks: Vec<TailBlock>,
    /// The 1×1 head convolution to the feature width.
    pub head: Linear,
    /// The spatial neck.
    pub neck: Option<Linear>,
}

/// A 1×1 convolution `[out, in, 1, 1]` as a [`Linear`] (the host's rows are its weight rows).
fn pointwise(c: &Conv, device: &Device) -> Linear {
    linear_from_rows(c.in_ch, c.out_ch, &c.weight, &c.bias, device)
}

fn depthwise(c: &Conv, device: &Device) -> Depthwise {
    let kk = c.kernel * c.kernel;
    // Host layout [C, 1, k, k] → [k·k, C].
    let mut w = vec![0.0f32; kk * c.out_ch];
    for ch in 0..c.out_ch {
        for t in 0..kk {
            w[t * c.out_ch + ch] = c.weight[ch * kk + t];
        }
    }
    Depthwise {
        weight: Param::from_tensor(Tensor::from_data(
            TensorData::new(w, [kk, c.out_ch]),
            device,
        )),
        bias: Param::from_tensor(Tensor::from_data(
            TensorData::new(c.bias.clone(), [c.out_ch]),
            device,
        )),
    }
}

fn to_vec(t: Tensor<2>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().unwrap_or_default()
}

impl TailModel {
    /// The trainable copy of a host tail. Refuses strided blocks and kernels other than odd
    /// squares (not in Lite0's stride-1 blocks).
    pub fn from_host(tail: &BackboneTail, device: &Device) -> Result<Self, TrainError> {
        let mut blocks = Vec::new();
        for (i, b) in tail.blocks.iter().enumerate() {
            let dw = &b.depthwise;
            if dw.stride != 1 || dw.kernel % 2 == 0 || dw.groups != dw.in_ch {
                return Err(TrainError::Config(format!(
                    "block {} of the backbone has stride {} (kernel {}): fine-tuning supports \
                     tails of stride-1 blocks only (Lite0: --features-at 11 to 14)",
                    tail.first_block + i,
                    dw.stride,
                    dw.kernel
                )));
            }
            blocks.push(TailBlock {
                expand: b.expand.as_ref().map(|e| pointwise(e, device)),
                depthwise: depthwise(dw, device),
                project: pointwise(&b.project, device),
                residual: b.residual,
            });
        }
        Ok(TailModel {
            blocks,
            head: pointwise(&tail.head, device),
            neck: tail.neck.as_ref().map(|n| pointwise(n, device)),
        })
    }

    /// The weights back in the host's layout, onto the structure of `base` (the tail they
    /// started from).
    pub fn to_host(&self, base: &BackboneTail) -> BackboneTail {
        let mut out = base.clone();
        let put = |c: &mut Conv, l: &Linear| (c.weight, c.bias) = linear_to_rows(l);
        for (hb, tb) in out.blocks.iter_mut().zip(&self.blocks) {
            if let (Some(c), Some(l)) = (hb.expand.as_mut(), tb.expand.as_ref()) {
                put(c, l);
            }
            put(&mut hb.project, &tb.project);
            let dw: &mut Conv = &mut hb.depthwise;
            let kk = dw.kernel * dw.kernel;
            let w = to_vec(tb.depthwise.weight.val());
            for ch in 0..dw.out_ch {
                for t in 0..kk {
                    dw.weight[ch * kk + t] = w.get(t * dw.out_ch + ch).copied().unwrap_or(f32::NAN);
                }
            }
            dw.bias = tb
                .depthwise
                .bias
                .val()
                .into_data()
                .try_to_vec::<f32>()
                .unwrap_or_default();
        }
        put(&mut out.head, &self.head);
        if let (Some(c), Some(l)) = (out.neck.as_mut(), self.neck.as_ref()) {
            put(c, l);
        }
        out
    }

    /// Cached activations `[B, H, W, C]` (channels-last) → pooled features `[B, C_head]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<2> {
        let mut y = x;
        for b in &self.blocks {
            y = b.forward(y);
        }
        let y = relu6(self.head.forward(y));
        match &self.neck {
            Some(n) => {
                let y = relu6(n.forward(y));
                let [b, h, w, c] = y.dims();
                // [B, H, W, C] → [B, C, H, W] → [B, C·H·W], the graph's Flatten order.
                y.permute([0, 3, 1, 2]).reshape([b, c * h * w])
            }
            None => {
                let [b, _, _, c] = y.dims();
                y.mean_dim(1).mean_dim(2).reshape([b, c])
            }
        }
    }
}

/// Whether every weight of a host tail is finite.
pub fn tail_finite(t: &BackboneTail) -> bool {
    t.convs()
        .iter()
        .all(|c| c.weight.iter().chain(&c.bias).all(|v| v.is_finite()))
}

/// The pinned EfficientNet-Lite0 (checkpoint fetched and sha256-checked through the asset
/// cache, BatchNorm folded).
pub fn pinned_lite0() -> Result<EfficientNetLite, TrainError> {
    let backbone = |e: String| TrainError::Config(format!("pinned backbone: {e}"));
    let assets = Assets::from_env().map_err(|e| backbone(e.to_string()))?;
    assets
        .pinned_lite0(&mut |m| eprintln!("{m}"))
        .map_err(|e| backbone(e.to_string()))
}

/// The ONNX bytes of the pinned Lite0 with `tail` swapped in, exactly as
/// [`Assets::ensure_finetuned_backbone`] writes them (so its sha256 is the model's pin).
pub fn finetuned_onnx_bytes(tail: &BackboneTail) -> Result<Vec<u8>, TrainError> {
    let err = |e: String| TrainError::Config(format!("fine-tuned backbone: {e}"));
    let net = tail
        .apply_to(&pinned_lite0()?)
        .map_err(|e| err(e.to_string()))?;
    let model =
        efficientnet_to_onnx(&net, &tail.export_options()).map_err(|e| err(e.to_string()))?;
    Ok(encode(&model))
}

/// A seeded spatial neck `head channels → k` for `tail`: weights uniform in `±√(3/C)` (unit
/// output variance for unit-variance inputs), bias 0.1 so that few units start dead under
/// ReLU6.
pub fn init_neck(tail: &BackboneTail, k: usize, seed: u64) -> Conv {
    let mut n = tail.empty_neck(k);
    let mut rng = SplitMix64(seed ^ 0x6e65_636b);
    let a = (3.0 / n.in_ch as f32).sqrt();
    n.weight.iter_mut().for_each(|w| *w = rng.uniform(a));
    n.bias.iter_mut().for_each(|b| *b = 0.1);
    n
}
