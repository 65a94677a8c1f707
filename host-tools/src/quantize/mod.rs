//! Post-training int8 quantization with TFLite's conventions, to the kernel's blob.
//!
//! - Weights: symmetric per output channel, `[-127, 127]`.
//! - Activations: asymmetric per tensor, ranges calibrated on real samples by
//!   one of three [`RangeMethod`]s; the quantizer tries all three and keeps
//!   the one whose int8 model agrees best with the float one on the
//!   calibration set (fewest cells where int8 is later than float, then the
//!   smallest mean absolute difference).
//! - Shared scales where the contract requires them: a max-pool and an
//!   upsample keep their input's scale, and the two inputs of a concatenation
//!   share one (union of their ranges).
//! - Biases `int32` at `in_scale · w_scale`; requantization multipliers by
//!   `quantize_multiplier`; every range method is tried with and without
//!   [`bias_correction`], and the combination that agrees best is kept; the
//!   softmax's exponential table and the head's
//!   `min(31 · sigmoid, T)` table are computed here and stored in the blob.
//! - The head's logit range is clipped to [`HEAD_LOGIT_RANGE`], where the
//!   output is already 0 or `T` in `U5F3`, and each table entry takes the
//!   lowest logit its code stands for, so rounding never makes int8 later
//!   than float.
//! - The head table is then lowered by the smallest offset (in 1/8 steps;
//!   `T` entries stay `T`, and no entry above 0 goes below 1/8) that keeps int8 later than float on
//!   at most `--max-later` % of calibration cells (default
//!   [`DEFAULT_MAX_LATER_PERCENT`]; `--safe` is [`SAFE_LATER_PERCENT`]).
//!   Why: int8 noise is symmetric, so without an offset int8 is later than
//!   float on about half the cells between 0 and `T`, mostly by one 1/8-step
//!   code. The cost, in aggressiveness and MR on the calibration set, is
//!   reported.

use crate::eval::metrics::{Metrics, Row};
use crate::float::model::{input_tensor, FloatModel};
use crate::data::shard::Shard;
use anyhow::{bail, Context, Result};
use candle_core::{Device, Tensor};
use eomap::arch::{LayerKind, INPUT, LAYERS, LAYER_COUNT, NONE};
use eomap::blob::{encode, LayerParams, RASTER_SCALE, RASTER_ZERO_POINT};
use eomap::ops::head::HEAD_SCALE;
use eomap::ops::{add::LEFT_SHIFT, attention, head::MAX_BITS};
use eomap::quant::quantize_multiplier;
use eomap::{Eom, Model, Raster, Weights, Workspace};

/// How an activation range is chosen from calibration values.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RangeMethod {
    /// The observed minimum and maximum.
    MinMax,
    /// The 0.01 % and 99.99 % quantiles.
    Percentile,
    /// The clipping range (shrunk from min/max) with the least int8 mean squared error.
    Mse,
}

impl RangeMethod {
    /// All methods, in the order tried.
    pub const ALL: [RangeMethod; 3] = [RangeMethod::MinMax, RangeMethod::Percentile, RangeMethod::Mse];
}

/// Per-layer float output values seen on the calibration set (a bounded reservoir) and exact extremes.
#[derive(Clone, Debug, Default)]
struct Observed {
    min: f32,
    max: f32,
    sample: Vec<f32>,
}

/// Asymmetric int8 parameters of a tensor.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct QParams {
    /// Real value of one step.
    pub scale: f64,
    /// Code of real 0.
    pub zero_point: i32,
}

impl QParams {
    /// Parameters covering `[lo, hi]` (widened to contain 0).
    pub fn from_range(lo: f32, hi: f32) -> Self {
        let (lo, hi) = (lo.min(0.0) as f64, hi.max(0.0) as f64);
        let scale = ((hi - lo) / 255.0).max(1e-8);
        let zero_point = (-128.0 - lo / scale).round().clamp(-128.0, 127.0) as i32;
        Self { scale, zero_point }
    }

    fn quantize(&self, v: f32) -> i32 {
        ((v as f64 / self.scale).round() as i32 + self.zero_point).clamp(-128, 127)
    }

    fn dequantize(&self, q: i32) -> f64 {
        (q - self.zero_point) as f64 * self.scale
    }
}

