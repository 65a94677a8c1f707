//! The float model: the U-Net in candle built from the kernel's spec, its
//! training, the head margin and the ONNX export. Depends on
//! [`crate::data`] and [`crate::eval`].

pub mod im2col;
pub mod margin;
pub mod model;
pub mod onnx;
pub mod train;
pub mod weight_grid;

use crate::data::shard::{batches, Shard};
use crate::eval::metrics::{Metrics, Row};
use crate::eval::Method;
use anyhow::Result;
use candle_core::Tensor;
use model::FloatModel;
use std::path::Path;

/// The float model as a [`Method`] (candle on the CPU, one sample at a time;
/// candle parallelises inside each convolution).
pub struct FloatMethod {
    model: FloatModel,
    /// The physics floor its maps get, as the kernel's (`eomap::ops::floor`).
    floor: Option<eomap::ops::floor::Floor>,
}

impl FloatMethod {
    /// Loads weights, refusing missing or misshapen tensors.
    pub fn load(path: &Path) -> Result<Self> {
        Ok(Self {
            model: FloatModel::load(path, &candle_core::Device::Cpu)?,
            floor: None,
        })
    }

    /// The kernel's kind of the model's head.
    pub fn head(&self) -> eomap::arch::HeadKind {
        self.model.head.kind()
    }

    /// The same model with its maps floored by the physics prior as `floor`
    /// says (a blob's floor, so that float and int8 are compared with the same
    /// decision rule).
    pub fn with_floor(self, floor: Option<eomap::ops::floor::Floor>) -> Self {
        Self { floor, ..self }
    }

    /// Its [`CrossEntropy`] over `data` (`None` for a map head).
    pub fn cross_entropy(&self, data: &Shard) -> Result<Option<CrossEntropy>> {
        cross_entropy(&self.model, data, data.len())
    }
}

impl Method for FloatMethod {
    fn name(&self) -> &str {
        "float"
    }
    fn predict(&self, data: &Shard, i: usize) -> Result<Vec<u8>> {
        let x = model::input_tensor(&[data.input(i)], &candle_core::Device::Cpu)?;
        let out = self.model.forward(&x, false)?;
        let mut bits = model::to_bits(&out.steps)?.remove(0);
        if let Some(floor) = self.floor {
            crate::eval::frontier::floor_by_prior(&mut bits, data.input(i), floor);
        }
        Ok(bits)
    }
}

/// The float model's maps (U5F3 bits) of the first `n` samples, `batch` at
/// a time, each handed to `each(i, bits)`: the one batch loop of float inference.
pub fn predict_bits(
    model: &FloatModel,
    data: &Shard,
    n: usize,
    batch: usize,
    mut each: impl FnMut(usize, Vec<u8>),
) -> Result<()> {
    let dev = candle_core::Device::Cpu;
    for idx in batches(n.min(data.len()), batch) {
        let rasters: Vec<&[i8]> = idx.iter().map(|&i| data.input(i)).collect();
        let out = model.forward(&model::input_tensor(&rasters, &dev)?, false)?;
        for (&i, bits) in idx.iter().zip(model::to_bits(&out.steps)?) {
            each(i, bits);
        }
    }
    Ok(())
}

/// A distributional head's mean binary cross-entropy on a data set: the
/// score it is trained on ([`train::loss::cdf_loss`]), which no trade-off
/// moves. Lower is better; held-out sets against the training set show how
/// far the model generalises.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct CrossEntropy {
    /// Over every decided cell (not occupied now) and bin, nats.
    pub all: f64,
    /// Over the decided cells an unseen vehicle reaches, nats.
    pub unseen: f64,
    /// Cell-bin terms counted, all and on unseen vehicles' cells.
    pub terms: (u64, u64),
}

/// [`CrossEntropy`] of a distributional `model` over the first `n` samples
/// of `data`; `None` for a map head, which predicts no probabilities. Each
/// term is `softplus(z_j) − 1[E ≤ j] · z_j` of bin `j`'s logit `z_j`.
pub fn cross_entropy(model: &FloatModel, data: &Shard, n: usize) -> Result<Option<CrossEntropy>> {
    if model.head == model::HeadKind::Map {
        return Ok(None);
    }
    let dev = candle_core::Device::Cpu;
    let cells = eomap::geometry::CELLS;
    let (mut sum, mut unseen_sum, mut terms, mut unseen_terms) = (0f64, 0f64, 0u64, 0u64);
    for idx in batches(n.min(data.len()), 8) {
        let rasters: Vec<&[i8]> = idx.iter().map(|&i| data.input(i)).collect();
        let logit = model.forward(&model::input_tensor(&rasters, &dev)?, false)?.logit;
        let bins = logit.dim(1)?;
        let z: Vec<f32> = logit.flatten_all()?.to_vec1()?;
        for (b, &i) in idx.iter().enumerate() {
            let (eom, unseen) = (data.eom(i), data.unseen(i));
            for (cell, decided) in data.decided(i).into_iter().enumerate() {
                if !decided {
                    continue;
                }
                let (e, hidden) = (eom.get(cell).copied(), unseen.get(cell).is_some_and(|&u| u != 0));
                for j in 0..bins {
                    let Some(&zj) = z.get((b * bins + j) * cells + cell) else {
                        continue;
                    };
                    let (zj, y) = (zj as f64, e.is_some_and(|e| e as usize <= j));
                    let term = zj.max(0.0) + (-zj.abs()).exp().ln_1p() - if y { zj } else { 0.0 };
                    sum += term;
                    terms += 1;
                    if hidden {
                        unseen_sum += term;
                        unseen_terms += 1;
                    }
                }
            }
        }
    }
    let mean = |s: f64, n: u64| if n == 0 { 0.0 } else { s / n as f64 };
    Ok(Some(CrossEntropy {
        all: mean(sum, terms),
        unseen: mean(unseen_sum, unseen_terms),
        terms: (terms, unseen_terms),
    }))
}

