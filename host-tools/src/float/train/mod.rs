//! Training with the paper's losses.
//!
//! `L = L_rec + γ_h·L_h + L_s + γ_u·L_u` with, over the cells of a batch
//! (every Σ of the paper taken as a **mean over all cells of all scenes in
//! the batch**, so the weights do not depend on the batch or grid size):
//!
//! - `L_rec = mean (P - E)²`
//! - `L_h = mean sigmoid(β (P - E))` — the hard loss: never late
//! - `L_s = -mean P / T` — the soft loss: not too early
//! - `L_u = mean M · sigmoid(β (P - E))` — the unseen loss
//!
//! `β = 100`, `γ_h = γ_u = 1000`. `L_s` is divided by the horizon `T`: with
//! `-mean P` alone, `L_rec + L_s` balance at `P = E + 1/2`, half a step
//! late, outside the 0.05-step band where `σ(β(P - E))` still has a gradient,
//! so the hard loss never catches those cells (measured: validation MR 4.6 %
//! after one epoch, mostly off-road cells held at P ≈ 0.5). Divided by `T`,
//! the balance is at `E + 1/60`, inside the band, and the hard loss settles
//! each cell about 0.1 step early, which the `U5F3` output (1/8 step,
//! rounded down) keeps on the safe side.
//!
//! These are the defaults; [`LossWeights`] (flags of `eomap train`) moves
//! every weight and can count lateness linearly instead (`--late linear`,
//! the pinball loss), so the balance can be swept as a family.
//!
//! Optimiser: Adam ([`adam`]). The run is split by what each part owns:
//! the losses ([`loss`]), the optimiser, the checkpoint that makes a run
//! resumable ([`checkpoint`]), the typed training curve ([`curve`]) and the
//! loop here.

pub mod adam;
pub mod checkpoint;
pub mod curve;
pub mod loss;

use crate::data::shard::{self, Shard};
use crate::eval::metrics::{Metrics, Row};
use crate::float::model::{input_tensor, FloatModel, HeadKind};
use anyhow::{bail, Result};
use candle_core::{Device, Tensor};
use curve::{Curve, LossMeans, Validation};
use eomap::geometry::GRID;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

pub use adam::Adam;
pub use loss::{cdf_loss, losses, Ablation, Late, LossWeights, Losses, BETA, GAMMA_HARD, GAMMA_UNSEEN};

/// Settings of a run (the flags of `eomap train`; the defaults are the
/// documented recipe of `weights/MODEL.md`).
#[derive(Clone, Debug, clap::Args)]
pub struct TrainConfig {
    /// Training data directory; repeat the flag to train on several at once.
    #[arg(long, required = true)]
    pub data: Vec<PathBuf>,
    /// Validation data, evaluated after every epoch.
    #[arg(long)]
    pub val: Option<PathBuf>,
    /// Where the weights go (safetensors).
    #[arg(long)]
    pub out: PathBuf,
    /// Passes over the training data.
    #[arg(long, default_value_t = 3, value_parser = crate::flags::at_least_one)]
    pub epochs: usize,
    /// Seed of initialisation and shuffling.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Samples per step.
    #[arg(long, default_value_t = 16, value_parser = crate::flags::at_least_one)]
    pub batch: usize,
    /// Adam learning rate, in (0, 1].
    #[arg(long, default_value_t = 3e-4, value_parser = crate::flags::learning_rate)]
    pub lr: f64,
    /// The balance of the loss terms.
    #[command(flatten)]
    pub loss: LossWeights,
    /// Leave out a loss term or the attention unit (the paper's Table 3).
    #[arg(long, value_enum)]
    pub ablate: Option<Ablation>,
    /// Start from these weights (safetensors) instead of a fresh
    /// initialisation: fine-tuning, for example with `--int8-weights`.
    #[arg(long)]
    pub init: Option<PathBuf>,
    /// Train with every convolution's weights rounded to their int8 grid
    /// (per output channel, straight through) and save them rounded: the
    /// int8 blob then holds the float model's own weights.
    #[arg(long)]
    pub int8_weights: bool,
    /// Use at most this many training samples.
    #[arg(long, value_parser = crate::flags::at_least_one)]
    pub max_samples: Option<usize>,
    /// Steps between checkpoints (and rows of the training curve); every epoch ends with one too.
    #[arg(long, default_value_t = 200, value_parser = crate::flags::at_least_one)]
    pub checkpoint_every: usize,
    /// Stop after this many steps in total.
    #[arg(long, value_parser = crate::flags::at_least_one)]
    pub max_steps: Option<usize>,
    /// What the head predicts: the map (the paper's losses) or the
    /// distribution of the truth (cross-entropy; it refuses the loss flags).
    /// With `--init` of a map model, `cdf` puts a fresh head on its trained body.
    #[arg(long, value_enum, default_value_t)]
    pub head: HeadFlag,
    /// Learning-rate schedule over the run (its length: --max-steps, or all epochs).
    #[arg(long, value_enum, default_value_t)]
    pub schedule: Schedule,
    /// Give the distributional head a table of prior offsets (`FloatModel::prior_offsets`),
    /// zero at the start (a model from `--init` that has one keeps it). It learns at
    /// `PRIOR_OFFSETS_LR_SCALE` times the rate: its entries are logits, the size of the
    /// bias, not of a weight.
    #[arg(long)]
    pub prior_offsets: bool,
}