/// What the quantizer reports per layer.
#[derive(Clone, Debug)]
pub struct LayerReport {
    /// Spec name.
    pub name: &'static str,
    /// Output scale and zero point (none for softmax and head).
    pub output: Option<QParams>,
    /// SQNR of the int8 output against the float output, dB.
    pub sqnr_db: Option<f64>,
}

/// Calibration: the float model's layer outputs over (up to) `limit` samples.
fn observe(model: &FloatModel, data: &Shard, limit: usize) -> Result<Vec<Observed>> {
    let dev = Device::Cpu;
    let mut obs = vec![
        Observed {
            min: f32::INFINITY,
            max: f32::NEG_INFINITY,
            sample: vec![]
        };
        LAYER_COUNT
    ];
    let n = data.len().min(limit);
    let bar = crate::progress(n as u64, "calibrate");
    for start in (0..n).step_by(8) {
        let idx: Vec<usize> = (start..(start + 8).min(n)).collect();
        let rasters: Vec<&[i8]> = idx.iter().map(|&i| data.input(i)).collect();
        let out = model.forward(&input_tensor(&rasters, &dev)?, true)?;
        for (k, o) in out.outputs.iter().enumerate() {
            let Some(t) = o else { continue };
            if LAYERS[k].kind == LayerKind::Softmax {
                continue;
            }
            let v: Vec<f32> = t.flatten_all()?.to_vec1()?;
            let ob = &mut obs[k];
            for &x in &v {
                ob.min = ob.min.min(x);
                ob.max = ob.max.max(x);
            }
            // Keep a deterministic thinned sample: every 97th value.
            ob.sample.extend(v.iter().step_by(97));
        }
        bar.inc(idx.len() as u64);
    }
    bar.finish_and_clear();
    Ok(obs)
}

fn choose_range(ob: &Observed, method: RangeMethod) -> (f32, f32) {
    if ob.sample.is_empty() || !ob.min.is_finite() {
        return (0.0, 1.0);
    }
    match method {
        RangeMethod::MinMax => (ob.min, ob.max),
        RangeMethod::Percentile => {
            let mut s = ob.sample.clone();
            s.sort_by(f32::total_cmp);
            let at = |q: f64| s[((s.len() - 1) as f64 * q).round() as usize];
            (at(0.0001).min(0.0), at(0.9999))
        }
        RangeMethod::Mse => {
            let mut best = (f64::INFINITY, (ob.min, ob.max));
            for k in 0..40 {
                let f = 1.0 - 0.02 * k as f32;
                let (lo, hi) = (ob.min * f, ob.max * f);
                let q = QParams::from_range(lo, hi);
                let err: f64 = ob
                    .sample
                    .iter()
                    .map(|&x| (q.dequantize(q.quantize(x)) - x as f64).powi(2))
                    .sum();
                if err < best.0 {
                    best = (err, (lo, hi));
                }
            }
            best.1
        }
    }
}

/// Union-find over layers whose outputs must share one scale.
fn shared_groups() -> Vec<usize> {
    let mut parent: Vec<usize> = (0..LAYER_COUNT).collect();
    fn find(p: &mut [usize], x: usize) -> usize {
        let mut r = x;
        while p[r] != r {
            r = p[r];
        }
        p[x] = r;
        r
    }
    let union = |p: &mut Vec<usize>, a: usize, b: usize| {
        let (ra, rb) = (find(p, a), find(p, b));
        p[ra] = rb;
    };
    for (i, l) in LAYERS.iter().enumerate() {
        let [a, b] = l.inputs;
        match l.kind {
            LayerKind::MaxPool | LayerKind::Upsample => union(&mut parent, i, a as usize),
            LayerKind::Conv if b != NONE => union(&mut parent, a as usize, b as usize),
            _ => {}
        }
    }
    (0..LAYER_COUNT).map(|i| find(&mut parent, i)).collect()
}

