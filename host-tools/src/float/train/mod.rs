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
//! Optimiser: Adam (β1 0.9, β2 0.999, ε 1e-8), written out here so that its
//! moments go into the checkpoint and an interrupted run resumes exactly.

use crate::commands::drivable;
use crate::eval::metrics::{Metrics, Row};
use crate::float::model::{input_tensor, save_tensors, to_bits, FloatModel};
use crate::data::shard::{self, Shard};
use anyhow::{bail, Context, Result};
use candle_core::{Device, Tensor, Var};
use eomap::geometry::GRID;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// β of the hard and unseen losses.
pub const BETA: f64 = 100.0;
/// γ_h.
pub const GAMMA_HARD: f64 = 1000.0;
/// γ_u.
pub const GAMMA_UNSEEN: f64 = 1000.0;

/// A loss term or unit left out (the paper's Table 3).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Ablation {
    /// Without L_h.
    Hard,
    /// Without L_s.
    Soft,
    /// Without L_u.
    Unseen,
    /// Without the attention unit.
    Attention,
    /// Without the physics prior input channel (not in the paper).
    Prior,
}

/// Settings of a run.
#[derive(Clone, Debug)]
pub struct TrainConfig {
    /// Training data directory.
    pub data: PathBuf,
    /// Validation data directory.
    pub val: Option<PathBuf>,
    /// Where the final weights go.
    pub out: PathBuf,
    /// Passes over the data.
    pub epochs: usize,
    /// Seed of initialisation and shuffling.
    pub seed: u64,
    /// Samples per step.
    pub batch: usize,
    /// Adam learning rate.
    pub lr: f64,
    /// Left-out term.
    pub ablate: Option<Ablation>,
    /// Use at most this many training samples.
    pub max_samples: Option<usize>,
    /// Steps between checkpoints.
    pub checkpoint_every: usize,
    /// Stop after this many steps in total (for tests and quick measurements).
    pub max_steps: Option<usize>,
    /// How the learning rate changes over the run.
    pub schedule: Schedule,
}

/// Learning-rate schedule.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Schedule {
    /// The same rate throughout.
    #[default]
    Constant,
    /// Half a cosine from the rate down to 1 % of it at the last step.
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

/// The loss terms of one batch.
pub struct Losses {
    /// The weighted sum to minimise.
    pub total: Tensor,
    /// `[L_rec, L_h, L_s, L_u]`, unweighted.
    pub terms: [f32; 4],
}

/// The paper's loss on predictions `p`, truth `e`, unseen mask `m` (all `[B, 64, 64]`, steps).
pub fn losses(p: &Tensor, e: &Tensor, m: &Tensor, ablate: Option<Ablation>) -> Result<Losses> {
    let diff = (p - e)?;
    let rec = diff.sqr()?.mean_all()?;
    let late = candle_nn::ops::sigmoid(&(&diff * BETA)?)?;
    let hard = late.mean_all()?;
    let soft = (p.mean_all()?.neg()? / eomap::geometry::T as f64)?;
    let unseen = (m * &late)?.mean_all()?;
    let mut total = rec.clone();
    if ablate != Some(Ablation::Hard) {
        total = (total + (&hard * GAMMA_HARD)?)?;
    }
    if ablate != Some(Ablation::Soft) {
        total = (total + &soft)?;
    }
    if ablate != Some(Ablation::Unseen) {
        total = (total + (&unseen * GAMMA_UNSEEN)?)?;
    }
    let scalar = |t: &Tensor| -> Result<f32> { Ok(t.to_scalar::<f32>()?) };
    Ok(Losses {
        terms: [scalar(&rec)?, scalar(&hard)?, scalar(&soft)?, scalar(&unseen)?],
        total,
    })
}

/// Adam over a fixed list of variables.
pub struct Adam {
    vars: Vec<(String, Var)>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    t: u64,
    lr: f64,
}

impl Adam {
    const B1: f64 = 0.9;
    const B2: f64 = 0.999;
    const EPS: f64 = 1e-8;