/// How much faster than the rest the prior offsets learn.
pub const PRIOR_OFFSETS_LR_SCALE: f64 = 100.0;

/// `eomap train --head`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum HeadFlag {
    /// One logit per cell, the map (`HeadKind::Map`), trained with the paper's losses.
    #[default]
    Map,
    /// `Pr(E <= j)` per cell and step (`HeadKind::Cdf`), trained by cross-entropy.
    Cdf,
}

/// Learning-rate schedule.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Schedule {
    /// The same rate throughout.
    Constant,
    /// Half a cosine from the rate down to 1 % of it at the last step (the documented recipe).
    #[default]
    Cosine,
}

impl Schedule {
    /// The rate at step `done` (0-based) of `total`, from the base rate `lr`.
    pub fn rate(self, lr: f64, done: usize, total: usize) -> f64 {
        match self {
            Schedule::Constant => lr,
            Schedule::Cosine => {
                let progress = (done as f64 / total.max(1) as f64).min(1.0);
                let floor = 0.01 * lr;
                floor + 0.5 * (lr - floor) * (1.0 + (std::f64::consts::PI * progress).cos())
            }
        }
    }
}

/// A batch as tensors: input `[B, 8, 64, 64]`, truth `E` and unseen mask `M` `[B, 64, 64]`.
pub fn batch_targets(data: &Shard, idx: &[usize], dev: &Device) -> Result<(Tensor, Tensor, Tensor)> {
    let rasters: Vec<&[i8]> = idx.iter().map(|&i| data.input(i)).collect();
    let x = input_tensor(&rasters, dev)?;
    let e: Vec<f32> = idx
        .iter()
        .flat_map(|&i| data.eom(i).iter().map(|&v| v as f32))
        .collect();
    let m: Vec<f32> = idx
        .iter()
        .flat_map(|&i| data.unseen(i).iter().map(|&v| v as f32))
        .collect();
    let shape = (idx.len(), GRID, GRID);
    Ok((x, Tensor::from_vec(e, shape, dev)?, Tensor::from_vec(m, shape, dev)?))
}

/// Metrics of the float model on a data set (predictions rounded down to `U5F3`).
pub fn evaluate_float(model: &FloatModel, data: &Shard, batch: usize) -> Result<Metrics> {
    let mut metrics = Metrics::default();
    crate::float::predict_bits(model, data, data.len(), batch, |i, bits| {
        metrics.add_sample(&bits, data, i)
    })?;
    Ok(metrics)
}

/// Paths of the training curve next to the weights.
pub fn curve_paths(out: &Path) -> (PathBuf, PathBuf) {
    (out.with_extension("curve.csv"), out.with_extension("curve.png"))
}

/// Loss sums of the steps since the last curve row.
#[derive(Default)]
struct Window {
    sums: LossMeans,
    steps: usize,
}

impl Window {
    fn add(&mut self, terms: &LossMeans) {
        for (s, t) in self.sums.iter_mut().zip(terms) {
            *s += t;
        }
        self.steps += 1;
    }

