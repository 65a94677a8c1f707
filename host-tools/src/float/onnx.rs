//! The float model as a standard ONNX graph (opset 17), for users of
//! onnxruntime, netron, TensorRT and vendor converters.
//!
//! One input, `raster`: F32 `[batch, 8, 64, 64]`, the raster / 127 (as
//! `weights/MODEL.md` says); one output, `eom_steps`: F32 `[batch, 64, 64]`,
//! the earliest occupancy in steps of 0.1 s, `min(31 · sigmoid(head), 30)`
//! with the known-occupied cells (not drivable, or occupied now by the prior
//! channel) set to 0 inside the graph, exactly as `eomap eval --float`
//! computes it. For a distributional head (`--head cdf`) the output is its
//! decision at the trade-off the weights record: the bins' sigmoids, their
//! running maximum and the first step of the largest `λ · k − c_k`
//! (`ArgMax`), as `float::model::cdf_steps`. Convolutions keep their names (`enc1a`, ...), their weights
//! the safetensors names (`enc1a.weight`, `enc1a.bias`).
//!
//! The protobuf messages are the subset of `onnx.proto` this export writes,
//! with the field numbers of the ONNX IR (version 8), encoded by `prost`.

use crate::float::model::{FloatModel, HeadKind, CDF_BINS};
use anyhow::{Context, Result};
use eomap::arch::{LayerKind, INPUT, LAYERS, NONE};
use eomap::channel;
use eomap::geometry::{GRID, T};
use eomap::ops::head::HEAD_SCALE;
use prost::Message;

/// The ONNX opset the graph uses.
pub const OPSET: i64 = 17;
/// Name of the graph's input.
pub const INPUT_NAME: &str = "raster";
/// Name of the graph's output.
pub const OUTPUT_NAME: &str = "eom_steps";

#[derive(Clone, PartialEq, Message)]
struct ModelProto {
    #[prost(int64, tag = "1")]
    ir_version: i64,
    #[prost(string, tag = "2")]
    producer_name: String,
    #[prost(string, tag = "3")]
    producer_version: String,
    #[prost(string, tag = "6")]
    doc_string: String,
    #[prost(message, optional, tag = "7")]
    graph: Option<GraphProto>,
    #[prost(message, repeated, tag = "8")]
    opset_import: Vec<OperatorSetIdProto>,
}

#[derive(Clone, PartialEq, Message)]
struct OperatorSetIdProto {
    #[prost(string, tag = "1")]
    domain: String,
    #[prost(int64, tag = "2")]
    version: i64,
}

#[derive(Clone, PartialEq, Message)]
struct GraphProto {
    #[prost(message, repeated, tag = "1")]
    node: Vec<NodeProto>,
    #[prost(string, tag = "2")]
    name: String,
    #[prost(message, repeated, tag = "5")]
    initializer: Vec<TensorProto>,
    #[prost(message, repeated, tag = "11")]
    input: Vec<ValueInfoProto>,
    #[prost(message, repeated, tag = "12")]
    output: Vec<ValueInfoProto>,
}

#[derive(Clone, PartialEq, Message)]
struct NodeProto {
    #[prost(string, repeated, tag = "1")]
    input: Vec<String>,
    #[prost(string, repeated, tag = "2")]
    output: Vec<String>,
    #[prost(string, tag = "3")]
    name: String,
    #[prost(string, tag = "4")]
    op_type: String,
    #[prost(message, repeated, tag = "5")]
    attribute: Vec<AttributeProto>,
}

#[derive(Clone, PartialEq, Message)]
struct AttributeProto {
    #[prost(string, tag = "1")]
    name: String,
    #[prost(float, tag = "2")]
    f: f32,
    #[prost(int64, tag = "3")]
    i: i64,
    #[prost(bytes = "vec", tag = "4")]
    s: Vec<u8>,
    #[prost(int64, repeated, tag = "8")]
    ints: Vec<i64>,
    #[prost(int32, tag = "20")]
    r#type: i32,
}