    /// Fresh moments for `vars`.
    pub fn new(vars: Vec<(String, Var)>, lr: f64) -> Result<Self> {
        let zeros = |v: &Var| v.as_tensor().zeros_like();
        let m = vars.iter().map(|(_, v)| zeros(v)).collect::<candle_core::Result<_>>()?;
        let v = vars.iter().map(|(_, v)| zeros(v)).collect::<candle_core::Result<_>>()?;
        Ok(Self { vars, m, v, t: 0, lr })
    }

    /// One update from the gradients of `loss`.
    pub fn step(&mut self, loss: &Tensor) -> Result<()> {
        let grads = loss.backward()?;
        self.t += 1;
        let c1 = 1.0 - Self::B1.powi(self.t as i32);
        let c2 = 1.0 - Self::B2.powi(self.t as i32);
        for (k, (_, var)) in self.vars.iter().enumerate() {
            let Some(g) = grads.get(var.as_tensor()) else { continue };
            // Detached: otherwise each moment keeps the graph of every earlier step alive
            // (measured: 24 GB and the OOM killer after ~300 steps).
            let g = g.detach();
            self.m[k] = ((&self.m[k] * Self::B1)? + (&g * (1.0 - Self::B1))?)?.detach();
            self.v[k] = ((&self.v[k] * Self::B2)? + (g.sqr()? * (1.0 - Self::B2))?)?.detach();
            let update = ((&self.m[k] / c1)? / ((&self.v[k] / c2)?.sqrt()? + Self::EPS)?)?;
            var.set(&(var.as_tensor() - (update * self.lr)?)?.detach())?;
        }
        Ok(())
    }

    fn state(&self) -> Vec<(String, Tensor)> {
        let mut out = Vec::new();
        for (k, (name, _)) in self.vars.iter().enumerate() {
            out.push((format!("adam.m.{name}"), self.m[k].clone()));
            out.push((format!("adam.v.{name}"), self.v[k].clone()));
        }
        out
    }

