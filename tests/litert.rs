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
//!
//! The wide path (13 bits) is held to LiteRT's 16x8 kernels below
//! (`tests/golden/litert-16x8.json`, `scripts/litert_golden_16x8.py`).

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

/// A convolution case's weights and biases as the blob stores them: the
/// filter `[out][kh][kw][in]` (TFLite's order and the kernel's) widened to
/// `i16` little-endian, the biases `i32` little-endian.
fn weight_and_bias_bytes(case: &Value) -> (Vec<u8>, Vec<u8>) {
    let weights = ints::<i8>(&case["weights_ohwi"])
        .into_iter()
        .flat_map(|w| (w as i16).to_le_bytes())
        .collect();
    let bias = ints::<i32>(&case["bias"])
        .into_iter()
        .flat_map(i32::to_le_bytes)
        .collect();
    (weights, bias)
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
    let (weights, bias) = weight_and_bias_bytes(case);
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

// The wide path (13-bit activations) against LiteRT's 16x8 reference
// kernels (int16 activations, int8 weights): `tests/golden/litert-16x8.json`,
// made by `scripts/litert_golden_16x8.py`, keeps every case inside what both
// compute alike: inputs and outputs within 13 bits, zero points 0, biases
// within `i32`. The difference by design: LiteRT's 16x8 convolution
// requantizes its 64-bit accumulator with one rounding, the kernel with
// gemmlowp's two (as TFLite's int8 kernels, and the cases above, do). So a
// convolution's output is held within one code of LiteRT's and the share one
// code off is bounded; the addition, which both round alike, must be equal.

const BITS: ActivationBits = match ActivationBits::new(13) {
    Some(b) => b,
    None => panic!("13 bits is a width the kernel runs"),
};

fn cases_16x8() -> Vec<Value> {
    let golden: Value = serde_json::from_str(include_str!("golden/litert-16x8.json")).expect("JSON");
    golden["cases"].as_array().expect("cases").clone()
}

fn f32_of(v: &Value) -> f32 {
    v.as_f64().expect("a number") as f32
}

/// Outputs off by one code, of all; fails past one code.
fn run_conv16(case: &Value) -> (usize, usize) {
    let name = case["name"].as_str().unwrap();
    let (size, in_c, out_c) = (
        usize_of(&case["size"]),
        usize_of(&case["in_channels"]),
        usize_of(&case["out_channels"]),
    );
    let (in_scale, out_scale) = (f32_of(&case["input_scale"]), f32_of(&case["output_scale"]));
    let (weights, bias) = weight_and_bias_bytes(case);
    let requant: Vec<u8> = case["weight_scales"]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|s| {
            let (m, sh) = quantize_multiplier(in_scale as f64 * f32_of(s) as f64 / out_scale as f64);
            [m.to_le_bytes(), sh.to_le_bytes()].concat()
        })
        .collect();
    let p = conv::Conv {
        in_channels: in_c,
        out_channels: out_c,
        size,
        kernel: usize_of(&case["kernel"]),
        dilation: usize_of(&case["dilation"]),
        input_layout: Layout::ChannelsLast,
        input_zero_point: 0,
        output_zero_point: 0,
        relu: false,
        activations: BITS,
        upsampled: [false; 2],
        weights: &weights,
        bias: &bias,
        requant: &requant,
    };
    let input: Vec<i16> = ints(&case["input"]);
    let expected: Vec<i16> = ints(&case["expected"]);
    let mut off = 0;
    for (which, op) in [
        (
            "fast path",
            conv::conv2d as fn(&conv::Conv<'_>, &[&[i16]], &mut [i16]) -> _,
        ),
        ("reference", conv::conv2d_reference),
    ] {
        let mut out = vec![0i16; size * size * out_c];
        op(&p, &[&input], &mut out).unwrap_or_else(|e| panic!("{name}: {which}: {e:?}"));
        for (i, (&got, &want)) in out.iter().zip(&expected).enumerate() {
            let d = (got as i32 - want as i32).abs();
            assert!(d <= 1, "{name}: {which}: output {i} is {got}, LiteRT's {want}");
            off += usize::from(d == 1);
        }
    }
    (off, 2 * expected.len())
}

fn run_add16(case: &Value) {
    let name = case["name"].as_str().unwrap();
    let (a, b, out) = (
        f32_of(&case["a_scale"]),
        f32_of(&case["b_scale"]),
        f32_of(&case["output_scale"]),
    );
    // TFLite's add.cc Prepare: the inputs rescaled to twice the larger input scale.
    let twice_max = 2.0 * a.max(b) as f64;
    let p = add::Add {
        a_zero_point: 0,
        b_zero_point: 0,
        out_zero_point: 0,
        a_requant: quantize_multiplier(a as f64 / twice_max),
        b_requant: quantize_multiplier(b as f64 / twice_max),
        out_requant: quantize_multiplier(twice_max / ((1u64 << add::Add::left_shift(BITS)) as f64 * out as f64)),
        activations: BITS,
    };
    let inputs: Vec<Vec<i16>> = case["inputs"].as_array().unwrap().iter().map(ints).collect();
    let expected: Vec<i16> = ints(&case["expected"]);
    for (which, op) in [
        ("fast path", add::add as fn(&add::Add, &[i16], &[i16], &mut [i16]) -> _),
        ("reference", add::add_reference),
    ] {
        let mut got = vec![0i16; expected.len()];
        op(&p, &inputs[0], &inputs[1], &mut got).unwrap_or_else(|e| panic!("{name}: {which}: {e:?}"));
        assert_eq!(got, expected, "{name}: {which}");
    }
}

#[test]
fn the_wide_path_gives_what_litert_16x8_gives() {
    // The kernel's additions at 13 bits keep TFLite's int16 left shift.
    assert_eq!(add::Add::left_shift(BITS), 15);
    let (mut off, mut all, mut adds) = (0, 0, 0);
    for case in cases_16x8() {
        match case["op"].as_str().unwrap() {
            "conv" => {
                let (o, n) = run_conv16(&case);
                off += o;
                all += n;
            }
            "add" => {
                run_add16(&case);
                adds += 1;
            }
            other => panic!("unknown op {other}"),
        }
    }
    assert_eq!(adds, 2);
    println!("16x8 convolutions: {off} of {all} outputs one code off LiteRT's (its single rounding), none further");
    // The two roundings part only near a half (42 of 5,524 outputs when written): at most 2 %.
    assert!(all > 3000 && off * 50 <= all, "{off} of {all} outputs one code off");
}
