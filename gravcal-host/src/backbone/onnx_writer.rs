//! Writes an [`EfficientNetLite`] as an ONNX model with tract's own protobuf types
//! (`tract_onnx::pb`, serialized by prost), so no Python and no onnx tooling is involved.
//!
//! The graph uses only Conv (with `group` = channels for depthwise, BatchNorm already folded
//! into the weights), Clip(0, 6), Add, GlobalAveragePool, Flatten and Gemm. Padding is
//! written as explicit (possibly asymmetric) `pads` computed for the input size, which is
//! TensorFlow's "same" padding the weights were trained with.
//!
//! The writer is a library function for the trainer too: [`ExportOptions`] adds outputs at
//! chosen blocks (to cache intermediate activations) and extra layers (`neck`) between the
//! head convolution and the pooling, and the trainer may overwrite any block's weights in the
//! [`EfficientNetLite`] before writing it.

use std::path::Path;

use prost::Message;
use tract_onnx::pb;

use super::efficientnet::{Conv, EfficientNetLite, Linear, same_padding};
use crate::atomic::write_atomic;

/// Name of the image input: `[N, 3, H, W]`, N symbolic.
pub const INPUT_NAME: &str = "image";
/// Name of the pooled feature output: `[N, C]`.
pub const FEATURES_NAME: &str = "features";
/// Name of the ImageNet logits output: `[N, 1000]`.
pub const LOGITS_NAME: &str = "logits";

/// How convolutions pad their input.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Padding {
    /// TensorFlow "same": `ceil(in / stride)` outputs, the odd extra row/column of padding
    /// at the bottom/right. What the Lite0 weights were trained with (default).
    #[default]
    TfSame,
    /// PyTorch-style symmetric `kernel / 2` on every side (for comparison only: it shifts
    /// stride-2 layers by half a pixel against the training).
    Symmetric,
}

/// What to put in the graph besides the backbone itself.
#[derive(Debug, Clone, PartialEq)]
pub struct ExportOptions {
    /// Input height and width (224 for the ImageNet weights).
    pub input_hw: (usize, usize),
    /// Convolution padding.
    pub padding: Padding,
    /// Emit the classifier's logits as a second output.
    pub logits: bool,
    /// Block indices (0-based) whose output becomes an extra graph output named `block_{i}`,
    /// shape `[N, C_i, H_i, W_i]`.
    pub block_outputs: Vec<usize>,
    /// Convolutions applied after the head convolution, before pooling (trained layers in
    /// front of the heads). The pooled feature then has the last one's width.
    pub neck: Vec<Conv>,
    /// How the final map becomes the feature vector.
    pub pooling: Pooling,
}

/// How the final `[N, C, H, W]` map becomes the `[N, D]` feature.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Pooling {
    /// Global average pooling, `D = C` (EfficientNet's own).
    #[default]
    Global,
    /// Keep the spatial layout: flatten the map in `C, H, W` order, `D = C·H·W` (a trained
    /// spatial reduction in front of the heads, after a narrow `neck`).
    Flatten,
}

impl Default for ExportOptions {
    fn default() -> Self {
        ExportOptions {
            input_hw: (224, 224),
            padding: Padding::TfSame,
            logits: true,
            block_outputs: Vec::new(),
            neck: Vec::new(),
            pooling: Pooling::Global,
        }
    }
}

