//! The kernel's wide path (13-bit activations) against LiteRT's 16x8
//! reference kernels (int16 activations, int8 weights): an implementation
//! this project did not write. `tests/golden/litert-16x8.json`, made by
//! `scripts/litert_golden_16x8.py`, keeps every case inside what both
//! compute alike: inputs and outputs within 13 bits, zero points 0, biases
//! within `i32`.
//!
//! The difference by design: LiteRT's 16x8 convolution requantizes its
//! 64-bit accumulator with one rounding, the kernel with gemmlowp's two (as
//! TFLite's int8 kernels, and LiteRT's int8 cases here, do). So a
//! convolution's output is held within one code of LiteRT's, and the share
//! of outputs off by that code is bounded; the addition, which both round
//! alike, must be equal. Fast paths and references alike.

use eomap::ops::{add, conv, ActivationBits, Layout};
use eomap::quant::quantize_multiplier;
use serde_json::Value;

const BITS: ActivationBits = match ActivationBits::new(13) {
    Some(b) => b,
    None => panic!("13 bits is a width the kernel runs"),
};

fn cases() -> Vec<Value> {
    let golden: Value = serde_json::from_str(include_str!("golden/litert-16x8.json")).expect("JSON");
    golden["cases"].as_array().expect("cases").clone()
}

fn ints<T: TryFrom<i64>>(v: &Value) -> Vec<T> {
    v.as_array()
        .expect("an array")
        .iter()
        .map(|x| T::try_from(x.as_i64().expect("an integer")).ok().expect("in range"))
        .collect()
}

fn f32_of(v: &Value) -> f32 {
    v.as_f64().expect("a number") as f32
}

fn usize_of(v: &Value) -> usize {
    v.as_u64().expect("a count") as usize
}

/// Outputs off by one code, of all; fails past one code.
fn run_conv(case: &Value) -> (usize, usize) {
    let name = case["name"].as_str().unwrap();
    let (size, in_c, out_c) = (
        usize_of(&case["size"]),
        usize_of(&case["in_channels"]),
        usize_of(&case["out_channels"]),
    );
    let (in_scale, out_scale) = (f32_of(&case["input_scale"]), f32_of(&case["output_scale"]));
    let weights: Vec<u8> = ints::<i8>(&case["weights_ohwi"])
        .into_iter()
        .flat_map(|w| (w as i16).to_le_bytes())
        .collect();
    let bias: Vec<u8> = ints::<i32>(&case["bias"])
        .into_iter()
        .flat_map(i32::to_le_bytes)
        .collect();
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

fn run_add(case: &Value) {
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
    for case in cases() {
        match case["op"].as_str().unwrap() {
            "conv" => {
                let (o, n) = run_conv(&case);
                off += o;
                all += n;
            }
            "add" => {
                run_add(&case);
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
