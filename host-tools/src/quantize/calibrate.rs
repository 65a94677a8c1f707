//! Calibration: the float model's activations on real samples, and the
//! activation grids chosen from them (per tensor, asymmetric, of the blob's
//! [`ActivationBits`]; shared where the contract ties two tensors to one scale).

use crate::data::shard::{batches, Shard};
use crate::float::model::{input_tensor, FloatModel};
use anyhow::Result;
use candle_core::{Device, Tensor};
use eomap::arch::{LayerKind, INPUT, LAYERS, LAYER_COUNT, NONE};
use eomap::blob::{RASTER_SCALE, RASTER_ZERO_POINT};
use eomap::ops::ActivationBits;

/// The head's logit range its table index covers: below -6, `31 · sigmoid`
/// is under 1/8 step (0 in `U5F3`); above 3.5 it is over `T` (clamped).
pub const HEAD_LOGIT_RANGE: (f32, f32) = (-6.0, 3.5);

/// The distributional head's logit range its table covers: a bin's
/// probability counts against `λ` per step of aggressiveness, and the
/// frontier's `λ` go down to 1e-4; `sigmoid(-10) = 4.5e-5` is below that,
/// and `1 − sigmoid(10)` as small.
pub const CDF_LOGIT_RANGE: (f32, f32) = (-10.0, 10.0);

/// How an activation range is chosen from calibration values.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RangeMethod {
    /// The observed minimum and maximum.
    MinMax,
    /// The 0.01 % and 99.99 % quantiles.
    Percentile,
    /// The clipping range (shrunk from min/max) with the least mean squared error on the grid.
    Mse,
}

impl RangeMethod {
    /// All methods, in the order tried.
    pub const ALL: [RangeMethod; 3] = [RangeMethod::MinMax, RangeMethod::Percentile, RangeMethod::Mse];
}

/// Per-layer float output values seen on the calibration set (a bounded reservoir) and exact extremes.
#[derive(Clone, Debug, Default)]
pub struct Observed {
    min: f32,
    max: f32,
    sample: Vec<f32>,
}

/// Asymmetric parameters of a tensor: its grid of `bits` codes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct QParams {
    /// Real value of one step.
    pub scale: f64,
    /// Code of real 0.
    pub zero_point: i32,
    /// The codes' width (for the head's table index: the kernel's widest, unused).
    pub bits: ActivationBits,
}

impl QParams {
    /// Parameters covering `[lo, hi]` (widened to contain 0) with the codes of `bits`.
    pub fn from_range(lo: f32, hi: f32, bits: ActivationBits) -> Self {
        let (lo, hi) = (lo.min(0.0) as f64, hi.max(0.0) as f64);
        let (min, max) = (bits.min() as f64, bits.max() as f64);
        let scale = ((hi - lo) / (max - min)).max(1e-8);
        let zero_point = (min - lo / scale).round().clamp(min, max) as i32;
        Self {
            scale,
            zero_point,
            bits,
        }
    }

    /// A table index over `[lo, hi]` (widened to contain 0) with `len`
    /// entries: one index per `scale`, `zero_point` the index of 0.
    pub fn index_range(lo: f32, hi: f32, len: usize) -> Self {
        let (lo, hi) = (lo.min(0.0) as f64, hi.max(0.0) as f64);
        let last = len.max(2) as f64 - 1.0;
        let scale = ((hi - lo) / last).max(1e-8);
        let zero_point = (-lo / scale).round().clamp(0.0, last) as i32;
        Self {
            scale,
            zero_point,
            bits: ActivationBits::MAX_WIDTH,
        }
    }

    /// The code of `v`.
    pub fn quantize(&self, v: f32) -> i32 {
        ((v as f64 / self.scale).round() as i32 + self.zero_point).clamp(self.bits.min(), self.bits.max())
    }

    /// The real value of code `q`.
    pub fn dequantize(&self, q: i32) -> f64 {
        (q - self.zero_point) as f64 * self.scale
    }

    /// [`Self::quantize`] then [`Self::dequantize`], element-wise on a
    /// tensor: `t` rounded to this grid, in real units.
    pub fn round_trip(&self, t: &Tensor) -> Result<Tensor> {
        self.round_trip_finer(t, 0)
    }