    fn mean(&self, k: usize) -> f64 {
        self.sums[k] / self.steps.max(1) as f64
    }
}

/// `eomap train`. Resumes from `OUT.ckpt.safetensors` when it exists.
pub fn train(cfg: &TrainConfig) -> Result<Option<Row>> {
    let dev = Device::Cpu;
    check_flags(cfg)?;
    let (data, val) = read_data(cfg)?;
    let model = set_up_model(cfg, &dev)?;
    let mut adam = Adam::new(model.named_vars(), cfg.lr)?;
    adam.scale_rate(crate::float::model::PRIOR_OFFSETS_NAME, PRIOR_OFFSETS_LR_SCALE);
    // Every output path is checked before the work.
    drop(crate::io::PendingFile::create(&cfg.out)?);
    let mut run = Run {
        cfg,
        dev,
        ckpt: checkpoint::path(&cfg.out),
        settings: checkpoint::settings(cfg, &data),
        csv_path: curve_paths(&cfg.out).0,
        data,
        val,
        model,
        adam,
        start: Instant::now(),
    };
    let (at, curve) = run.resume()?;
    let resumed_at = at.0 * run.steps_per_epoch() + at.1;
    let (total_steps, last_row, curve) = run.epochs(at, curve)?;
    let seconds = run.start.elapsed().as_secs_f64();
    run.model
        .save(&cfg.out, &metadata(cfg, &run.data, &run.model, total_steps, seconds))?;
    let (csv_path, png_path) = curve_paths(&cfg.out);
    crate::io::write_bytes(&csv_path, curve.to_csv().as_bytes())?;
    curve.plot(&png_path)?;
    let _ = std::fs::remove_file(&run.ckpt);
    let trained = total_steps - resumed_at;
    eprintln!(
        "wrote {} ({seconds:.0} s, {total_steps} steps, {:.1} ms per sample per step)",
        cfg.out.display(),
        1000.0 * seconds / (trained.max(1) * cfg.batch) as f64
    );
    Ok(last_row)
}

/// Flags that contradict each other or the head, refused before any work.
fn check_flags(cfg: &TrainConfig) -> Result<()> {
    if cfg.head == HeadFlag::Cdf {
        if cfg.loss != LossWeights::default() {
            bail!("the loss flags balance the map head's losses; --head cdf trains by cross-entropy and takes none");
        }
        if let Some(a @ (Ablation::Hard | Ablation::Soft | Ablation::Unseen)) = cfg.ablate {
            bail!("--ablate {} leaves out a map-head loss; --head cdf has none", a.name());
        }
    }
    if cfg.prior_offsets {
        if cfg.head != HeadFlag::Cdf {
            bail!("--prior-offsets belongs to the distributional head: pass --head cdf");
        }
        if cfg.ablate == Some(Ablation::Prior) {
            bail!("--prior-offsets reads the prior channel, which --ablate prior leaves out");
        }
    }
    Ok(())
}

/// The training set (its first `--max-samples`) and the validation set.
fn read_data(cfg: &TrainConfig) -> Result<(Shard, Option<Shard>)> {
    let mut data = shard::read_dirs(&cfg.data)?;
    if let Some(n) = cfg.max_samples {
        data.ids.truncate(n);
    }
    if data.is_empty() {
        let dirs: Vec<String> = cfg.data.iter().map(|d| d.display().to_string()).collect();
        bail!("{} holds no training sample", dirs.join(" and "));
    }
    let val = cfg.val.as_deref().map(shard::read_dir).transpose()?;
    Ok((data, val))
}

