//! The blob's parameters from the float weights and the calibrated
//! activations: per-channel int8 weights, int32 biases, requantization
//! multipliers and the softmax and head tables (TFLite's conventions), at
//! the blob's activation width.

use super::calibrate::{input_params, QParams};
use crate::float::model::{FloatModel, HeadKind};
pub use crate::float::weight_grid::{channel_weights, dequantized_channel_weights};
use anyhow::{bail, Context, Result};
use eomap::arch::{LayerKind, LAYERS, NONE};
use eomap::blob::{section, LayerParams};
use eomap::ops::head::{HEAD_SCALE, MAX_BITS};
use eomap::ops::{add::Add, attention, cdf_head, ActivationBits};
use eomap::quant::quantize_multiplier;

/// Step of the softmax table, nats.
pub const SOFTMAX_STEP: f64 = 1.0 / 64.0;
/// Entries of the softmax table (16 nats).
pub const SOFTMAX_ENTRIES: usize = 1024;

/// Per layer, the per-output-channel amount (real units) taken off a convolution's bias by
/// [bias correction](super::bias::bias_correction); `None` for layers without one.
pub type BiasCorrection = Vec<Option<Vec<f64>>>;

fn le_bytes<T: Copy, const N: usize>(v: &[T], f: impl Fn(T) -> [u8; N]) -> Vec<u8> {
    v.iter().flat_map(|&x| f(x)).collect()
}

/// The blob of [`layer_params`], its activations `bits` wide.
pub fn blob(
    model: &FloatModel,
    act: &[Option<QParams>],
    head: (usize, u8),
    correction: &[Option<Vec<f64>>],
    bits: ActivationBits,
) -> Result<Vec<u8>> {
    Ok(eomap::blob::encode(
        &layer_params(model, act, head, correction, bits)?,
        bits,
    ))
}