#[derive(Clone, PartialEq, Message)]
struct TensorProto {
    #[prost(int64, repeated, tag = "1")]
    dims: Vec<i64>,
    #[prost(int32, tag = "2")]
    data_type: i32,
    #[prost(string, tag = "8")]
    name: String,
    #[prost(bytes = "vec", tag = "9")]
    raw_data: Vec<u8>,
}

#[derive(Clone, PartialEq, Message)]
struct ValueInfoProto {
    #[prost(string, tag = "1")]
    name: String,
    #[prost(message, optional, tag = "2")]
    r#type: Option<TypeProto>,
}

#[derive(Clone, PartialEq, Message)]
struct TypeProto {
    #[prost(message, optional, tag = "1")]
    tensor_type: Option<TensorTypeProto>,
}

#[derive(Clone, PartialEq, Message)]
struct TensorTypeProto {
    #[prost(int32, tag = "1")]
    elem_type: i32,
    #[prost(message, optional, tag = "2")]
    shape: Option<TensorShapeProto>,
}

#[derive(Clone, PartialEq, Message)]
struct TensorShapeProto {
    #[prost(message, repeated, tag = "1")]
    dim: Vec<Dimension>,
}

#[derive(Clone, PartialEq, Message)]
struct Dimension {
    #[prost(int64, optional, tag = "1")]
    dim_value: Option<i64>,
    #[prost(string, optional, tag = "2")]
    dim_param: Option<String>,
}

/// `TensorProto.DataType` values used here.
const FLOAT: i32 = 1;
const INT64: i32 = 7;
/// `AttributeProto.AttributeType` values used here.
const ATTR_INT: i32 = 2;
const ATTR_STRING: i32 = 3;
const ATTR_INTS: i32 = 7;

fn ints(name: &str, v: &[i64]) -> AttributeProto {
    AttributeProto {
        name: name.into(),
        ints: v.to_vec(),
        r#type: ATTR_INTS,
        ..Default::default()
    }
}

fn int(name: &str, v: i64) -> AttributeProto {
    AttributeProto {
        name: name.into(),
        i: v,
        r#type: ATTR_INT,
        ..Default::default()
    }
}

fn string(name: &str, v: &str) -> AttributeProto {
    AttributeProto {
        name: name.into(),
        s: v.as_bytes().to_vec(),
        r#type: ATTR_STRING,
        ..Default::default()
    }
}

fn value_info(name: &str, dims: &[Dimension]) -> ValueInfoProto {
    ValueInfoProto {
        name: name.into(),
        r#type: Some(TypeProto {
            tensor_type: Some(TensorTypeProto {
                elem_type: FLOAT,
                shape: Some(TensorShapeProto { dim: dims.to_vec() }),
            }),
        }),
    }
}

fn fixed(n: usize) -> Dimension {
    Dimension {
        dim_value: Some(n as i64),
        dim_param: None,
    }
}

fn batch() -> Dimension {
    Dimension {
        dim_value: None,
        dim_param: Some("batch".into()),
    }
}

/// Nodes and initializers as the graph is built.
#[derive(Default)]
struct Builder {
    nodes: Vec<NodeProto>,
    initializers: Vec<TensorProto>,
}

impl Builder {
    fn node(&mut self, op: &str, name: &str, inputs: &[&str], attributes: Vec<AttributeProto>) -> String {
        let output = format!("{name}:out");
        self.nodes.push(NodeProto {
            input: inputs.iter().map(|s| s.to_string()).collect(),
            output: vec![output.clone()],
            name: name.into(),
            op_type: op.into(),
            attribute: attributes,
        });
        output
    }

    fn floats(&mut self, name: &str, dims: &[usize], values: &[f32]) -> String {
        self.initializers.push(TensorProto {
            dims: dims.iter().map(|&d| d as i64).collect(),
            data_type: FLOAT,
            name: name.into(),
            raw_data: values.iter().flat_map(|v| v.to_le_bytes()).collect(),
        });
        name.into()
    }

    fn int64s(&mut self, name: &str, values: &[i64]) -> String {
        self.initializers.push(TensorProto {
            dims: vec![values.len() as i64],
            data_type: INT64,
            name: name.into(),
            raw_data: values.iter().flat_map(|v| v.to_le_bytes()).collect(),
        });
        name.into()
    }
}