/// Output quantization of every layer for a range method.
fn activation_params(obs: &[Observed], method: RangeMethod) -> Vec<Option<QParams>> {
    let groups = shared_groups();
    let mut ranges: Vec<(f32, f32)> = obs.iter().map(|o| choose_range(o, method)).collect();
    // The head's logit only matters where the output is not saturated: outside
    // HEAD_LOGIT_RANGE it is 0 or T in U5F3. Clipping there spends the 256 codes where they count.
    let (lo, hi) = HEAD_LOGIT_RANGE;
    for (r, l) in ranges.iter_mut().zip(LAYERS.iter()) {
        if l.kind == LayerKind::Head {
            *r = (r.0.max(lo), r.1.min(hi));
        }
    }
    (0..LAYER_COUNT)
        .map(|i| match LAYERS[i].kind {
            LayerKind::Softmax => None,
            _ => {
                let (lo, hi) = (0..LAYER_COUNT)
                    .filter(|&j| groups[j] == groups[i] && LAYERS[j].kind != LayerKind::Softmax)
                    .map(|j| ranges[j])
                    .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), (lo, hi)| {
                        (a.min(lo), b.max(hi))
                    });
                Some(QParams::from_range(lo, hi))
            }
        })
        .collect()
}

fn input_params(slot: u8, act: &[Option<QParams>]) -> QParams {
    match slot {
        INPUT => QParams {
            scale: RASTER_SCALE as f64,
            zero_point: RASTER_ZERO_POINT,
        },
        i => act[i as usize].unwrap_or(QParams {
            scale: 1.0,
            zero_point: 0,
        }),
    }
}

fn le_bytes<T: Copy, const N: usize>(v: &[T], f: impl Fn(T) -> [u8; N]) -> Vec<u8> {
    v.iter().flat_map(|&x| f(x)).collect()
}

/// `--safe`: the share of calibration cells (%) on which int8 may be later than float.
pub const SAFE_LATER_PERCENT: f64 = 0.1;
/// The default share: half of `eomap check`'s tolerance (0.5 %), a margin for
/// data the calibration set has not seen.
pub const DEFAULT_MAX_LATER_PERCENT: f64 = 0.25;
/// The largest head offset tried, in 1/8 steps (10 steps).
pub const MAX_HEAD_OFFSET: u8 = 80;

/// The head's logit range the int8 code covers: below -6, `31 · sigmoid` is
/// under 1/8 step (0 in `U5F3`); above 3.5 it is over `T` (clamped).
pub const HEAD_LOGIT_RANGE: (f32, f32) = (-6.0, 3.5);

/// Step of the softmax table, nats.
pub const SOFTMAX_STEP: f64 = 1.0 / 64.0;
/// Entries of the softmax table (16 nats).
pub const SOFTMAX_ENTRIES: usize = 1024;

/// Per layer, the per-output-channel amount (real units) taken off a convolution's bias by
/// [bias correction](bias_correction); `None` for layers without one.
pub type BiasCorrection = Vec<Option<Vec<f64>>>;

/// The blob's layer records for given activation parameters, head offset (1/8 steps) and bias
/// correction (empty: none).
pub fn layer_params(
    model: &FloatModel,
    act: &[Option<QParams>],
    head_offset: u8,
    correction: &[Option<Vec<f64>>],
) -> Result<Vec<LayerParams>> {
    let mut layers = Vec::new();
    for (i, l) in LAYERS.iter().enumerate() {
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
                let (codes, scales) = channel_weights_fitting(&w, l.out_channels, &b, qin.scale);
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
                    if !eomap::quant::accumulation_fits(code, abs_sum, qin.zero_point) {
                        bail!(
                            "tensor {}.bias, channel {c}: the bias {} at scale {:e} leaves the int8 \
                             accumulator no headroom (the weights' scales are too small for it)",
                            l.name,
                            b[c],
                            qin.scale * ws
                        );
                    }
                    bias.push(code);
                    let (m, s) = quantize_multiplier(qin.scale * ws / out_q.scale);
                    requant.push(m);
                    requant.push(s);
                }
                p.sections[0] = wq;
                p.sections[1] = le_bytes(&bias, i32::to_le_bytes);
                p.sections[2] = le_bytes(&requant, i32::to_le_bytes);
                if l.kind == LayerKind::Head {
                    p.sections[3] = (0..256)
                        .map(|k| {
                            // A code stands for logits within half a step of it: take the
                            // lowest, so the table never makes int8 later than the float logit.
                            let x = out_q.dequantize(k - 128) - 0.5 * out_q.scale;
                            let t = HEAD_SCALE as f64 / (1.0 + (-x).exp());
                            let bits = (8.0 * t).floor().min(MAX_BITS as f64);
                            // "Free for the whole horizon" stays free: the float model is
                            // exactly T there too, so int8 cannot be later.
                            // And "soon" stays soon: an entry above 0 is not lowered to "occupied
                            // now" (0), which would take its cells out of the unseen recall's P̂.
                            if bits >= MAX_BITS as f64 {
                                MAX_BITS
                            } else if bits >= 1.0 {
                                (bits - head_offset as f64).max(1.0) as u8
                            } else {
                                0
                            }
                        })
                        .collect();
                }
            }
            LayerKind::MaxPool | LayerKind::Upsample => {}
            LayerKind::Add => {
                let out = act[i].context("add without output parameters")?;
                let twice_max = 2.0 * qin.scale.max(q2.scale);
                p.requant = [
                    quantize_multiplier(qin.scale / twice_max),
                    quantize_multiplier(q2.scale / twice_max),
                    quantize_multiplier(twice_max / ((1u64 << LEFT_SHIFT) as f64 * out.scale)),
                ];
            }
            LayerKind::Softmax => {
                p.requant[0] = quantize_multiplier(qin.scale * q2.scale / SOFTMAX_STEP);
                p.sections[0] = le_bytes(&attention::exp_table(SOFTMAX_STEP, SOFTMAX_ENTRIES), u32::to_le_bytes);
            }
            LayerKind::Gate => {
                let out = act[i].context("gate without output parameters")?;
                p.requant[0] = quantize_multiplier(qin.scale / ((1u64 << attention::WEIGHT_BITS) as f64 * out.scale));
            }
        }
        layers.push(p);
    }
    Ok(layers)
}