/// The blob's layer records for given activation parameters (grids of
/// `bits`; the head's: its table index, [`QParams::index_range`]), head
/// table length and offset (1/8 steps) and bias correction (empty: none).
pub fn layer_params(
    model: &FloatModel,
    act: &[Option<QParams>],
    head: (usize, u8),
    correction: &[Option<Vec<f64>>],
    bits: ActivationBits,
) -> Result<Vec<LayerParams>> {
    let (head_len, head_offset) = head;
    let mut layers = Vec::new();
    for i in 0..LAYERS.len() {
        // The spec's layer, the head with as many channels as the model's head has bins.
        let l = &model.layer(i);
        let qin = input_params(l.inputs[0], act);
        let q2 = if l.inputs[1] == NONE {
            qin
        } else {
            input_params(l.inputs[1], act)
        };
        let mut p = LayerParams {
            input_zero_point: qin.zero_point,
            second_zero_point: q2.zero_point,
            input_scale: qin.scale as f32,
            ..LayerParams::default()
        };
        if let Some(q) = act[i] {
            p.output_zero_point = q.zero_point;
            p.output_scale = q.scale as f32;
        }
        match l.kind {
            LayerKind::Conv | LayerKind::Head => {
                let (w, b) = model.params[i]
                    .as_ref()
                    .with_context(|| format!("layer {} has no weights", l.name))?;
                let w: Vec<f32> = w.as_tensor().flatten_all()?.to_vec1()?;
                let b: Vec<f32> = b.as_tensor().to_vec1()?;
                let out_q = act[i].context("conv without output parameters")?;
                let shift = correction.get(i).and_then(Option::as_ref);
                let (codes, scales) = channel_weights_fitting(&w, l.out_channels, &b, qin.scale, qin.bits);
                let wq: Vec<u8> = if l.kind == LayerKind::Conv {
                    // candle's [out][in][ky][kx] to the blob's [out][ky][kx][in], as i16.
                    eomap::blob::conv_weight_section(&codes, l.out_channels, l.in_channels, l.kernel)
                } else {
                    codes.iter().map(|&c| c as u8).collect()
                };
                let (mut bias, mut requant) = (Vec::new(), Vec::new());
                let depth = codes.len() / l.out_channels.max(1);
                for (c, &ws) in scales.iter().enumerate() {
                    let corrected = b[c] as f64 - shift.and_then(|v| v.get(c)).copied().unwrap_or(0.0);
                    let code = (corrected / (qin.scale * ws))
                        .round()
                        .clamp(i32::MIN as f64, i32::MAX as f64) as i32;
                    // The kernel accepts only what it computes exactly: the bias must leave
                    // the worst-case input headroom in the i32 accumulator.
                    let abs_sum: u64 = codes[c * depth..(c + 1) * depth]
                        .iter()
                        .map(|&w| w.unsigned_abs() as u64)
                        .sum();
                    if !eomap::quant::accumulation_fits(code, abs_sum, qin.zero_point, bits) {
                        bail!(
                            "tensor {}.bias, channel {c}: the bias {} at scale {:e} leaves the \
                             accumulator no headroom (the weights' scales are too small for it)",
                            l.name,
                            b[c],
                            qin.scale * ws
                        );
                    }
                    bias.push(code);
                    // A distributional head's index is `2^INDEX_FRACTION_BITS` finer than its table.
                    let finer = match (l.kind, model.head) {
                        (LayerKind::Head, HeadKind::Cdf { .. }) => (1u32 << cdf_head::INDEX_FRACTION_BITS) as f64,
                        _ => 1.0,
                    };
                    let (m, s) = quantize_multiplier(qin.scale * ws * finer / out_q.scale);
                    requant.push(m);
                    requant.push(s);
                }
                // The prior offsets, in each bin's accumulator units.
                if let (LayerKind::Head, Some(table)) = (l.kind, &model.prior_offsets) {
                    let rows: Vec<Vec<f32>> = table.as_tensor().to_vec2()?;
                    let mut offsets = Vec::new();
                    for row in &rows {
                        for (j, &o) in row.iter().enumerate() {
                            let unit = qin.scale * scales.get(j).copied().context("a prior offset past the bins")?;
                            offsets.push((o as f64 / unit).round().clamp(i32::MIN as f64, i32::MAX as f64) as i32);
                        }
                    }
                    p.sections[section::BIAS] = le_bytes(&bias, i32::to_le_bytes);
                    p.set_prior_offsets(&le_bytes(&offsets, i32::to_le_bytes));
                } else {
                    p.sections[section::BIAS] = le_bytes(&bias, i32::to_le_bytes);
                }
                p.sections[section::WEIGHTS] = wq;
                p.sections[section::CHANNEL_REQUANT] = le_bytes(&requant, i32::to_le_bytes);
                match (l.kind, model.head) {
                    (LayerKind::Head, HeadKind::Map) => {
                        p.sections[section::TABLE] = head_table(out_q, head_len, head_offset)
                    }
                    (LayerKind::Head, HeadKind::Cdf { lambda }) => {
                        if head_offset != 0 {
                            bail!("a distributional head has no table offset: it moves by its trade-off");
                        }
                        p.sections[section::TABLE] = cdf_table(out_q, head_len);
                        p.set_table_format(cdf_head::TableFormat::Q24Interpolated);
                        p.set_tradeoff(
                            cdf_head::tradeoff_q24(lambda)
                                .with_context(|| format!("the trade-off {lambda} is outside (0, 1] in Q24"))?,
                        );
                    }
                    _ => {}
                }
            }
            LayerKind::MaxPool | LayerKind::Upsample => {}
            LayerKind::Add => {
                let out = act[i].context("add without output parameters")?;
                let twice_max = 2.0 * qin.scale.max(q2.scale);
                p.requant = [
                    quantize_multiplier(qin.scale / twice_max),
                    quantize_multiplier(q2.scale / twice_max),
                    quantize_multiplier(twice_max / ((1u64 << Add::left_shift(bits)) as f64 * out.scale)),
                ];
            }
            LayerKind::Softmax => {
                // The kernel's logits come shifted right by `logit_shift` above 13 bits.
                let shifted = (1u64 << attention::logit_shift(bits)) as f64;
                p.requant[0] = quantize_multiplier(qin.scale * q2.scale * shifted / SOFTMAX_STEP);
                p.sections[section::EXP_TABLE] =
                    le_bytes(&attention::exp_table(SOFTMAX_STEP, SOFTMAX_ENTRIES), u32::to_le_bytes);
            }
            LayerKind::Gate => {
                let out = act[i].context("gate without output parameters")?;
                // The kernel's product `(F − z) · (2^15 + W)` is shifted right by `gate_shift` above 13 bits.
                let one = (1u64 << (attention::WEIGHT_BITS - attention::gate_shift(bits))) as f64;
                p.requant[0] = quantize_multiplier(qin.scale / (one * out.scale));
            }
        }
        layers.push(p);
    }
    Ok(layers)
}