/// The model's graph, serialized as an ONNX file's bytes.
/// The head's prior offsets, as `float::model::prior_offsets`: the raster's
/// prior channel one-hot over its steps (`Equal` against each step's
/// value), then a 1x1 convolution by the table, `[bins][T]`.
fn prior_offsets(g: &mut Builder, raster: &str, table: &candle_core::Tensor, axis1: &str) -> Result<String> {
    let from = g.int64s("prior.start", &[channel::PRIOR as i64]);
    let to = g.int64s("prior.end", &[channel::PRIOR as i64 + 1]);
    let prior = g.node("Slice", "prior", &[raster, &from, &to, axis1], vec![]);
    let full = g.floats("prior.full", &[], &[channel::FULL as f32]);
    let scaled = g.node("Mul", "prior.scaled", &[&prior, &full], vec![]);
    let value = g.node("Round", "prior.value", &[&scaled], vec![]);
    let values: Vec<f32> = (0..T).map(|k| channel::prior_value(k) as f32).collect();
    let values = g.floats("prior.step_values", &[1, T, 1, 1], &values);
    let hit = g.node("Equal", "prior.hit", &[&value, &values], vec![]);
    let onehot = g.node("Cast", "prior.onehot", &[&hit], vec![int("to", FLOAT as i64)]);
    let rows: Vec<f32> = table.t()?.contiguous()?.flatten_all()?.to_vec1()?;
    let w = g.floats("head.prior_offsets", &[CDF_BINS, T, 1, 1], &rows);
    Ok(g.node(
        "Conv",
        "prior.offsets",
        &[&onehot, &w],
        vec![ints("kernel_shape", &[1, 1])],
    ))
}