/// int8 predictions (U5F3 bits) of a blob on the first `n` samples.
pub fn int8_predictions(blob: &[u8], data: &Shard, n: usize) -> Result<Vec<Vec<u8>>> {
    use rayon::prelude::*;
    let weights = Weights::parse(blob).map_err(|e| anyhow::anyhow!("blob: {e}"))?;
    let model = Model::new(weights);
    (0..n.min(data.len()))
        .into_par_iter()
        .map_init(
            || Box::new(Workspace::new()),
            |ws, i| {
                let raster = Raster::from_slice(data.input(i)).context("raster size")?;
                let mut eom = Eom::free();
                model
                    .predict(&raster, ws, &mut eom)
                    .map_err(|e| anyhow::anyhow!("inference: {e}"))?;
                Ok(eom.bits().collect())
            },
        )
        .collect()
}

/// Float predictions (U5F3 bits) on the first `n` samples.
pub fn float_predictions(model: &FloatModel, data: &Shard, n: usize) -> Result<Vec<Vec<u8>>> {
    let dev = Device::Cpu;
    let mut out = Vec::new();
    for start in (0..n.min(data.len())).step_by(16) {
        let idx: Vec<usize> = (start..(start + 16).min(n.min(data.len()))).collect();
        let rasters: Vec<&[i8]> = idx.iter().map(|&i| data.input(i)).collect();
        let f = model.forward(&input_tensor(&rasters, &dev)?, false)?;
        out.extend(crate::float::model::to_bits(&f.steps)?);
    }
    Ok(out)
}

/// Share of cells where int8 is later than float, and the mean |int8 - float| in steps.
pub fn agreement(int8: &[Vec<u8>], float: &[Vec<u8>]) -> (f64, f64) {
    let (mut later, mut diff, mut n) = (0u64, 0f64, 0u64);
    for (a, b) in int8.iter().zip(float) {
        for (&x, &y) in a.iter().zip(b) {
            later += (x > y) as u64;
            diff += (x as f64 - y as f64).abs() / 8.0;
            n += 1;
        }
    }
    (100.0 * later as f64 / n.max(1) as f64, diff / n.max(1) as f64)
}

/// Samples the bias correction is measured on (at most).
pub const BIAS_CORRECTION_SAMPLES: usize = 128;

/// Per-output-channel symmetric int8 weights `[-127, 127]` of one layer, and each channel's scale.
pub fn channel_weights(w: &[f32], out_channels: usize) -> (Vec<i8>, Vec<f64>) {
    let per = w.len() / out_channels.max(1);
    let (mut codes, mut scales) = (Vec::with_capacity(w.len()), Vec::with_capacity(out_channels));
    for wc in w.chunks(per.max(1)) {
        let max = wc.iter().fold(0f32, |m, &x| m.max(x.abs())).max(1e-12);
        let ws = max as f64 / 127.0;
        codes.extend(wc.iter().map(|&x| (x as f64 / ws).round().clamp(-127.0, 127.0) as i8));
        scales.push(ws);
    }
    (codes, scales)
}