/// The head's table of `len` entries: for each index, the U5F3 map value,
/// from the float head exactly. An index `k` stands for the logits within
/// half an index step of `(k − z) · scale`; each entry takes the lowest of
/// them, so the table never makes int8 later than the float logit would.
/// Then lowered by `head_offset` (1/8 steps), except that "free for the
/// whole horizon" (`T`) stays `T` (float is exactly `T` there too) and
/// "soon" stays above 0 (0 is "occupied now", which would take the cell out
/// of the unseen recall's P̂).
pub fn head_table(index: QParams, len: usize, head_offset: u8) -> Vec<u8> {
    (0..len)
        .map(|k| {
            let x = index.dequantize(k as i32) - 0.5 * index.scale;
            let t = HEAD_SCALE as f64 / (1.0 + (-x).exp());
            let bits = (8.0 * t).floor().min(MAX_BITS as f64) as u8;
            eomap::ops::head::offset_entry(bits, head_offset as i16)
        })
        .collect()
}

/// The distributional head's table of `len` entries: for each index, the
/// `Q24` probability `sigmoid` of the logit the index stands for, `(k − z) ·
/// scale`, rounded to the nearest (`2^24 − 1` at most), as little-endian
/// `u32`s ([`cdf_head::TableFormat::Q24Interpolated`]: the kernel reads
/// between two entries by the index's [`cdf_head::INDEX_FRACTION_BITS`]
/// finer bits). One table for every bin: each bin's requantization maps
/// its accumulator onto the same logit grid.
pub fn cdf_table(index: QParams, len: usize) -> Vec<u8> {
    let format = cdf_head::TableFormat::Q24Interpolated;
    let one = (1u32 << cdf_head::DECISION_PROBABILITY_BITS) as f64;
    (0..len)
        .flat_map(|k| {
            let x = index.dequantize(k as i32);
            let q = (one / (1.0 + (-x).exp())).round().clamp(0.0, format.max_entry() as f64) as u32;
            q.to_le_bytes()
        })
        .collect()
}

/// [`channel_weights`], with each channel's scale raised where needed so
/// that its bias, at scale `in_scale · w_scale`, stays within
/// [`bias_bound`] in magnitude: with at most that much of the accumulator
/// taken by the bias, the worst-case input (`Σ|w| · 2^bits ≤ 1152 · 127 ·
/// 2^bits`, about `2^29.2` at 12 bits and `2^30.2` at 13) always fits, so
/// the kernel accepts the blob. Only a channel whose weights are nearly zero
/// while its bias is not (a dead channel) needs it; the shipped model has
/// none, so its blob is unchanged.
/// The largest bias a channel may have, in accumulator units: `2^30` up to
/// 12 bits, `2^29` at 13, so that it and the worst-case input stay in `i32`.
pub fn bias_bound(bits: ActivationBits) -> f64 {
    (1u64 << (30 - bits.bits().saturating_sub(12))) as f64
}

