//! The kernel's int8 ops against LiteRT (the TFLite runtime), an
//! implementation this project did not write: `tests/golden/litert.json`
//! holds inputs, quantization parameters and LiteRT's reference-kernel
//! outputs for convolutions (per-channel scales, dilation, ReLU, 1x1),
//! a concatenation feeding a convolution, additions, a max-pool and a
//! nearest 2x resize, made by `scripts/litert_golden.py`. Both the fast
//! paths and the references must give every output value LiteRT gives, run
//! at 8 activation bits (the kernel holds each value in an `i16`).
//!
//! The multipliers are derived here from the scales as TFLite derives them
//! (`double` products of the `float` scales, `QuantizeMultiplier`).

use eomap::ops::{add, conv, pool, upsample, ActivationBits, Layout};
use eomap::quant::quantize_multiplier;
use serde_json::Value;

fn cases() -> Vec<Value> {
    let text = include_str!("golden/litert.json");
    let golden: Value = serde_json::from_str(text).expect("golden vectors are JSON");
    golden["cases"].as_array().expect("cases").clone()
}

fn ints<T: TryFrom<i64>>(v: &Value) -> Vec<T> {
    v.as_array()
        .expect("an array")
        .iter()
        .map(|x| T::try_from(x.as_i64().expect("an integer")).ok().expect("in range"))
        .collect()
}

/// An array of int8 values, each as the `i16` the kernel holds it in.
fn int8s(v: &Value) -> Vec<i16> {
    ints::<i8>(v).into_iter().map(i16::from).collect()
}

fn usize_of(v: &Value) -> usize {
    v.as_u64().expect("a count") as usize
}

/// A tensor's `(scale as f32, zero point)`.
fn quant(v: &Value) -> (f32, i32) {
    (
        v["scale"].as_f64().expect("scale") as f32,
        v["zero_point"].as_i64().expect("zp") as i32,
    )
}

fn run_conv(case: &Value) {
    let name = case["name"].as_str().unwrap();
    let (size, out_c, kernel, dilation) = (
        usize_of(&case["size"]),
        usize_of(&case["out_channels"]),
        usize_of(&case["kernel"]),
        usize_of(&case["dilation"]),
    );
    let parts: Vec<usize> = ints(&case["parts"]);
    let in_c: usize = parts.iter().sum();
    let (in_scale, in_zp) = quant(&case["input"]);
    let (out_scale, out_zp) = quant(&case["output"]);
    let w_scales: Vec<f32> = case["weight_scales"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s.as_f64().unwrap() as f32)
        .collect();
    // TFLite's filter is [out][kh][kw][in], the kernel's order; stored as i16 LE.
    let weights: Vec<u8> = ints::<i8>(&case["weights_ohwi"])
        .into_iter()
        .flat_map(|w| (w as i16).to_le_bytes())
        .collect();
    let bias: Vec<u8> = ints::<i32>(&case["bias"])
        .into_iter()
        .flat_map(i32::to_le_bytes)
        .collect();
    let requant: Vec<u8> = w_scales
        .iter()
        .flat_map(|&ws| {
            let (m, s) = quantize_multiplier(in_scale as f64 * ws as f64 / out_scale as f64);
            [m.to_le_bytes(), s.to_le_bytes()].concat()
        })
        .collect();
    let p = conv::Conv {
        in_channels: in_c,
        out_channels: out_c,
        size,
        kernel,
        dilation,
        input_layout: Layout::ChannelsLast,
        input_zero_point: in_zp,
        output_zero_point: out_zp,
        relu: case["relu"].as_bool().unwrap(),
        activations: ActivationBits::INT8,
        upsampled: [false; 2],
        weights: &weights,
        bias: &bias,
        requant: &requant,
    };
    let inputs: Vec<Vec<i16>> = case["inputs"].as_array().unwrap().iter().map(int8s).collect();
    let refs: Vec<&[i16]> = inputs.iter().map(Vec::as_slice).collect();
    let expected: Vec<i16> = int8s(&case["expected"]);
    let mut fast = vec![0i16; size * size * out_c];
    conv::conv2d(&p, &refs, &mut fast).unwrap();
    assert_eq!(fast, expected, "{name}: fast path");
    let mut reference = vec![0i16; size * size * out_c];
    conv::conv2d_reference(&p, &refs, &mut reference).unwrap();
    assert_eq!(reference, expected, "{name}: reference");
}

fn run_add(case: &Value) {
    let name = case["name"].as_str().unwrap();
    let ((a_scale, a_zp), (b_scale, b_zp), (out_scale, out_zp)) =
        (quant(&case["a"]), quant(&case["b"]), quant(&case["output"]));
    // TFLite's add.cc Prepare: the inputs rescaled to twice the larger input scale.
    let twice_max = 2.0 * a_scale.max(b_scale) as f64;
    let p = add::Add {
        a_zero_point: a_zp,
        b_zero_point: b_zp,
        out_zero_point: out_zp,
        a_requant: quantize_multiplier(a_scale as f64 / twice_max),
        b_requant: quantize_multiplier(b_scale as f64 / twice_max),
        out_requant: quantize_multiplier(
            twice_max / ((1u64 << add::Add::left_shift(ActivationBits::INT8)) as f64 * out_scale as f64),
        ),
        activations: ActivationBits::INT8,
    };
    let inputs: Vec<Vec<i16>> = case["inputs"].as_array().unwrap().iter().map(int8s).collect();
    let expected: Vec<i16> = int8s(&case["expected"]);
    let mut fast = vec![0i16; expected.len()];
    add::add(&p, &inputs[0], &inputs[1], &mut fast).unwrap();
    assert_eq!(fast, expected, "{name}: fast path");
    let mut reference = vec![0i16; expected.len()];
    add::add_reference(&p, &inputs[0], &inputs[1], &mut reference).unwrap();
    assert_eq!(reference, expected, "{name}: reference");
}

type Resample = fn(usize, usize, &[i16], &mut [i16]) -> Result<(), eomap::Error>;

fn run_resample(case: &Value, fast_op: Resample, reference_op: Resample) {
    let name = case["name"].as_str().unwrap();
    let (size, channels) = (usize_of(&case["size"]), usize_of(&case["channels"]));
    let input: Vec<i16> = int8s(&case["inputs"][0]);
    let expected: Vec<i16> = int8s(&case["expected"]);
    for (which, op) in [("fast path", fast_op), ("reference", reference_op)] {
        let mut out = vec![0i16; expected.len()];
        op(channels, size, &input, &mut out).unwrap();
        assert_eq!(out, expected, "{name}: {which}");
    }
}

#[test]
fn every_op_gives_the_bytes_litert_gives() {
    let mut seen = std::collections::BTreeMap::new();
    for case in cases() {
        let op = case["op"].as_str().unwrap().to_string();
        match op.as_str() {
            "conv" => run_conv(&case),
            "add" => run_add(&case),
            "max_pool" => run_resample(&case, pool::max_pool_2x2, pool::max_pool_2x2_reference),
            "resize_nearest_2x" => run_resample(&case, upsample::upsample_2x, upsample::upsample_2x_reference),
            other => panic!("unknown op {other}"),
        }
        *seen.entry(op).or_insert(0) += 1;
    }
    // Every op the generator writes was checked, and nothing silently dropped.
    assert_eq!(seen.get("conv"), Some(&5), "{seen:?}");
    assert_eq!(seen.get("add"), Some(&2), "{seen:?}");
    assert_eq!(seen.len(), 4, "{seen:?}");
}