/// [`channel_weights`], with each channel's scale raised where needed so
/// that its bias, at scale `in_scale · w_scale`, stays within `2^30` in
/// magnitude: with at most `2^30` of the accumulator taken by the bias, the
/// worst-case input (`Σ|w| · 256 ≤ 1152 · 127 · 256`, about `2^25`) always
/// fits, so the kernel accepts the blob. Only a channel whose weights are
/// nearly zero while its bias is not (a dead channel) needs it; the shipped
/// model has none, so its blob is unchanged.
pub fn channel_weights_fitting(w: &[f32], out_channels: usize, bias: &[f32], in_scale: f64) -> (Vec<i8>, Vec<f64>) {
    let (mut codes, mut scales) = channel_weights(w, out_channels);
    let per = w.len() / out_channels.max(1);
    for (c, ws) in scales.iter_mut().enumerate() {
        let floor = bias.get(c).map_or(0.0, |&b| (b as f64).abs()) / (in_scale * (1u64 << 30) as f64);
        if *ws < floor {
            *ws = floor;
            for (code, &x) in codes[c * per..(c + 1) * per].iter_mut().zip(&w[c * per..(c + 1) * per]) {
                *code = (x as f64 / floor).round().clamp(-127.0, 127.0) as i8;
            }
        }
    }
    (codes, scales)
}

/// The weights as int8 represents them: [`channel_weights`] turned back into real values.
pub fn dequantized_channel_weights(w: &[f32], out_channels: usize) -> Vec<f32> {
    let (codes, scales) = channel_weights(w, out_channels);
    let per = (w.len() / out_channels.max(1)).max(1);
    codes
        .iter()
        .enumerate()
        .map(|(j, &c)| (c as f64 * scales[j / per]) as f32)
        .collect()
}

/// Bias correction (Nagel et al., "Data-Free Quantization Through Weight
/// Equalization and Bias Correction", ICCV 2019, §4.2, with the expectation
/// taken over calibration data instead of batch-norm statistics).
///
/// Rounding a channel's weights adds `conv(x, ε)` to its pre-activation,
/// with `ε` the weights' rounding error; over inputs that are mostly
/// positive (after a ReLU, or the raster) its mean is not zero. This takes
/// that mean, per convolution and output channel, over the float model's own
/// inputs to the layer on the calibration set, off the bias.
///
/// Why not measure `int8 − float` at the layer outputs instead: most raster
/// cells are alike (empty road), so a channel's output rounding error is
/// nearly the same constant on most cells and does not average out; taking
/// it off the bias moves those cells across a rounding boundary (measured:
/// corrections oscillating with a gain of about 3.7). The weight error alone
/// is linear in the input and averages cleanly.
pub fn bias_correction(model: &FloatModel, data: &Shard, n: usize) -> Result<BiasCorrection> {
    let dev = Device::Cpu;
    let n = n.min(data.len()).min(BIAS_CORRECTION_SAMPLES);
    // The weights' rounding error, per layer with weights: ε = dequantized − float.
    let mut errors: Vec<Option<Tensor>> = Vec::with_capacity(LAYER_COUNT);
    for (i, l) in LAYERS.iter().enumerate() {
        errors.push(match (&model.params[i], l.kind) {
            (Some((w, _)), LayerKind::Conv | LayerKind::Head) => {
                let t = w.as_tensor();
                let v: Vec<f32> = t.flatten_all()?.to_vec1()?;
                let dequantized = Tensor::from_vec(dequantized_channel_weights(&v, l.out_channels), t.dims(), &dev)?;
                Some((dequantized - t)?)
            }
            _ => None,
        });
    }
    let mut sums: Vec<Option<Vec<f64>>> = errors
        .iter()
        .zip(LAYERS.iter())
        .map(|(e, l)| e.as_ref().map(|_| vec![0.0; l.out_channels]))
        .collect();
    for start in (0..n).step_by(8) {
        let idx: Vec<usize> = (start..(start + 8).min(n)).collect();
        let rasters: Vec<&[i8]> = idx.iter().map(|&i| data.input(i)).collect();
        let input = input_tensor(&rasters, &dev)?;
        let f = model.forward(&input, true)?;
        let tensor = |slot: u8| -> Result<Tensor> {
            match slot {
                INPUT => Ok(input.clone()),
                j => f.outputs[j as usize].clone().context("layer output dropped"),
            }
        };
        for (i, l) in LAYERS.iter().enumerate() {
            let (Some(eps), Some(sum)) = (&errors[i], &mut sums[i]) else {
                continue;
            };
            let x = if l.inputs[1] == NONE {
                tensor(l.inputs[0])?
            } else {
                Tensor::cat(&[&tensor(l.inputs[0])?, &tensor(l.inputs[1])?], 1)?
            };
            let shift: Vec<f32> = crate::float::model::conv2d_same(&x, eps, l.dilation.max(1))?
                .mean_keepdim(3)?
                .mean_keepdim(2)?
                .sum_keepdim(0)?
                .flatten_all()?
                .to_vec1()?;
            for (s, &v) in sum.iter_mut().zip(&shift) {
                *s += v as f64;
            }
        }
    }
    Ok(sums
        .into_iter()
        .map(|s| s.map(|v| v.into_iter().map(|x| x / n.max(1) as f64).collect()))
        .collect())
}