/// The model to train: fresh or `--init`, with the head, the ablation and
/// the prior offsets the flags ask for.
fn set_up_model(cfg: &TrainConfig, dev: &Device) -> Result<FloatModel> {
    let attention = cfg.ablate != Some(Ablation::Attention);
    let prior = cfg.ablate != Some(Ablation::Prior);
    let mut model = match &cfg.init {
        None => FloatModel::new(dev, cfg.seed, attention)?,
        Some(path) => {
            let loaded = FloatModel::load(path, dev)?;
            if (loaded.attention, loaded.prior) != (attention, prior) {
                bail!(
                    "{} was trained with another --ablate than this run's ({}); pass the same",
                    path.display(),
                    cfg.ablate.map_or("none".into(), Ablation::name)
                );
            }
            loaded
        }
    };
    match (cfg.head, model.head) {
        (HeadFlag::Cdf, HeadKind::Map) => model = model.with_cdf_head(cfg.seed)?,
        (HeadFlag::Map, HeadKind::Cdf { .. }) => bail!(
            "{} has a distributional head; fine-tune it with --head cdf",
            cfg.init.as_deref().unwrap_or(Path::new("")).display()
        ),
        _ => {}
    }
    if cfg.prior_offsets {
        model = model.with_prior_offsets()?;
    }
    model.prior = prior;
    model.int8_weights = cfg.int8_weights;
    Ok(model)
}

/// What the training metadata of the saved weights records.
fn metadata(
    cfg: &TrainConfig,
    data: &Shard,
    model: &FloatModel,
    total_steps: usize,
    seconds: f64,
) -> HashMap<String, String> {
    let mut meta = HashMap::new();
    meta.insert("data".into(), data.source.clone());
    meta.insert("seed".into(), cfg.seed.to_string());
    meta.insert("epochs".into(), cfg.epochs.to_string());
    meta.insert("samples".into(), data.len().to_string());
    meta.insert("ablate".into(), cfg.ablate.map(Ablation::name).unwrap_or_default());
    meta.insert(
        "loss".into(),
        match model.head {
            HeadKind::Map => cfg.loss.flags(),
            HeadKind::Cdf { .. } => "cross-entropy of Pr(E <= j)".into(),
        },
    );
    if let HeadKind::Cdf { lambda } = model.head {
        meta.insert(crate::float::model::CDF_LAMBDA_KEY.into(), lambda.to_string());
    }
    if cfg.int8_weights {
        meta.insert("weights".into(), "int8 grid".into());
    }
    if let Some(init) = &cfg.init {
        meta.insert("init".into(), init.display().to_string());
    }
    meta.insert("steps".into(), total_steps.to_string());
    meta.insert("wall_seconds".into(), format!("{seconds:.0}"));
    meta
}

/// One training run: its data, model, optimiser and checkpoint.
struct Run<'a> {
    cfg: &'a TrainConfig,
    dev: Device,
    ckpt: PathBuf,
    settings: Vec<(&'static str, String)>,
    csv_path: PathBuf,
    data: Shard,
    val: Option<Shard>,
    model: FloatModel,
    adam: Adam,
    start: Instant,
}

