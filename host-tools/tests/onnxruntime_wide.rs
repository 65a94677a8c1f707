//! The wide path's ops that LiteRT has no counterpart for, against
//! onnxruntime: the attention's gate and the distributional head's
//! probabilities. `tests/golden/onnxruntime-wide.json`, made by
//! `scripts/onnxruntime_golden.py`, holds onnxruntime's outputs of QDQ
//! graphs (int16 `DequantizeLinear` / `QuantizeLinear`, float `Mul`, `Conv`,
//! `Sigmoid` between them) on 13-bit inputs.
//!
//! They differ by design, bounded here: onnxruntime computes in float
//! between its QDQ nodes and rounds once (half to even), the kernel rescales
//! in integers (a `Q31` multiplier, gemmlowp's rounding), so the gate is held
//! within one code; the head's probability is read between two `Q24` table
//! entries at the logit's nearest fine index (256 to an entry), so each bin
//! is held within what half a fine index step moves a sigmoid (a quarter of
//! it at the steepest), the chord's distance from the curve between two
//! entries, the roundings of the entries and the interpolation, and
//! onnxruntime's own `f32` error. (The
//! 13-bit inputs are the golden file's; the kernel runs them as before.)

use eomap::ops::{attention, cdf_head, ActivationBits};
use eomap::quant::quantize_multiplier;
use eomap_tools::quantize::calibrate::QParams;
use eomap_tools::quantize::params::cdf_table;
use serde_json::Value;

const BITS: ActivationBits = match ActivationBits::new(13) {
    Some(b) => b,
    None => panic!("13 bits is a width the kernel runs"),
};

fn cases() -> Vec<Value> {
    let text = include_str!("../../tests/golden/onnxruntime-wide.json");
    let golden: Value = serde_json::from_str(text).expect("JSON");
    golden["cases"].as_array().expect("cases").clone()
}

fn ints<T: TryFrom<i64>>(v: &Value) -> Vec<T> {
    v.as_array()
        .expect("an array")
        .iter()
        .map(|x| T::try_from(x.as_i64().expect("an integer")).ok().expect("in range"))
        .collect()
}

fn f64_of(v: &Value) -> f64 {
    v.as_f64().expect("a number")
}

fn i32_of(v: &Value) -> i32 {
    v.as_i64().expect("an integer") as i32
}

/// Outputs one code off, of all; fails past one code.
fn run_gate(case: &Value) -> (usize, usize) {
    let name = case["name"].as_str().unwrap();
    let (f_scale, out_scale) = (f64_of(&case["f_scale"]) as f32, f64_of(&case["out_scale"]) as f32);
    let p = attention::Gate {
        zero_point: i32_of(&case["f_zero_point"]),
        out_zero_point: i32_of(&case["out_zero_point"]),
        // `scale_F / (2^15 · scale_out)`, as the quantizer writes it.
        requant: quantize_multiplier(f_scale as f64 / ((1u64 << attention::WEIGHT_BITS) as f64 * out_scale as f64)),
        activations: BITS,
    };
    let features: Vec<i16> = ints(&case["features"]);
    let weights: Vec<u16> = ints(&case["weights"]);
    let expected: Vec<i16> = ints(&case["expected"]);
    let mut off = 0;
    for (which, op) in [
        (
            "fast path",
            attention::gate as fn(&attention::Gate, &[i16], &[u16], &mut [i16]) -> _,
        ),
        ("reference", attention::gate_reference),
    ] {
        let mut out = vec![0i16; expected.len()];
        op(&p, &features, &weights, &mut out).unwrap_or_else(|e| panic!("{name}: {which}: {e:?}"));
        for (i, (&got, &want)) in out.iter().zip(&expected).enumerate() {
            // onnxruntime's int16 output is clamped to int16, the kernel's to 13 bits.
            let want = want.clamp(BITS.min() as i16, BITS.max() as i16);
            let d = (got as i32 - want as i32).abs();
            assert!(d <= 1, "{name}: {which}: output {i} is {got}, onnxruntime's {want}");
            off += usize::from(d == 1);
        }
    }
    (off, 2 * expected.len())
}