/// One way of calibrating, and how well its int8 model agrees with float.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Calibration {
    /// How the activation ranges were chosen.
    pub method: RangeMethod,
    /// Whether [`bias_correction`] was applied.
    pub bias_corrected: bool,
    /// Share of calibration cells where int8 is later than float, %.
    pub later: f64,
    /// Mean |int8 − float|, steps.
    pub mean_diff: f64,
}

/// What `quantize` produced.
pub struct Quantized {
    /// The blob.
    pub blob: Vec<u8>,
    /// Every calibration tried, with its agreement on the calibration set (head offset 0).
    pub tried: Vec<Calibration>,
    /// The one kept: fewest cells where int8 is later than float, then the smallest mean difference.
    pub kept: Calibration,
    /// Head offset in 1/8 steps.
    pub head_offset: u8,
    /// Calibration metrics of int8 without the offset and with it, and of float.
    pub offset_cost: OffsetCost,
    /// Per-layer report.
    pub layers: Vec<LayerReport>,
}

/// What the head offset costs, on the calibration set.
#[derive(Clone, Copy, Debug)]
pub struct OffsetCost {
    /// int8 later than float, % of cells: without the offset, with it.
    pub later: (f64, f64),
    /// Metrics of the float model.
    pub float: Row,
    /// Metrics of int8 without the offset.
    pub plain: Row,
    /// Metrics of int8 with the offset.
    pub offset: Row,
}

fn calibration_row(bits: &[Vec<u8>], data: &Shard) -> Row {
    let mut m = Metrics::default();
    for (i, b) in bits.iter().enumerate() {
        m.add(b, data.eom(i), data.unseen(i), &crate::commands::drivable(data, i));
    }
    m.row()
}

/// Refuses weights trained with a part ablated: the int8 kernel runs the whole network.
pub fn ensure_whole_network(model: &FloatModel) -> Result<()> {
    if !model.attention || !model.prior {
        bail!("the weights were trained with a part ablated (--ablate): the int8 kernel runs the whole network");
    }
    Ok(())
}