/// The float model's maps (U5F3 bits) of every sample of `data` with the
/// head's logit lowered by each of `shifts` (as `eomap margin` lowers the
/// bias): one forward pass per sample, the head's sigmoid once per shift,
/// through the same ops as [`FloatModel::forward`] (a shift of 0 gives its maps).
pub fn head_bias_maps(model: &FloatModel, data: &Shard, shifts: &[f64]) -> Result<Vec<(f64, Vec<Vec<u8>>)>> {
    knob_maps(model, data, shifts, head_logit, head_bias_map)
}

/// [`head_bias_maps`]' metrics over `data`, one row per shift, without
/// keeping the maps (what `eomap margin` bisects over).
pub fn head_bias_rows(model: &FloatModel, data: &Shard, shifts: &[f64]) -> Result<Vec<Row>> {
    knob_rows(model, data, shifts, head_logit, head_bias_map)
}

/// A distributional model's maps (U5F3 bits) of every sample of `data` at
/// each trade-off of `lambdas` ([`model::cdf_steps`]): one forward pass per
/// sample, the decision once per trade-off (the model's own gives its maps),
/// made cell by cell on the distribution read out once ([`KeptCells`]),
/// not by tensor ops per trade-off: the same maps, the frontier's largest
/// cost before.
pub fn tradeoff_maps(model: &FloatModel, data: &Shard, lambdas: &[f64]) -> Result<Vec<(f64, Vec<Vec<u8>>)>> {
    use rayon::prelude::*;
    let dev = candle_core::Device::Cpu;
    let mut out: Vec<(f64, Vec<Vec<u8>>)> = lambdas.iter().map(|&l| (l, Vec::with_capacity(data.len()))).collect();
    for idx in batches(data.len(), 8) {
        let rasters: Vec<&[i8]> = idx.iter().map(|&i| data.input(i)).collect();
        let input = model::input_tensor(&rasters, &dev)?;
        let c = model::cdf_of(&model.forward(&input, false)?.logit)?;
        let (b, options, h, w) = c.dims4()?;
        let cells = h * w;
        let c: Vec<f32> = c.flatten_all()?.to_vec1()?;
        let mask: Vec<f32> = model::free_mask(&input)?.flatten_all()?.to_vec1()?;
        let maps: Vec<Vec<Vec<u8>>> = (0..b)
            .into_par_iter()
            .map(|s| {
                let c = c
                    .get(s * options * cells..(s + 1) * options * cells)
                    .unwrap_or_default();
                let mask = mask.get(s * cells..(s + 1) * cells).unwrap_or_default();
                let kept = KeptCells::new(c, mask, options);
                lambdas.iter().map(|&l| kept.decide(l)).collect()
            })
            .collect();
        for sample in maps {
            for ((_, maps), map) in out.iter_mut().zip(sample) {
                maps.push(map);
            }
        }
    }
    Ok(out)
}

/// One sample's distribution `c` (`[options][cells]`, f32, from
/// [`model::cdf_of`]) on the cells its mask keeps, gathered once, to decide
/// at many trade-offs ([`KeptCells::decide`]).
pub struct KeptCells {
    cells: usize,
    options: usize,
    /// The cells the mask keeps (the others are 0 at any trade-off).
    kept: Vec<usize>,
    /// `[options][kept]`.
    rows: Vec<f32>,
}

impl KeptCells {
    /// Gathers `c` on the cells where `mask` is not 0.
    pub fn new(c: &[f32], mask: &[f32], options: usize) -> Self {
        let cells = mask.len();
        let kept: Vec<usize> = (0..cells).filter(|&cell| mask[cell] != 0.0).collect();
        let rows = (0..options)
            .flat_map(|k| {
                kept.iter()
                    .map(move |&cell| c.get(k * cells + cell).copied().unwrap_or(0.0))
            })
            .collect();
        Self {
            cells,
            options,
            kept,
            rows,
        }
    }