/// Why a graph could not be written.
#[derive(Debug, thiserror::Error)]
pub enum OnnxWriteError {
    #[error("block {index} requested as an output, but the network has {count} blocks")]
    NoSuchBlock { index: usize, count: usize },
    #[error("layer `{name}` expects {expected} input channels, gets {found}")]
    Channels {
        name: String,
        expected: usize,
        found: usize,
    },
    #[error("input size {0:?} is too small")]
    InputSize((usize, usize)),
    #[error("cannot write ONNX file: {0}")]
    Io(#[from] std::io::Error),
}

struct GraphBuilder {
    padding: Padding,
    nodes: Vec<pb::NodeProto>,
    initializers: Vec<pb::TensorProto>,
}

fn attr_ints(name: &str, ints: Vec<i64>) -> pb::AttributeProto {
    pb::AttributeProto {
        name: name.into(),
        r#type: pb::attribute_proto::AttributeType::Ints as i32,
        ints,
        ..Default::default()
    }
}

fn attr_int(name: &str, i: i64) -> pb::AttributeProto {
    pb::AttributeProto {
        name: name.into(),
        r#type: pb::attribute_proto::AttributeType::Int as i32,
        i,
        ..Default::default()
    }
}

fn float_tensor(name: &str, dims: &[usize], data: &[f32]) -> pb::TensorProto {
    pb::TensorProto {
        name: name.into(),
        dims: dims.iter().map(|&d| d as i64).collect(),
        data_type: pb::tensor_proto::DataType::Float as i32,
        raw_data: data.iter().flat_map(|v| v.to_le_bytes()).collect(),
        ..Default::default()
    }
}

fn value_info(name: &str, dims: &[Option<usize>]) -> pb::ValueInfoProto {
    use pb::tensor_shape_proto::{Dimension, dimension::Value};
    pb::ValueInfoProto {
        name: name.into(),
        r#type: Some(pb::TypeProto {
            value: Some(pb::type_proto::Value::TensorType(pb::type_proto::Tensor {
                elem_type: pb::tensor_proto::DataType::Float as i32,
                shape: Some(pb::TensorShapeProto {
                    dim: dims
                        .iter()
                        .map(|d| Dimension {
                            value: Some(match d {
                                Some(v) => Value::DimValue(*v as i64),
                                None => Value::DimParam("N".into()),
                            }),
                            ..Default::default()
                        })
                        .collect(),
                }),
            })),
            ..Default::default()
        }),
        ..Default::default()
    }
}

impl GraphBuilder {
    fn node(&mut self, op: &str, name: &str, inputs: &[&str], attrs: Vec<pb::AttributeProto>) {
        self.nodes.push(pb::NodeProto {
            input: inputs.iter().map(|s| s.to_string()).collect(),
            output: vec![name.to_string()],
            name: name.to_string(),
            op_type: op.into(),
            attribute: attrs,
            ..Default::default()
        });
    }

    /// Conv (+ Clip). Returns the output name and spatial size.
    fn conv(
        &mut self,
        input: &str,
        c: usize,
        hw: (usize, usize),
        conv: &Conv,
    ) -> Result<(String, (usize, usize)), OnnxWriteError> {
        if c != conv.in_ch {
            return Err(OnnxWriteError::Channels {
                name: conv.name.clone(),
                expected: conv.in_ch,
                found: c,
            });
        }
        let (mut pt, mut pb_, oh) = same_padding(hw.0, conv.kernel, conv.stride);
        let (mut pl, mut pr, ow) = same_padding(hw.1, conv.kernel, conv.stride);
        if self.padding == Padding::Symmetric {
            let p = conv.kernel / 2;
            (pt, pb_, pl, pr) = (p, p, p, p);
        }
        let wname = format!("{}.weight", conv.name);
        let bname = format!("{}.bias", conv.name);
        self.initializers.push(float_tensor(
            &wname,
            &[
                conv.out_ch,
                conv.in_ch / conv.groups,
                conv.kernel,
                conv.kernel,
            ],
            &conv.weight,
        ));
        self.initializers
            .push(float_tensor(&bname, &[conv.out_ch], &conv.bias));
        let out = conv.name.clone();
        let k = conv.kernel as i64;
        let s = conv.stride as i64;
        self.node(
            "Conv",
            &out,
            &[input, &wname, &bname],
            vec![
                attr_ints("kernel_shape", vec![k, k]),
                attr_ints("strides", vec![s, s]),
                attr_ints("dilations", vec![1, 1]),
                attr_ints("pads", vec![pt as i64, pl as i64, pb_ as i64, pr as i64]),
                attr_int("group", conv.groups as i64),
            ],
        );
        if conv.relu6 {
            let clipped = format!("{}.relu6", conv.name);
            self.node("Clip", &clipped, &[&out, "relu6.min", "relu6.max"], vec![]);
            Ok((clipped, (oh, ow)))
        } else {
            Ok((out, (oh, ow)))
        }
    }

    fn gemm(&mut self, input: &str, l: &Linear) -> String {
        let wname = format!("{}.weight", l.name);
        let bname = format!("{}.bias", l.name);
        self.initializers
            .push(float_tensor(&wname, &[l.out_dim, l.in_dim], &l.weight));
        self.initializers
            .push(float_tensor(&bname, &[l.out_dim], &l.bias));
        let out = l.name.clone();
        self.node(
            "Gemm",
            &out,
            &[input, &wname, &bname],
            vec![attr_int("transB", 1)],
        );
        out
    }
}