/// The largest difference of any bin's running maximum, in `Q24` units, and its bound.
fn run_cdf_head(case: &Value) -> (i64, i64) {
    let name = case["name"].as_str().unwrap();
    let (cells, in_c) = (
        case["cells"].as_u64().unwrap() as usize,
        case["in_channels"].as_u64().unwrap() as usize,
    );
    let x_scale = f64_of(&case["x_scale"]) as f32;
    let index = QParams {
        scale: f64_of(&case["index_scale"]),
        zero_point: i32_of(&case["index_zero_point"]),
        bits: BITS,
    };
    let entries = case["index_entries"].as_u64().unwrap() as usize;
    let table = cdf_table(index, entries);
    let weights: Vec<u8> = ints::<i8>(&case["weights"]).into_iter().map(|w| w as u8).collect();
    let bias: Vec<u8> = ints::<i32>(&case["bias"])
        .into_iter()
        .flat_map(i32::to_le_bytes)
        .collect();
    let requant: Vec<u8> = case["weight_scales"]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|s| {
            // The index `2^INDEX_FRACTION_BITS` finer than the table, as the quantizer writes it.
            let finer = (1u32 << cdf_head::INDEX_FRACTION_BITS) as f64;
            let (m, sh) = quantize_multiplier(x_scale as f64 * (f64_of(s) as f32) as f64 * finer / index.scale);
            [m.to_le_bytes(), sh.to_le_bytes()].concat()
        })
        .collect();
    let p = cdf_head::CdfHead {
        in_channels: in_c,
        input_zero_point: i32_of(&case["x_zero_point"]),
        activations: BITS,
        index_zero_point: index.zero_point,
        weights: &weights,
        bias: &bias,
        requant: &requant,
        table: &table,
        table_format: cdf_head::TableFormat::Q24Interpolated,
        tradeoff: 1 << 16,
        tie_margin: cdf_head::TieMargin::NONE,
        prior_offsets: &[],
    };
    let input: Vec<i16> = ints(&case["input"]);
    let probabilities: Vec<f64> = case["probabilities"].as_array().unwrap().iter().map(f64_of).collect();
    let one = (1u32 << cdf_head::DECISION_PROBABILITY_BITS) as f64;
    // Half a fine index step moves the logit, a sigmoid moves at most a
    // quarter of that; a chord between two entries is off the sigmoid by at
    // most `h² · max|σ''| / 8` (`max|σ''| < 0.0963`, `h` the entries' step);
    // the entries and the interpolation each round by half a unit; and
    // onnxruntime computes in `f32` with an approximate `Sigmoid` (MLAS's),
    // off by up to a few 1e-6: 64 units (3.8e-6) for it.
    let fine = index.scale / (1u32 << cdf_head::INDEX_FRACTION_BITS) as f64;
    let chord = index.scale * index.scale * 0.0963 / 8.0;
    let bound = (one * (fine / 8.0 + chord)).ceil() as i64 + 1 + 64;
    let mut worst = 0;
    for (cell, pixel) in input.chunks_exact(in_c).enumerate().take(cells) {
        let c = cdf_head::cell_distribution(&p, pixel, None).expect("a cell");
        let mut running = 0.0f64;
        for (bin, &ours) in c.iter().enumerate() {
            running = running.max(probabilities[cell * cdf_head::BINS + bin]);
            let d = (ours as i64 - (running * one).round() as i64).abs();
            assert!(
                d <= bound,
                "{name}: cell {cell} bin {bin}: {ours} against onnxruntime's {running} (bound {bound})"
            );
            worst = worst.max(d);
        }
    }
    (worst, bound)
}

#[test]
fn the_gate_and_the_head_stay_within_their_bounds_of_onnxruntime() {
    let (mut gates, mut heads) = (0, 0);
    for case in cases() {
        let name = case["name"].as_str().unwrap().to_string();
        match case["op"].as_str().unwrap() {
            "gate" => {
                let (off, all) = run_gate(&case);
                println!("{name}: {off} of {all} outputs one code off onnxruntime's, none further");
                // The roundings part only near a half.
                assert!(off * 20 <= all, "{name}: {off} of {all} one code off");
                gates += 1;
            }
            "cdf_head" => {
                let (worst, bound) = run_cdf_head(&case);
                println!("{name}: every bin within {worst} Q24 units of onnxruntime's (bound {bound})");
                heads += 1;
            }
            other => panic!("unknown op {other}"),
        }
    }
    assert_eq!((gates, heads), (2, 2));
}
