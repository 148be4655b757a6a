//! EfficientNet-Lite as plain Rust data: the architecture, the weights of a checkpoint with
//! BatchNorm folded into each convolution, and a direct (slow, obviously correct) forward
//! pass that the ONNX graph is tested against.
//!
//! EfficientNet-Lite0 is the edge variant of EfficientNet-B0: no squeeze-excitation, ReLU6
//! instead of swish, a stem fixed at 32 channels and a head at 1280, 224×224 input. The
//! weights are TensorFlow's, converted to the `efficientnet_pytorch` key names; padding is
//! therefore TensorFlow's "same" (asymmetric for stride 2: the extra row/column goes at the
//! bottom/right), and BatchNorm uses ε = 1e-3.

use super::torch_checkpoint::{Checkpoint, CheckpointError};

/// BatchNorm ε of the TensorFlow-trained EfficientNets.
pub const BN_EPS: f32 = 1e-3;

/// One stage of MBConv blocks, as in EfficientNet's `blocks_args` strings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StageArgs {
    pub repeats: usize,
    pub kernel: usize,
    pub stride: usize,
    pub expand_ratio: usize,
    pub in_ch: usize,
    pub out_ch: usize,
}

/// The seven stages of EfficientNet-B0 / Lite0 (width and depth multipliers 1.0).
pub const LITE0_STAGES: [StageArgs; 7] = [
    stage(1, 3, 1, 1, 32, 16),
    stage(2, 3, 2, 6, 16, 24),
    stage(2, 5, 2, 6, 24, 40),
    stage(3, 3, 2, 6, 40, 80),
    stage(3, 5, 1, 6, 80, 112),
    stage(4, 5, 2, 6, 112, 192),
    stage(1, 3, 1, 6, 192, 320),
];

const fn stage(
    repeats: usize,
    kernel: usize,
    stride: usize,
    expand_ratio: usize,
    in_ch: usize,
    out_ch: usize,
) -> StageArgs {
    StageArgs {
        repeats,
        kernel,
        stride,
        expand_ratio,
        in_ch,
        out_ch,
    }
}

/// A convolution with its BatchNorm folded in (`weight` scaled per output channel, `bias`
/// holding the BN shift), optionally followed by ReLU6. Square kernel, TF "same" padding.
#[derive(Debug, Clone, PartialEq)]
pub struct Conv {
    /// Name of the layer in the checkpoint (`_blocks.3._expand_conv`), used in the graph.
    pub name: String,
    pub in_ch: usize,
    pub out_ch: usize,
    /// `in_ch` for a depthwise convolution, 1 otherwise.
    pub groups: usize,
    pub kernel: usize,
    pub stride: usize,
    /// `[out_ch, in_ch / groups, kernel, kernel]`, row-major.
    pub weight: Vec<f32>,
    /// `[out_ch]`.
    pub bias: Vec<f32>,
    pub relu6: bool,
}

/// A fully-connected layer, `y = W x + b`, `weight` is `[out, in]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Linear {
    pub name: String,
    pub in_dim: usize,
    pub out_dim: usize,
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
}

/// An MBConv block without squeeze-excitation: optional 1×1 expansion, depthwise k×k,
/// 1×1 projection (no activation), and a residual add when shapes allow.
#[derive(Debug, Clone, PartialEq)]
pub struct Block {
    pub expand: Option<Conv>,
    pub depthwise: Conv,
    pub project: Conv,
    pub residual: bool,
}

/// A whole EfficientNet-Lite, BatchNorm folded.
#[derive(Debug, Clone, PartialEq)]
pub struct EfficientNetLite {
    pub stem: Conv,
    pub blocks: Vec<Block>,
    /// The 1×1 convolution to the feature width (1280), with ReLU6.
    pub head: Conv,
    /// The ImageNet classifier on the pooled feature (`_fc`).
    pub classifier: Linear,
}

/// TensorFlow "same" padding along one axis: `(before, after, output size)`.
pub fn same_padding(input: usize, kernel: usize, stride: usize) -> (usize, usize, usize) {
    let out = input.div_ceil(stride);
    let total = ((out - 1) * stride + kernel).saturating_sub(input);
    (total / 2, total - total / 2, out)
}