impl Run<'_> {
    fn steps_per_epoch(&self) -> usize {
        self.data.len().div_ceil(self.cfg.batch)
    }

    /// Where the run starts, `(epoch, step in epoch)`, and its curve so far:
    /// the checkpoint's, when one of these settings exists.
    fn resume(&mut self) -> Result<((usize, usize), Curve)> {
        let resumed = checkpoint::resume(&self.ckpt, &self.settings, &self.model, &mut self.adam, &self.dev)?;
        Ok(match resumed {
            Some(r) => {
                eprintln!(
                    "resuming {} at epoch {}, step {}",
                    self.ckpt.display(),
                    r.epoch,
                    r.step_in_epoch
                );
                ((r.epoch, r.step_in_epoch), r.curve)
            }
            None => ((0, 0), Curve::default()),
        })
    }

    fn save(&self, at: (usize, usize), curve: &Curve) -> Result<()> {
        checkpoint::save(&self.ckpt, &self.settings, &self.model, &self.adam, at, curve)?;
        crate::io::write_bytes(&self.csv_path, curve.to_csv().as_bytes())
    }

    fn validate(&self) -> Result<Option<Row>> {
        self.val
            .as_ref()
            .map(|v| Ok(evaluate_float(&self.model, v, 32)?.row()))
            .transpose()
    }

    /// The training loop from `(epoch0, step0)`: the steps taken in all, the
    /// last validation row, and the curve.
    fn epochs(&mut self, (epoch0, mut step0): (usize, usize), mut curve: Curve) -> Result<(usize, Option<Row>, Curve)> {
        let cfg = self.cfg;
        let steps_per_epoch = self.steps_per_epoch();
        let mut total_steps = epoch0 * steps_per_epoch + step0;
        let planned_steps = cfg
            .max_steps
            .map_or(cfg.epochs * steps_per_epoch, |n| n.min(cfg.epochs * steps_per_epoch));
        let mut last_row = None;
        let mut stopped = false;
        for epoch in epoch0..cfg.epochs {
            let mut order: Vec<usize> = (0..self.data.len()).collect();
            order.shuffle(&mut ChaCha8Rng::seed_from_u64(
                cfg.seed ^ (epoch as u64).wrapping_mul(0x9E37_79B9),
            ));
            let bar = crate::progress(steps_per_epoch as u64, &format!("epoch {}", epoch + 1));
            bar.set_position(step0 as u64);
            // The epoch's running means (the progress bar) and the curve's window since its last row.
            let (mut epoch_sums, mut window) = (Window::default(), Window::default());
            for (step, idx) in order.chunks(cfg.batch).enumerate().skip(step0) {
                let (x, e, m) = batch_targets(&self.data, idx, &self.dev)?;
                self.adam.lr = cfg.schedule.rate(cfg.lr, total_steps, planned_steps);
                let out = self.model.forward(&x, false)?;
                let l = if self.model.head != HeadKind::Map {
                    let total = loss::cdf_loss(&out.logit, &e, &crate::float::model::free_mask(&x)?)?;
                    // The paper's terms are not computed: the curve's `loss` column is the cross-entropy.
                    Losses { terms: [0.0; 4], total }
                } else {
                    losses(&out.steps, &e, &m, &cfg.loss, cfg.ablate)?
                };
                self.adam.step(&l.total)?;
                let total = l.total.to_scalar::<f32>()? as f64;
                if !total.is_finite() {
                    bail!("the loss diverged at epoch {epoch}, step {step}");
                }
                let terms = [
                    total,
                    l.terms[0] as f64,
                    l.terms[1] as f64,
                    l.terms[2] as f64,
                    l.terms[3] as f64,
                ];
                epoch_sums.add(&terms);
                window.add(&terms);
                total_steps += 1;
                bar.inc(1);
                if step % 10 == 0 {
                    let m = |k| epoch_sums.mean(k);
                    bar.set_message(format!(
                        "ep {} L {:.2} rec {:.2} h {:.4} s {:.2} u {:.5}",
                        epoch + 1,
                        m(0),
                        m(1),
                        m(2),
                        m(3),
                        m(4)
                    ));
                }
                if cfg.max_steps.is_some_and(|n| total_steps >= n) {
                    // Stopped inside an epoch: the final row is validated here.
                    bar.finish();
                    last_row = self.validate()?;
                    curve.push(
                        epoch + 1,
                        total_steps,
                        &window.sums,
                        window.steps,
                        last_row.as_ref().map(Validation::from),
                    );
                    stopped = true;
                    break;
                }
                if (step + 1) % cfg.checkpoint_every == 0 && step + 1 < steps_per_epoch {
                    curve.push(epoch + 1, total_steps, &window.sums, window.steps, None);
                    window = Window::default();
                    self.save((epoch, step + 1), &curve)?;
                }
            }
            if stopped {
                break;
            }
            bar.finish();
            step0 = 0;
            last_row = self.validate()?;
            if let Some(row) = &last_row {
                eprintln!(
                    "epoch {}: loss {:.3}; validation MR {:.2}% UR0.3 {:.1}% UR0.5 {:.1}% UR0.7 {:.1}% aggressiveness {:.2} ({:.0} s)",
                    epoch + 1,
                    epoch_sums.mean(0),
                    row.mr,
                    row.ur_03,
                    row.ur_05,
                    row.ur_07,
                    row.aggressiveness,
                    self.start.elapsed().as_secs_f64()
                );
            }
            curve.push(
                epoch + 1,
                total_steps,
                &window.sums,
                window.steps,
                last_row.as_ref().map(Validation::from),
            );
            self.save((epoch + 1, 0), &curve)?;
        }
        Ok((total_steps, last_row, curve))
    }
}