    /// [`Self::round_trip`] on a grid `2^extra_bits` times finer over the
    /// same range (a `bits + extra_bits`-bit activation): what a wider
    /// activation type would buy, measured without building it.
    pub fn round_trip_finer(&self, t: &Tensor, extra_bits: u32) -> Result<Tensor> {
        let steps = (1u64 << extra_bits.min(24)) as f64;
        let (scale, z) = (self.scale / steps, self.zero_point as f64 * steps);
        let (min, max) = (self.bits.min() as f64, self.bits.max() as f64);
        let codes = ((t / scale)?.round()? + z)?.clamp(min * steps, (max + 1.0) * steps - 1.0)?;
        Ok(((codes - z)? * scale)?)
    }
}

/// Calibration: the float model's layer outputs over (up to) `limit` samples.
pub fn observe(model: &FloatModel, data: &Shard, limit: usize) -> Result<Vec<Observed>> {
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
    for idx in batches(n, 8) {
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

fn choose_range(ob: &Observed, method: RangeMethod, bits: ActivationBits) -> (f32, f32) {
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
                let q = QParams::from_range(lo, hi, bits);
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

/// The grids [`activation_params`] makes, besides the range method.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Grids {
    /// Entries of the head's table.
    pub head_len: usize,
    /// Which head the table is for (the logit range it covers).
    pub head: eomap::arch::HeadKind,
    /// Width of every activation.
    pub bits: ActivationBits,
    /// Every activation range is widened by this factor about 0 (1: as
    /// chosen): room for activations past what calibration saw.
    pub headroom: f32,
}

/// [`Grids::headroom`] by default: 1.25. Decided on the decision set (seed
/// 3) for the shipped weights at 12 bits: with the ranges as calibrated,
/// activations past them clamp and 0.0022 % of decided cells came out later
/// than float by more than one code (up to 8 codes); at 1.25, none (at most
/// one code); wider grids are coarser, and lateness returns (0.0001 % at
/// 1.5, 0.0019 % at 1.75, 0.0024 % at 2, `docs/log/2026-12-22-model-card.md`).
pub const DEFAULT_HEADROOM: f32 = 1.25;

/// The headrooms [`activation_params`] accepts: from none to a factor of 4
/// (two bits of the grid).
pub const HEADROOMS: core::ops::RangeInclusive<f32> = 1.0..=4.0;

/// Output quantization of every layer for a range method, on `grids`: each
/// activation's range widened by the headroom, on codes of its width; the
/// head's is the index of its table ([`QParams::index_range`]), over its own
/// logit range.
pub fn activation_params(obs: &[Observed], method: RangeMethod, grids: &Grids) -> Vec<Option<QParams>> {
    let Grids {
        head_len,
        head,
        bits,
        headroom,
    } = *grids;
    let groups = shared_groups();
    let mut ranges: Vec<(f32, f32)> = obs
        .iter()
        .map(|o| {
            let (lo, hi) = choose_range(o, method, bits);
            (lo * headroom, hi * headroom)
        })
        .collect();
    // The head's logit only matters where the output is not saturated: outside
    // HEAD_LOGIT_RANGE it is 0 or T in U5F3. Clipping there spends the table's indices where they count.
    let (lo, hi) = match head {
        eomap::arch::HeadKind::Map => HEAD_LOGIT_RANGE,
        eomap::arch::HeadKind::Distribution => CDF_LOGIT_RANGE,
    };
    for (r, l) in ranges.iter_mut().zip(LAYERS.iter()) {
        if l.kind == LayerKind::Head {
            *r = (r.0.max(lo), r.1.min(hi));
        }
    }
    (0..LAYER_COUNT)
        .map(|i| match LAYERS[i].kind {
            LayerKind::Softmax => None,
            LayerKind::Head => Some(QParams::index_range(ranges[i].0, ranges[i].1, head_len)),
            _ => {
                let (lo, hi) = (0..LAYER_COUNT)
                    .filter(|&j| groups[j] == groups[i] && LAYERS[j].kind != LayerKind::Softmax)
                    .map(|j| ranges[j])
                    .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), (lo, hi)| {
                        (a.min(lo), b.max(hi))
                    });
                Some(QParams::from_range(lo, hi, bits))
            }
        })
        .collect()
}

/// The grid of what feeds input `slot`: the raster's (int8 at 1/127, at
/// any width), or an earlier layer's output grid.
pub fn input_params(slot: u8, act: &[Option<QParams>]) -> QParams {
    match slot {
        INPUT => QParams {
            scale: RASTER_SCALE as f64,
            zero_point: RASTER_ZERO_POINT,
            bits: ActivationBits::INT8,
        },
        i => act[i as usize].unwrap_or(QParams {
            scale: 1.0,
            zero_point: 0,
            bits: ActivationBits::INT8,
        }),
    }
}