/// Builds the ONNX model of `net` with `opts`.
pub fn efficientnet_to_onnx(
    net: &EfficientNetLite,
    opts: &ExportOptions,
) -> Result<pb::ModelProto, OnnxWriteError> {
    if opts.input_hw.0 < 8 || opts.input_hw.1 < 8 {
        return Err(OnnxWriteError::InputSize(opts.input_hw));
    }
    if let Some(&index) = opts.block_outputs.iter().find(|&&i| i >= net.blocks.len()) {
        return Err(OnnxWriteError::NoSuchBlock {
            index,
            count: net.blocks.len(),
        });
    }
    let mut g = GraphBuilder {
        padding: opts.padding,
        nodes: Vec::new(),
        initializers: vec![
            float_tensor("relu6.min", &[], &[0.0]),
            float_tensor("relu6.max", &[], &[6.0]),
        ],
    };
    let mut outputs = Vec::new();
    let (mut x, mut hw) = g.conv(INPUT_NAME, 3, opts.input_hw, &net.stem)?;
    let mut c = net.stem.out_ch;
    for (i, b) in net.blocks.iter().enumerate() {
        let input = x.clone();
        if let Some(e) = &b.expand {
            (x, hw) = g.conv(&x, c, hw, e)?;
            c = e.out_ch;
        }
        (x, hw) = g.conv(&x, c, hw, &b.depthwise)?;
        c = b.depthwise.out_ch;
        (x, hw) = g.conv(&x, c, hw, &b.project)?;
        c = b.project.out_ch;
        if b.residual {
            let sum = format!("_blocks.{i}.add");
            g.node("Add", &sum, &[&x, &input], vec![]);
            x = sum;
        }
        if opts.block_outputs.contains(&i) {
            let name = format!("block_{i}");
            g.node("Identity", &name, &[&x], vec![]);
            outputs.push(value_info(&name, &[None, Some(c), Some(hw.0), Some(hw.1)]));
        }
    }
    (x, hw) = g.conv(&x, c, hw, &net.head)?;
    c = net.head.out_ch;
    for n in &opts.neck {
        (x, hw) = g.conv(&x, c, hw, n)?;
        c = n.out_ch;
    }
    let pooled = match opts.pooling {
        Pooling::Global => {
            g.node("GlobalAveragePool", "pool", &[&x], vec![]);
            "pool".to_string()
        }
        Pooling::Flatten => {
            c *= hw.0 * hw.1;
            x
        }
    };
    g.node(
        "Flatten",
        FEATURES_NAME,
        &[&pooled],
        vec![attr_int("axis", 1)],
    );
    let mut graph_outputs = vec![value_info(FEATURES_NAME, &[None, Some(c)])];
    if opts.logits {
        if net.classifier.in_dim != c {
            return Err(OnnxWriteError::Channels {
                name: net.classifier.name.clone(),
                expected: net.classifier.in_dim,
                found: c,
            });
        }
        let fc = g.gemm(FEATURES_NAME, &net.classifier);
        g.node("Identity", LOGITS_NAME, &[&fc], vec![]);
        graph_outputs.push(value_info(
            LOGITS_NAME,
            &[None, Some(net.classifier.out_dim)],
        ));
    }
    graph_outputs.extend(outputs);
    let graph = pb::GraphProto {
        node: g.nodes,
        name: "efficientnet_lite".into(),
        initializer: g.initializers,
        input: vec![value_info(
            INPUT_NAME,
            &[None, Some(3), Some(opts.input_hw.0), Some(opts.input_hw.1)],
        )],
        output: graph_outputs,
        ..Default::default()
    };
    Ok(pb::ModelProto {
        ir_version: 7,
        opset_import: vec![pb::OperatorSetIdProto {
            domain: String::new(),
            version: 13,
        }],
        producer_name: "gravcal".into(),
        producer_version: env!("CARGO_PKG_VERSION").into(),
        graph: Some(graph),
        ..Default::default()
    })
}

/// Serializes a model to ONNX bytes.
pub fn encode(model: &pb::ModelProto) -> Vec<u8> {
    model.encode_to_vec()
}

/// Writes `net` as an ONNX file, atomically.
pub fn write_efficientnet_onnx(
    net: &EfficientNetLite,
    opts: &ExportOptions,
    path: &Path,
) -> Result<(), OnnxWriteError> {
    let bytes = encode(&efficientnet_to_onnx(net, opts)?);
    write_atomic(path, |w| {
        use std::io::Write;
        w.write_all(&bytes).map_err(OnnxWriteError::Io)
    })
}