    fn restore(&mut self, tensors: &HashMap<String, Tensor>, t: u64) -> Result<()> {
        for (k, (name, _)) in self.vars.iter().enumerate() {
            self.m[k] = tensors
                .get(&format!("adam.m.{name}"))
                .context("checkpoint lacks Adam moments")?
                .clone();
            self.v[k] = tensors
                .get(&format!("adam.v.{name}"))
                .context("checkpoint lacks Adam moments")?
                .clone();
        }
        self.t = t;
        Ok(())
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
pub fn evaluate_float(model: &FloatModel, data: &Shard, dev: &Device, batch: usize) -> Result<Metrics> {
    let mut metrics = Metrics::default();
    for start in (0..data.len()).step_by(batch.max(1)) {
        let idx: Vec<usize> = (start..(start + batch).min(data.len())).collect();
        let rasters: Vec<&[i8]> = idx.iter().map(|&i| data.input(i)).collect();
        let out = model.forward(&input_tensor(&rasters, dev)?, false)?;
        for (&i, bits) in idx.iter().zip(to_bits(&out.steps)?) {
            metrics.add(&bits, data.eom(i), data.unseen(i), &drivable(data, i));
        }
    }
    Ok(metrics)
}

/// The curve's first columns: epoch (1-based, in progress for a partial row),
/// steps so far, and the mean loss and terms over the `counted` steps since
/// the previous row (empty when there were none).
fn loss_columns(epoch: usize, steps: usize, sums: &[f64; 5], counted: usize) -> String {
    if counted == 0 {
        return format!("{epoch},{steps},,,,,");
    }
    let m = sums.map(|v| v / counted as f64);
    format!(
        "{epoch},{steps},{:.5},{:.5},{:.6},{:.5},{:.7}",
        m[0], m[1], m[2], m[3], m[4]
    )
}

/// The curve's validation columns, each with its leading comma.
fn val_columns(r: &Row) -> String {
    format!(
        ",{:.4},{:.2},{:.2},{:.2},{:.3}",
        r.mr, r.ur_03, r.ur_05, r.ur_07, r.aggressiveness
    )
}

fn checkpoint_path(out: &Path) -> PathBuf {
    out.with_extension("ckpt.safetensors")
}

/// Paths of the training curve next to the weights.
pub fn curve_paths(out: &Path) -> (PathBuf, PathBuf) {
    (out.with_extension("curve.csv"), out.with_extension("curve.png"))
}

/// The settings a resumed run must share with the run that wrote the
/// checkpoint (they fix the batches, the schedule and the steps), recorded
/// in every checkpoint as `setting.NAME`. `--checkpoint-every` may differ.
fn resume_settings(cfg: &TrainConfig, data: &Shard) -> Vec<(&'static str, String)> {
    vec![
        ("--batch", cfg.batch.to_string()),
        ("--lr", cfg.lr.to_string()),
        ("--schedule", format!("{:?}", cfg.schedule).to_lowercase()),
        ("--seed", cfg.seed.to_string()),
        ("--epochs", cfg.epochs.to_string()),
        ("--max-steps", cfg.max_steps.map_or("none".into(), |n| n.to_string())),
        (
            "--ablate",
            cfg.ablate.map_or("none".into(), |a| format!("{a:?}").to_lowercase()),
        ),
        ("training samples", data.len().to_string()),
        ("training data", data.source.clone()),
    ]
}

/// `eomap train`. Resumes from `OUT.ckpt.safetensors` when it exists.
pub fn train(cfg: &TrainConfig) -> Result<Option<Row>> {
    let dev = Device::Cpu;
    let mut data = shard::read_dir(&cfg.data)?;
    if let Some(n) = cfg.max_samples {
        data.ids.truncate(n);
    }
    if data.is_empty() {
        bail!("{} holds no training sample", cfg.data.display());
    }
    let val = cfg.val.as_deref().map(shard::read_dir).transpose()?;
    let attention = cfg.ablate != Some(Ablation::Attention);
    let mut model = FloatModel::new(&dev, cfg.seed, attention)?;
    model.prior = cfg.ablate != Some(Ablation::Prior);
    let mut adam = Adam::new(model.named_vars(), cfg.lr)?;
    let steps_per_epoch = data.len().div_ceil(cfg.batch);
    let (mut epoch0, mut step0) = (0usize, 0usize);
    let mut resumed_curve = None;

    // Every output path is checked before the work.
    drop(crate::io::PendingFile::create(&cfg.out)?);
    let ckpt = checkpoint_path(&cfg.out);
    let settings = resume_settings(cfg, &data);
    if ckpt.exists() {
        let (tensors, meta) = crate::float::model::read_safetensors(&ckpt, &dev)
            .with_context(|| format!("cannot read checkpoint {}", ckpt.display()))?;
        let num = |k: &str| -> Result<u64> {
            meta.get(k)
                .and_then(|v| v.parse().ok())
                .with_context(|| format!("checkpoint lacks `{k}`"))
        };
        for (name, value) in &settings {
            match meta.get(&format!("setting.{name}")) {
                Some(recorded) if recorded == value => {}
                recorded => bail!(
                    "checkpoint {} was made with {name} = {}, this run has {value}; resume with the same \
                     settings, or delete the checkpoint to start afresh",
                    ckpt.display(),
                    recorded.map_or("(not recorded)", String::as_str)
                ),
            }
        }
        for (name, var) in model.named_vars() {
            var.set(tensors.get(&name).with_context(|| format!("checkpoint lacks {name}"))?)?;
        }
        adam.restore(&tensors, num("adam_t")?)?;
        resumed_curve = meta.get("curve").cloned();
        epoch0 = num("epoch")? as usize;
        step0 = num("step_in_epoch")? as usize;
        eprintln!("resuming {} at epoch {epoch0}, step {step0}", ckpt.display());
    }

    let (csv_path, png_path) = curve_paths(&cfg.out);
    // A resumed run takes its curve from the checkpoint, written in the same atomic file as
    // the weights, so an interruption can neither lose nor repeat a row.
    let mut curve = resumed_curve.unwrap_or_default();
    if curve.is_empty() {
        curve
            .push_str("epoch,step,loss,l_rec,l_h,l_s,l_u,val_mr,val_ur_0.3,val_ur_0.5,val_ur_0.7,val_aggressiveness\n");
    }
    let start = Instant::now();
    let resumed_at = epoch0 * steps_per_epoch + step0;
    let mut total_steps = resumed_at;
    let planned_steps = cfg
        .max_steps
        .map_or(cfg.epochs * steps_per_epoch, |n| n.min(cfg.epochs * steps_per_epoch));
    let mut last_row = None;
    let save_ckpt = |model: &FloatModel, adam: &Adam, epoch: usize, step: usize, curve: &str| -> Result<()> {
        let mut tensors: Vec<(String, Tensor)> = model
            .named_vars()
            .into_iter()
            .map(|(n, v)| (n, v.as_tensor().clone()))
            .collect();
        tensors.extend(adam.state());
        let mut meta = HashMap::new();
        meta.insert("epoch".into(), epoch.to_string());
        meta.insert("step_in_epoch".into(), step.to_string());
        meta.insert("adam_t".into(), adam.t.to_string());
        meta.insert("curve".into(), curve.to_string());
        for (name, value) in &settings {
            meta.insert(format!("setting.{name}"), value.clone());
        }
        save_tensors(&ckpt, &tensors, &meta)?;
        crate::io::write_bytes(&csv_path, curve.as_bytes())
    };

    'epochs: for epoch in epoch0..cfg.epochs {
        let mut order: Vec<usize> = (0..data.len()).collect();
        order.shuffle(&mut ChaCha8Rng::seed_from_u64(
            cfg.seed ^ (epoch as u64).wrapping_mul(0x9E37_79B9),
        ));
        let bar = crate::progress(steps_per_epoch as u64, &format!("epoch {}", epoch + 1));
        bar.set_position(step0 as u64);
        let mut sums = [0f64; 5];
        let mut counted = 0usize;
        // The curve's rows: one per checkpoint, the mean over the steps since the last row.
        let (mut window, mut window_steps) = ([0f64; 5], 0usize);
        for (step, idx) in order.chunks(cfg.batch).enumerate().skip(step0) {
            let (x, e, m) = batch_targets(&data, idx, &dev)?;
            adam.lr = cfg.schedule.rate(cfg.lr, total_steps, planned_steps);
            let out = model.forward(&x, false)?;
            let l = losses(&out.steps, &e, &m, cfg.ablate)?;
            adam.step(&l.total)?;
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
            for k in 0..5 {
                sums[k] += terms[k];
                window[k] += terms[k];
            }
            counted += 1;
            window_steps += 1;
            total_steps += 1;
            bar.inc(1);
            if step % 10 == 0 {
                let c = counted as f64;
                bar.set_message(format!(
                    "ep {} L {:.2} rec {:.2} h {:.4} s {:.2} u {:.5}",
                    epoch + 1,
                    sums[0] / c,
                    sums[1] / c,
                    sums[2] / c,
                    sums[3] / c,
                    sums[4] / c
                ));
            }
            if cfg.max_steps.is_some_and(|n| total_steps >= n) {
                // Trained past the last validation: the final row is measured below.
                last_row = None;
                bar.finish();
                curve += &loss_columns(epoch + 1, total_steps, &window, window_steps);
                curve += ",,,,,\n";
                break 'epochs;
            }
            if (step + 1) % cfg.checkpoint_every == 0 && step + 1 < steps_per_epoch {
                curve += &loss_columns(epoch + 1, total_steps, &window, window_steps);
                curve += ",,,,,\n";
                (window, window_steps) = ([0f64; 5], 0);
                save_ckpt(&model, &adam, epoch, step + 1, &curve)?;
            }
        }
        bar.finish();
        step0 = 0;
        let c = counted.max(1) as f64;
        let mut line = loss_columns(epoch + 1, total_steps, &window, window_steps);
        if let Some(val) = &val {
            let row = evaluate_float(&model, val, &dev, 32)?.row();
            eprintln!(
                "epoch {}: loss {:.3}; validation MR {:.2}% UR0.3 {:.1}% UR0.5 {:.1}% UR0.7 {:.1}% aggressiveness {:.2} ({:.0} s)",
                epoch + 1,
                sums[0] / c,
                row.mr,
                row.ur_03,
                row.ur_05,
                row.ur_07,
                row.aggressiveness,
                start.elapsed().as_secs_f64()
            );
            line += &val_columns(&row);
            last_row = Some(row);
        } else {
            line += ",,,,,";
        }
        curve += &line;
        curve.push('\n');
        save_ckpt(&model, &adam, epoch + 1, 0, &curve)?;
    }

    let mut meta = HashMap::new();
    meta.insert("data".into(), data.source.clone());
    meta.insert("seed".into(), cfg.seed.to_string());
    meta.insert("epochs".into(), cfg.epochs.to_string());
    meta.insert("samples".into(), data.len().to_string());
    meta.insert(
        "ablate".into(),
        cfg.ablate.map(|a| format!("{a:?}").to_lowercase()).unwrap_or_default(),
    );
    meta.insert("wall_seconds".into(), format!("{:.0}", start.elapsed().as_secs_f64()));
    model.save(&cfg.out, &meta)?;
    let row = match (last_row, &val) {
        (Some(r), _) => Some(r),
        (None, Some(v)) => {
            // Stopped by --max-steps inside an epoch: validate the final weights, on the curve too.
            let r = evaluate_float(&model, v, &dev, 32)?.row();
            if let Some(open_row) = curve.strip_suffix(",,,,,\n") {
                curve = format!("{open_row}{}\n", val_columns(&r));
            }
            Some(r)
        }
        (None, None) => None,
    };
    crate::io::write_bytes(&csv_path, curve.as_bytes())?;
    plot_curve(&curve, &png_path)?;
    let _ = std::fs::remove_file(&ckpt);
    let mut stderr = std::io::stderr();
    let seconds = start.elapsed().as_secs_f64();
    let trained = total_steps - resumed_at;
    writeln!(
        stderr,
        "wrote {} ({seconds:.0} s, {total_steps} steps, {:.1} ms per sample per step)",
        cfg.out.display(),
        1000.0 * seconds / (trained.max(1) * cfg.batch) as f64
    )?;
    Ok(row)
}

/// Draws the loss (left) and validation MR (right) per logged row.
pub fn plot_curve(csv: &str, path: &Path) -> Result<()> {
    use crate::render::Image;
    let rows: Vec<Vec<f64>> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(|v| v.parse().unwrap_or(f64::NAN)).collect())
        .collect();
    let (w, h) = (640usize, 240usize);
    let mut img = Image::new(2 * w + 30, h + 40, [255, 255, 255]);
    for (panel, (col, label)) in [(2usize, "loss"), (7usize, "val mr")].iter().enumerate() {
        let values: Vec<f64> = rows
            .iter()
            .filter_map(|r| r.get(*col).copied())
            .filter(|v| v.is_finite())
            .collect();
        let x0 = 10 + panel * (w + 10);
        img.text(x0, 4, 2, label, [0, 0, 0]);
        if values.is_empty() {
            continue;
        }
        let (lo, hi) = values
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| (a.min(v), b.max(v)));
        let span = (hi - lo).max(1e-9);
        let point = |i: usize, v: f64| {
            let x = x0
                + if values.len() > 1 {
                    i * (w - 10) / (values.len() - 1)
                } else {
                    w / 2
                };
            (x as f64, 20.0 + (hi - v) / span * (h - 20) as f64)
        };
        for (i, pair) in values.windows(2).enumerate() {
            img.line(point(i, pair[0]), point(i + 1, pair[1]), [200, 0, 0]);
        }
        let (x, y) = point(0, values[0]);
        img.line((x, y), (x, y), [200, 0, 0]);
        img.text(x0, h + 24, 2, &format!("{lo:.3}-{hi:.3}"), [0, 0, 0]);
    }
    img.save(path)
}