pub fn channel_weights_fitting(
    w: &[f32],
    out_channels: usize,
    bias: &[f32],
    in_scale: f64,
    bits: ActivationBits,
) -> (Vec<i8>, Vec<f64>) {
    let (mut codes, mut scales) = channel_weights(w, out_channels);
    let per = w.len() / out_channels.max(1);
    for (c, ws) in scales.iter_mut().enumerate() {
        let floor = bias.get(c).map_or(0.0, |&b| (b as f64).abs()) / (in_scale * bias_bound(bits));
        if *ws < floor {
            *ws = floor;
            for (code, &x) in codes[c * per..(c + 1) * per].iter_mut().zip(&w[c * per..(c + 1) * per]) {
                *code = (x as f64 / floor).round().clamp(-127.0, 127.0) as i8;
            }
        }
    }
    (codes, scales)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Each entry is the float head at its code's lowest logit, rounded
    /// down to U5F3, checked against a few values worked by hand; the table
    /// never decreases; an offset lowers the middle only.
    #[test]
    fn the_head_table_is_the_float_head_at_each_codes_lowest_logit() {
        let index = QParams {
            scale: 0.04,
            zero_point: 138,
            bits: ActivationBits::MAX_WIDTH,
        };
        let table = head_table(index, 256, 0);
        assert_eq!(table.len(), 256);
        // Index k stands for logits from (k - 138 - 0.5) · 0.04.
        // 31·σ(x) at x = -0.02 (index 138): 15.345 steps → 122 codes.
        assert_eq!(table[138], 122);
        // Index 255: x = 4.66, 31·σ = 30.71 → 245, past T: T (240).
        assert_eq!(table[255], MAX_BITS);
        // Index 0: x = -5.54, 31·σ = 0.121 → 0 codes.
        assert_eq!(table[0], 0);
        assert!(eomap::ops::head::valid_table(&table));
        // A finer index: index 550 stands for logits from (550 - 552 - 0.5) · 0.01 = -0.025,
        // 31·σ = 15.306 steps → 122 codes; index 552 from -0.005: 15.461 → 123.
        let fine = head_table(
            QParams {
                scale: 0.01,
                zero_point: 552,
                bits: ActivationBits::MAX_WIDTH,
            },
            1024,
            0,
        );
        assert_eq!((fine[550], fine[552]), (122, 123));
        assert!(eomap::ops::head::valid_table(&fine));
        let lowered = head_table(index, 256, 3);
        for (a, b) in table.iter().zip(&lowered) {
            match *a {
                0 => assert_eq!(*b, 0),
                MAX_BITS => assert_eq!(*b, MAX_BITS),
                a => assert_eq!(*b, a.saturating_sub(3).max(1)),
            }
        }
    }

    /// A dead channel (weights about zero, a bias that is not) would need a
    /// bias code past `i32`; its scale is raised until the kernel accepts it,
    /// and a live channel beside it keeps its own scale.
    #[test]
    fn a_dead_channel_gets_a_scale_its_bias_fits() {
        let depth = 72;
        let mut w = vec![1e-9f32; depth];
        w.extend((0..depth).map(|i| (i as f32 - 36.0) / 100.0));
        let bias = [0.8f32, 0.1];
        let in_scale = 0.05;
        let (plain_codes, plain) = channel_weights(&w, 2);
        let plain_code = bias[0] as f64 / (in_scale * plain[0]);
        assert!(plain_code > i32::MAX as f64, "the case needs no fix: {plain_code}");
        for bits in [ActivationBits::INT8, ActivationBits::INT12, ActivationBits::MAX_WIDTH] {
            let (codes, scales) = channel_weights_fitting(&w, 2, &bias, in_scale, bits);
            assert_eq!(scales[1], plain[1]);
            assert_eq!(codes[depth..], plain_codes[depth..]);
            for c in 0..2 {
                let code = (bias[c] as f64 / (in_scale * scales[c])).round();
                assert!(code.abs() <= bias_bound(bits), "channel {c}: {code}");
                let abs_sum: u64 = codes[c * depth..(c + 1) * depth]
                    .iter()
                    .map(|&q| q.unsigned_abs() as u64)
                    .sum();
                // A ReLU output's zero point, the lowest value: inputs span all 2^bits levels.
                assert!(eomap::quant::accumulation_fits(code as i32, abs_sum, bits.min(), bits));
            }
        }
    }
}