    /// [`model::cdf_steps`] at `lambda` in plain loops, the same f32
    /// arithmetic and the same tie rule (the first of the largest
    /// `λ·k − c_k`, as candle's `argmax`): U5F3 bits.
    pub fn decide(&self, lambda: f64) -> Vec<u8> {
        let n = self.kept.len();
        let row = |k: usize| self.rows.get(k * n..(k + 1) * n).unwrap_or_default();
        let mut best: Vec<f32> = row(0).iter().map(|&c0| 0.0f32 - c0).collect();
        let mut best_k = vec![0u8; n];
        for k in 1..self.options {
            let lk = (lambda * k as f64) as f32;
            for ((b, bk), &ck) in best.iter_mut().zip(best_k.iter_mut()).zip(row(k)) {
                let v = lk - ck;
                if *b < v {
                    (*b, *bk) = (v, k as u8);
                }
            }
        }
        let mut out = vec![0u8; self.cells];
        for (&cell, &k) in self.kept.iter().zip(&best_k) {
            out[cell] = eomap::eom::quantize_time(k as f32).to_bits();
        }
        out
    }
}

/// [`tradeoff_maps`]' metrics over `data`, one row per trade-off, without
/// keeping the maps (what `eomap margin` bisects over).
pub fn tradeoff_rows(model: &FloatModel, data: &Shard, lambdas: &[f64]) -> Result<Vec<Row>> {
    knob_rows(model, data, lambdas, model::cdf_of, model::cdf_steps)
}

/// A map head's curve starts from its logit as it is.
fn head_logit(logit: &Tensor) -> Result<Tensor> {
    Ok(logit.clone())
}

/// A map head's map with its logit lowered by `shift`.
fn head_bias_map(logit: &Tensor, mask: &Tensor, shift: f64) -> Result<Tensor> {
    model::head_steps(&(logit - shift)?, mask)
}

/// Every map of [`for_each_knob_map`], kept per knob.
fn knob_maps(
    model: &FloatModel,
    data: &Shard,
    knobs: &[f64],
    prepare: impl Fn(&Tensor) -> Result<Tensor>,
    map_at: impl Fn(&Tensor, &Tensor, f64) -> Result<Tensor>,
) -> Result<Vec<(f64, Vec<Vec<u8>>)>> {
    let mut out: Vec<(f64, Vec<Vec<u8>>)> = knobs.iter().map(|&k| (k, Vec::with_capacity(data.len()))).collect();
    for_each_knob_map(model, data, knobs, prepare, map_at, |knob, _, bits| {
        out[knob].1.push(bits)
    })?;
    Ok(out)
}

/// The metrics of every map of [`for_each_knob_map`], one row per knob.
fn knob_rows(
    model: &FloatModel,
    data: &Shard,
    knobs: &[f64],
    prepare: impl Fn(&Tensor) -> Result<Tensor>,
    map_at: impl Fn(&Tensor, &Tensor, f64) -> Result<Tensor>,
) -> Result<Vec<Row>> {
    let mut metrics: Vec<Metrics> = knobs.iter().map(|_| Metrics::default()).collect();
    for_each_knob_map(model, data, knobs, prepare, map_at, |knob, sample, bits| {
        metrics[knob].add_sample(&bits, data, sample)
    })?;
    Ok(metrics.iter().map(Metrics::row).collect())
}

/// The one batch loop of the operating curves: per batch one forward pass,
/// `prepare(head logit)` once, then `map_at(prepared, mask, knob)` per knob,
/// each sample's map handed to `visit(knob index, sample index, bits)` in
/// sample order.
fn for_each_knob_map(
    model: &FloatModel,
    data: &Shard,
    knobs: &[f64],
    prepare: impl Fn(&Tensor) -> Result<Tensor>,
    map_at: impl Fn(&Tensor, &Tensor, f64) -> Result<Tensor>,
    mut visit: impl FnMut(usize, usize, Vec<u8>),
) -> Result<()> {
    let dev = candle_core::Device::Cpu;
    for idx in batches(data.len(), 8) {
        let rasters: Vec<&[i8]> = idx.iter().map(|&i| data.input(i)).collect();
        let input = model::input_tensor(&rasters, &dev)?;
        let prepared = prepare(&model.forward(&input, false)?.logit)?;
        let mask = model::free_mask(&input)?;
        for (k, &knob) in knobs.iter().enumerate() {
            for (&sample, bits) in idx.iter().zip(model::to_bits(&map_at(&prepared, &mask, knob)?)?) {
                visit(k, sample, bits);
            }
        }
    }
    Ok(())
}

/// The U-Net on the frontier (`eval::frontier`, a layer below this one).
impl crate::eval::frontier::FloatMaps for FloatModel {
    fn own_tradeoff(&self) -> Option<f64> {
        match self.head {
            model::HeadKind::Map => None,
            model::HeadKind::Cdf { lambda } => Some(lambda),
        }
    }

    fn head_bias_maps(&self, data: &Shard, shifts: &[f64]) -> Result<Vec<(f64, Vec<Vec<u8>>)>> {
        head_bias_maps(self, data, shifts)
    }

    fn tradeoff_maps(&self, data: &Shard, lambdas: &[f64]) -> Result<Vec<(f64, Vec<Vec<u8>>)>> {
        tradeoff_maps(self, data, lambdas)
    }
}