/// Folds an inference-mode BatchNorm into the convolution before it: returns the weight
/// scaled by `gamma / sqrt(var + eps)` per output channel (`weight` is `[out, ...]`) and the
/// bias `beta + (bias - mean) * gamma / sqrt(var + eps)`. For the trainer, whose fine-tuned
/// blocks keep BatchNorm frozen, to hand its weights to [`Conv`].
pub fn fold_batchnorm(
    weight: &[f32],
    bias: Option<&[f32]>,
    gamma: &[f32],
    beta: &[f32],
    mean: &[f32],
    var: &[f32],
    eps: f32,
) -> (Vec<f32>, Vec<f32>) {
    let out_ch = gamma.len();
    let per_out = weight.len() / out_ch.max(1);
    let mut w = weight.to_vec();
    let mut b = vec![0.0; out_ch];
    for o in 0..out_ch {
        let scale = gamma[o] / (var[o] + eps).sqrt();
        for v in &mut w[o * per_out..(o + 1) * per_out] {
            *v *= scale;
        }
        let b0 = bias.map_or(0.0, |b| b[o]);
        b[o] = beta[o] + (b0 - mean[o]) * scale;
    }
    (w, b)
}

fn fold_conv(
    ckpt: &Checkpoint,
    conv: &str,
    bn: &str,
    shape: [usize; 4],
    groups: usize,
    stride: usize,
    relu6: bool,
) -> Result<Conv, CheckpointError> {
    let [out_ch, in_per_group, k, _] = shape;
    let w = ckpt.get(&format!("{conv}.weight"), &shape)?;
    let gamma = ckpt.get(&format!("{bn}.weight"), &[out_ch])?;
    let beta = ckpt.get(&format!("{bn}.bias"), &[out_ch])?;
    let mean = ckpt.get(&format!("{bn}.running_mean"), &[out_ch])?;
    let var = ckpt.get(&format!("{bn}.running_var"), &[out_ch])?;
    let (weight, bias) = fold_batchnorm(
        &w.data,
        None,
        &gamma.data,
        &beta.data,
        &mean.data,
        &var.data,
        BN_EPS,
    );
    Ok(Conv {
        name: conv.to_string(),
        in_ch: in_per_group * groups,
        out_ch,
        groups,
        kernel: k,
        stride,
        weight,
        bias,
        relu6,
    })
}

impl EfficientNetLite {
    /// Builds EfficientNet-Lite0 from an `efficientnet_pytorch`-style checkpoint
    /// (`_conv_stem`, `_bn0`, `_blocks.N.*`, `_conv_head`, `_bn1`, `_fc`), folding BatchNorm.
    pub fn lite0_from_checkpoint(ckpt: &Checkpoint) -> Result<Self, CheckpointError> {
        Self::from_checkpoint(ckpt, &LITE0_STAGES, 32, 1280, 1000)
    }

    /// Builds any EfficientNet-Lite from its stage list and stem/head/class widths.
    pub fn from_checkpoint(
        ckpt: &Checkpoint,
        stages: &[StageArgs],
        stem_ch: usize,
        head_ch: usize,
        classes: usize,
    ) -> Result<Self, CheckpointError> {
        let stem = fold_conv(ckpt, "_conv_stem", "_bn0", [stem_ch, 3, 3, 3], 1, 2, true)?;
        let mut blocks = Vec::new();
        for s in stages {
            for r in 0..s.repeats {
                let i = blocks.len();
                let (in_ch, stride) = if r == 0 {
                    (s.in_ch, s.stride)
                } else {
                    (s.out_ch, 1)
                };
                let mid = in_ch * s.expand_ratio;
                let p = format!("_blocks.{i}");
                let expand = if s.expand_ratio != 1 {
                    Some(fold_conv(
                        ckpt,
                        &format!("{p}._expand_conv"),
                        &format!("{p}._bn0"),
                        [mid, in_ch, 1, 1],
                        1,
                        1,
                        true,
                    )?)
                } else {
                    None
                };
                let depthwise = fold_conv(
                    ckpt,
                    &format!("{p}._depthwise_conv"),
                    &format!("{p}._bn1"),
                    [mid, 1, s.kernel, s.kernel],
                    mid,
                    stride,
                    true,
                )?;
                let project = fold_conv(
                    ckpt,
                    &format!("{p}._project_conv"),
                    &format!("{p}._bn2"),
                    [s.out_ch, mid, 1, 1],
                    1,
                    1,
                    false,
                )?;
                blocks.push(Block {
                    expand,
                    depthwise,
                    project,
                    residual: stride == 1 && in_ch == s.out_ch,
                });
            }
        }
        let last = stages.last().map_or(stem_ch, |s| s.out_ch);
        let head = fold_conv(
            ckpt,
            "_conv_head",
            "_bn1",
            [head_ch, last, 1, 1],
            1,
            1,
            true,
        )?;
        let fc_w = ckpt.get("_fc.weight", &[classes, head_ch])?;
        let fc_b = ckpt.get("_fc.bias", &[classes])?;
        Ok(EfficientNetLite {
            stem,
            blocks,
            head,
            classifier: Linear {
                name: "_fc".into(),
                in_dim: head_ch,
                out_dim: classes,
                weight: fc_w.data.clone(),
                bias: fc_b.data.clone(),
            },
        })
    }