pub fn to_onnx(model: &FloatModel) -> Result<Vec<u8>> {
    let mut g = Builder::default();
    let axis1 = g.int64s("axes_1", &[1]);
    // The network's input: the raster, its prior channel zeroed for a model
    // trained without it (the mask below still reads the raster as it is).
    let raster = INPUT_NAME.to_string();
    let input = if model.prior {
        raster.clone()
    } else {
        let keep: Vec<f32> = (0..channel::COUNT)
            .map(|c| if c == channel::PRIOR { 0.0 } else { 1.0 })
            .collect();
        let keep = g.floats("prior_ablated", &[1, channel::COUNT, 1, 1], &keep);
        g.node("Mul", "input", &[&raster, &keep], vec![])
    };
    let mut outputs: Vec<String> = Vec::with_capacity(LAYERS.len());
    let mut head = None;
    for i in 0..LAYERS.len() {
        let l = &model.layer(i);
        let get = |slot: u8| -> Result<String> {
            match slot {
                INPUT => Ok(input.clone()),
                NONE => anyhow::bail!("layer {} reads no input", l.name),
                j => outputs.get(j as usize).cloned().context("layer order"),
            }
        };
        let a = get(l.inputs[0])?;
        let out = match l.kind {
            LayerKind::Conv | LayerKind::Head => {
                let x = if l.inputs[1] == NONE {
                    a
                } else {
                    let b = get(l.inputs[1])?;
                    g.node("Concat", &format!("{}.concat", l.name), &[&a, &b], vec![int("axis", 1)])
                };
                let (w, b) = model.params[i].as_ref().context("conv without parameters")?;
                let w: Vec<f32> = w.as_tensor().flatten_all()?.to_vec1()?;
                let b: Vec<f32> = b.as_tensor().to_vec1()?;
                let wn = g.floats(
                    &format!("{}.weight", l.name),
                    &[l.out_channels, l.in_channels, l.kernel, l.kernel],
                    &w,
                );
                let bn = g.floats(&format!("{}.bias", l.name), &[l.out_channels], &b);
                let (k, d) = (l.kernel as i64, l.dilation.max(1) as i64);
                let pad = k / 2 * d;
                let y = g.node(
                    "Conv",
                    l.name,
                    &[&x, &wn, &bn],
                    vec![
                        ints("kernel_shape", &[k, k]),
                        ints("dilations", &[d, d]),
                        ints("pads", &[pad, pad, pad, pad]),
                        ints("strides", &[1, 1]),
                    ],
                );
                if l.relu {
                    g.node("Relu", &format!("{}.relu", l.name), &[&y], vec![])
                } else {
                    y
                }
            }
            LayerKind::MaxPool => g.node(
                "MaxPool",
                l.name,
                &[&a],
                vec![ints("kernel_shape", &[2, 2]), ints("strides", &[2, 2])],
            ),
            LayerKind::Upsample => {
                let scales = g.floats(&format!("{}.scales", l.name), &[4], &[1.0, 1.0, 2.0, 2.0]);
                g.node(
                    "Resize",
                    l.name,
                    &[&a, "", &scales],
                    vec![
                        string("mode", "nearest"),
                        string("coordinate_transformation_mode", "asymmetric"),
                        string("nearest_mode", "floor"),
                    ],
                )
            }
            LayerKind::Add => {
                let b = get(l.inputs[1])?;
                g.node("Add", l.name, &[&a, &b], vec![])
            }
            LayerKind::Softmax => {
                // W = softmax over all positions of Σ_c K·Q, as [B, 1, H, W].
                let q = get(l.inputs[1])?;
                let kq = g.node("Mul", &format!("{}.kq", l.name), &[&a, &q], vec![]);
                let logits = g.node(
                    "ReduceSum",
                    &format!("{}.logits", l.name),
                    &[&kq, &axis1],
                    vec![int("keepdims", 1)],
                );
                let shape = g.node("Shape", &format!("{}.shape", l.name), &[&logits], vec![]);
                let flat_shape = g.int64s(&format!("{}.flat", l.name), &[0, -1]);
                let flat = g.node(
                    "Reshape",
                    &format!("{}.flatten", l.name),
                    &[&logits, &flat_shape],
                    vec![],
                );
                let soft = g.node("Softmax", l.name, &[&flat], vec![int("axis", -1)]);
                g.node("Reshape", &format!("{}.unflatten", l.name), &[&soft, &shape], vec![])
            }
            LayerKind::Gate => {
                if model.attention {
                    let w = get(l.inputs[1])?;
                    let fw = g.node("Mul", &format!("{}.weighted", l.name), &[&a, &w], vec![]);
                    g.node("Add", l.name, &[&a, &fw], vec![])
                } else {
                    a
                }
            }
        };
        let out = match (&model.prior_offsets, l.kind) {
            (Some(table), LayerKind::Head) => {
                let offsets = prior_offsets(&mut g, &raster, table.as_tensor(), &axis1)?;
                g.node("Add", "head.with_prior", &[&out, &offsets], vec![])
            }
            _ => out,
        };
        if l.kind == LayerKind::Head {
            head = Some(out.clone());
        }
        outputs.push(out);
    }
    let head = head.context("no head")?;
    let sig = g.node("Sigmoid", "head.sigmoid", &[&head], vec![]);
    let steps = match model.head {
        // min(31 · sigmoid(head), 30), [B, 64, 64].
        HeadKind::Map => {
            let scale = g.floats("head_scale", &[], &[HEAD_SCALE]);
            let horizon = g.floats("horizon", &[], &[T as f32]);
            let scaled = g.node("Mul", "head.scale", &[&sig, &scale], vec![]);
            let steps = g.node("Min", "head.min", &[&scaled, &horizon], vec![]);
            g.node("Squeeze", "head.squeeze", &[&steps, &axis1], vec![])
        }
        // The decision at the model's trade-off, as `model::cdf_of` and `model::cdf_steps`:
        // c_0 = 0, c_(j+1) = max(c_j, sigmoid(bin j)), the first k of the largest λ·k − c_k.
        HeadKind::Cdf { lambda } => {
            let bin = |g: &mut Builder, j: usize| {
                let starts = g.int64s(&format!("cdf.bin{j}.start"), &[j as i64]);
                let ends = g.int64s(&format!("cdf.bin{j}.end"), &[j as i64 + 1]);
                g.node("Slice", &format!("cdf.bin{j}"), &[&sig, &starts, &ends, &axis1], vec![])
            };
            let nothing = g.floats("cdf.zero", &[], &[0.0]);
            let first = bin(&mut g, 0);
            let mut c = vec![g.node("Mul", "cdf.c0", &[&first, &nothing], vec![])];
            for j in 0..CDF_BINS {
                let q = if j == 0 { first.clone() } else { bin(&mut g, j) };
                let next = g.node("Max", &format!("cdf.c{}", j + 1), &[&c[j], &q], vec![]);
                c.push(next);
            }
            let refs: Vec<&str> = c.iter().map(String::as_str).collect();
            let c = g.node("Concat", "cdf.c", &refs, vec![int("axis", 1)]);
            let ks: Vec<f32> = (0..=CDF_BINS).map(|k| (lambda * k as f64) as f32).collect();
            let ks = g.floats("cdf.tradeoff", &[1, CDF_BINS + 1, 1, 1], &ks);
            let score = g.node("Sub", "cdf.score", &[&ks, &c], vec![]);
            let best = g.node(
                "ArgMax",
                "cdf.best",
                &[&score],
                vec![int("axis", 1), int("keepdims", 0), int("select_last_index", 0)],
            );
            g.node("Cast", "cdf.steps", &[&best], vec![int("to", FLOAT as i64)])
        }
    };
    // The known-occupied mask: drivable > 0 and prior < 1 (as eomap::Raster::known_occupied).
    let plane = |g: &mut Builder, c: usize, name: &str| {
        let starts = g.int64s(&format!("{name}.start"), &[c as i64]);
        let ends = g.int64s(&format!("{name}.end"), &[c as i64 + 1]);
        g.node("Slice", name, &[&raster, &starts, &ends, &axis1], vec![])
    };
    let drivable = plane(&mut g, channel::DRIVABLE, "mask.drivable");
    let prior = plane(&mut g, channel::PRIOR, "mask.prior");
    let zero = g.floats("zero", &[], &[0.0]);
    let one = g.floats("one", &[], &[1.0]);
    let on_road = g.node("Greater", "mask.on_road", &[&drivable, &zero], vec![]);
    let not_now = g.node("Less", "mask.not_now", &[&prior, &one], vec![]);
    let free = g.node("And", "mask.free", &[&on_road, &not_now], vec![]);
    let free = g.node("Cast", "mask.cast", &[&free], vec![int("to", FLOAT as i64)]);
    let free = g.node("Squeeze", "mask.squeeze", &[&free, &axis1], vec![]);
    let masked = g.node("Mul", "mask.apply", &[&steps, &free], vec![]);
    g.nodes.push(NodeProto {
        input: vec![masked],
        output: vec![OUTPUT_NAME.into()],
        name: "output".into(),
        op_type: "Identity".into(),
        attribute: vec![],
    });
    let model = ModelProto {
        ir_version: 8,
        producer_name: "eomap".into(),
        producer_version: env!("CARGO_PKG_VERSION").into(),
        doc_string: "Earliest occupancy map (Ren et al., ICCV 2021): raster / 127 in, steps of 0.1 s out".into(),
        graph: Some(GraphProto {
            node: g.nodes,
            name: "eomap".into(),
            initializer: g.initializers,
            input: vec![value_info(
                INPUT_NAME,
                &[batch(), fixed(channel::COUNT), fixed(GRID), fixed(GRID)],
            )],
            output: vec![value_info(OUTPUT_NAME, &[batch(), fixed(GRID), fixed(GRID)])],
        }),
        opset_import: vec![OperatorSetIdProto {
            domain: String::new(),
            version: OPSET,
        }],
    };
    Ok(model.encode_to_vec())
}

/// `eomap export-onnx`.
pub fn export(weights: &std::path::Path, out: &std::path::Path) -> Result<()> {
    let mut pending = crate::io::PendingFile::create(out)?;
    let model = FloatModel::load(weights, &candle_core::Device::Cpu)?;
    let bytes = to_onnx(&model)?;
    pending.set(&bytes)?;
    pending.persist()?;
    println!(
        "{} -> {} ({} bytes, ONNX opset {OPSET}; input `{INPUT_NAME}` [batch, 8, 64, 64], output `{OUTPUT_NAME}` [batch, 64, 64])",
        weights.display(),
        out.display(),
        bytes.len()
    );
    Ok(())
}