/// Quantizes `model` with calibration `data` (at most `limit` samples), the
/// head offset chosen so that int8 is later than float on at most
/// `max_later_percent` % of calibration cells.
pub fn quantize(model: &FloatModel, data: &Shard, limit: usize, max_later_percent: f64) -> Result<Quantized> {
    ensure_whole_network(model)?;
    if data.is_empty() {
        bail!("the calibration set is empty");
    }
    let n = data.len().min(limit);
    let obs = observe(model, data, n)?;
    let float = float_predictions(model, data, n)?;
    let correction = bias_correction(model, data, n)?;
    let mut tried = Vec::new();
    let mut best: Option<(Calibration, Vec<Option<QParams>>)> = None;
    for method in RangeMethod::ALL {
        let act = activation_params(&obs, method);
        for bias_corrected in [false, true] {
            let shifts: &[Option<Vec<f64>>] = if bias_corrected { &correction } else { &[] };
            let blob = encode(&layer_params(model, &act, 0, shifts)?);
            let (later, diff) = agreement(&int8_predictions(&blob, data, n)?, &float);
            let tried_here = Calibration {
                method,
                bias_corrected,
                later,
                mean_diff: diff,
            };
            tried.push(tried_here);
            if best
                .as_ref()
                .is_none_or(|(b, _)| (later, diff) < (b.later, b.mean_diff))
            {
                best = Some((tried_here, act.clone()));
            }
        }
    }
    let (kept, act) = best.context("no range method")?;
    let correction = if kept.bias_corrected { correction } else { Vec::new() };
    // Lateness falls as the offset grows: bisect for the smallest offset that meets the target.
    let predict_at = |offset: u8| -> Result<Vec<Vec<u8>>> {
        int8_predictions(&encode(&layer_params(model, &act, offset, &correction)?), data, n)
    };
    let plain = predict_at(0)?;
    let (mut lo, mut hi) = (0u8, MAX_HEAD_OFFSET);
    if agreement(&plain, &float).0 <= max_later_percent {
        hi = 0;
    }
    while lo < hi {
        let mid = lo + (hi - lo) / 2;
        if agreement(&predict_at(mid)?, &float).0 <= max_later_percent {
            hi = mid;
        } else {
            lo = mid + 1;
        }
    }
    let head_offset = hi;
    let blob = encode(&layer_params(model, &act, head_offset, &correction)?);
    // Never hand out a blob the kernel would refuse.
    Weights::parse(&blob).map_err(|e| anyhow::anyhow!("the quantized blob does not pass the kernel's checks: {e}"))?;
    let lowered = int8_predictions(&blob, data, n)?;
    let offset_cost = OffsetCost {
        later: (agreement(&plain, &float).0, agreement(&lowered, &float).0),
        float: calibration_row(&float, data),
        plain: calibration_row(&plain, data),
        offset: calibration_row(&lowered, data),
    };
    let layers = layer_report(model, &blob, &act, data, n.min(64))?;
    Ok(Quantized {
        blob,
        tried,
        kept,
        head_offset,
        offset_cost,
        layers,
    })
}

/// SQNR of every layer's int8 output against the float output on `n` samples.
fn layer_report(
    model: &FloatModel,
    blob: &[u8],
    act: &[Option<QParams>],
    data: &Shard,
    n: usize,
) -> Result<Vec<LayerReport>> {
    let weights = Weights::parse(blob).map_err(|e| anyhow::anyhow!("blob: {e}"))?;
    let int8 = Model::new(weights);
    let mut ws = Box::new(Workspace::new());
    let mut signal = [0f64; LAYER_COUNT];
    let mut noise = [0f64; LAYER_COUNT];
    for i in 0..n {
        let f = model.forward(&input_tensor(&[data.input(i)], &Device::Cpu)?, true)?;
        // Float outputs are [1][C][H][W]; the kernel's are channels-last.
        let floats: Vec<Option<Vec<f32>>> = f
            .outputs
            .iter()
            .map(|o| {
                o.as_ref()
                    .and_then(|t| t.permute((0, 2, 3, 1)).ok()?.flatten_all().ok()?.to_vec1().ok())
            })
            .collect();
        let raster = Raster::from_slice(data.input(i)).context("raster size")?;
        let mut eom = Eom::free();
        int8.predict_observed(&raster, &mut ws, &mut eom, |k, q| {
            if let (Some(qp), Some(Some(fv))) = (act[k], floats.get(k)) {
                if q.len() == fv.len() {
                    for (&qi, &fi) in q.iter().zip(fv) {
                        let d = qp.dequantize(qi as i32);
                        signal[k] += (fi as f64).powi(2);
                        noise[k] += (d - fi as f64).powi(2);
                    }
                }
            }
        })
        .map_err(|e| anyhow::anyhow!("inference: {e}"))?;
    }
    Ok(LAYERS
        .iter()
        .enumerate()
        .map(|(k, l)| LayerReport {
            name: l.name,
            output: act[k],
            sqnr_db: (noise[k] > 0.0 && signal[k] > 0.0).then(|| 10.0 * (signal[k] / noise[k]).log10()),
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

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
        let (codes, scales) = channel_weights_fitting(&w, 2, &bias, in_scale);
        assert_eq!(scales[1], plain[1]);
        assert_eq!(codes[depth..], plain_codes[depth..]);
        for c in 0..2 {
            let code = (bias[c] as f64 / (in_scale * scales[c])).round();
            assert!(code.abs() <= (1u64 << 30) as f64, "channel {c}: {code}");
            let abs_sum: u64 = codes[c * depth..(c + 1) * depth]
                .iter()
                .map(|&q| q.unsigned_abs() as u64)
                .sum();
            assert!(eomap::quant::accumulation_fits(code as i32, abs_sum, -128));
        }
    }
}