    /// Width of the pooled feature.
    pub fn feature_dim(&self) -> usize {
        self.head.out_ch
    }

    /// Direct forward pass of one CHW image (already normalized), for testing:
    /// `(pooled feature, logits)`. Slow: naive loops, no SIMD.
    pub fn forward_reference(&self, image: &[f32], h: usize, w: usize) -> (Vec<f32>, Vec<f32>) {
        let mut x = Activation {
            data: image.to_vec(),
            c: 3,
            h,
            w,
        };
        x = conv_reference(&x, &self.stem);
        for b in &self.blocks {
            x = block_reference(&x, b);
        }
        let feat = pooled_head_reference(&x, &self.head);
        let logits = linear_reference(&feat, &self.classifier);
        (feat, logits)
    }
}

/// One MBConv block of the reference forward pass.
pub fn block_reference(input: &Activation, b: &Block) -> Activation {
    let mut x = input.clone();
    if let Some(e) = &b.expand {
        x = conv_reference(&x, e);
    }
    x = conv_reference(&x, &b.depthwise);
    x = conv_reference(&x, &b.project);
    if b.residual {
        for (a, i) in x.data.iter_mut().zip(&input.data) {
            *a += i;
        }
    }
    x
}

/// The head convolution and global average pooling of the reference forward pass.
pub fn pooled_head_reference(x: &Activation, head: &Conv) -> Vec<f32> {
    let x = conv_reference(x, head);
    let hw = (x.h * x.w) as f32;
    x.data
        .chunks_exact(x.h * x.w)
        .map(|c| c.iter().sum::<f32>() / hw)
        .collect()
}

/// A CHW activation map of the reference forward pass.
#[derive(Debug, Clone)]
pub struct Activation {
    pub data: Vec<f32>,
    pub c: usize,
    pub h: usize,
    pub w: usize,
}

/// Direct convolution with TF "same" padding, folded bias and optional ReLU6.
pub fn conv_reference(x: &Activation, conv: &Conv) -> Activation {
    let (pt, _, oh) = same_padding(x.h, conv.kernel, conv.stride);
    let (pl, _, ow) = same_padding(x.w, conv.kernel, conv.stride);
    let k = conv.kernel;
    let in_per_group = conv.in_ch / conv.groups;
    let out_per_group = conv.out_ch / conv.groups;
    let mut out = vec![0.0f32; conv.out_ch * oh * ow];
    for o in 0..conv.out_ch {
        let g = o / out_per_group;
        for oy in 0..oh {
            for ox in 0..ow {
                let mut acc = conv.bias[o];
                for ic in 0..in_per_group {
                    let c = g * in_per_group + ic;
                    for ky in 0..k {
                        let iy = (oy * conv.stride + ky) as isize - pt as isize;
                        if iy < 0 || iy >= x.h as isize {
                            continue;
                        }
                        for kx in 0..k {
                            let ix = (ox * conv.stride + kx) as isize - pl as isize;
                            if ix < 0 || ix >= x.w as isize {
                                continue;
                            }
                            let wv = conv.weight[((o * in_per_group + ic) * k + ky) * k + kx];
                            acc += wv * x.data[(c * x.h + iy as usize) * x.w + ix as usize];
                        }
                    }
                }
                if conv.relu6 {
                    acc = acc.clamp(0.0, 6.0);
                }
                out[(o * oh + oy) * ow + ox] = acc;
            }
        }
    }
    Activation {
        data: out,
        c: conv.out_ch,
        h: oh,
        w: ow,
    }
}

/// `W x + b`.
pub fn linear_reference(x: &[f32], l: &Linear) -> Vec<f32> {
    (0..l.out_dim)
        .map(|o| {
            l.bias[o]
                + l.weight[o * l.in_dim..(o + 1) * l.in_dim]
                    .iter()
                    .zip(x)
                    .map(|(a, b)| a * b)
                    .sum::<f32>()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_padding_matches_tensorflow() {
        // 224, k3, s2 → 112 outputs, one extra column at the end.
        assert_eq!(same_padding(224, 3, 2), (0, 1, 112));
        assert_eq!(same_padding(112, 3, 1), (1, 1, 112));
        assert_eq!(same_padding(28, 5, 2), (1, 2, 14));
        assert_eq!(same_padding(7, 1, 1), (0, 0, 7));
    }

    #[test]
    fn lite0_has_sixteen_blocks() {
        let n: usize = LITE0_STAGES.iter().map(|s| s.repeats).sum();
        assert_eq!(n, 16);
    }
}
