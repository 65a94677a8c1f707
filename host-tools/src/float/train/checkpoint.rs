//! The checkpoint: weights, Adam's moments, where the run is, its curve and
//! the settings it was made with, in one file written atomically
//! (`OUT.ckpt.safetensors`), so an interrupted run resumes exactly and a
//! resume with other settings is refused.

use super::adam::Adam;
use super::curve::Curve;
use super::TrainConfig;
use crate::data::shard::Shard;
use crate::float::model::{read_safetensors, save_tensors, FloatModel};
use anyhow::{bail, Context, Result};
use candle_core::{Device, Tensor};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// Where the checkpoint of weights `out` lives.
pub fn path(out: &Path) -> PathBuf {
    out.with_extension("ckpt.safetensors")
}

/// The settings a resumed run must share with the run that wrote the
/// checkpoint (they fix the batches, the schedule and the steps), recorded
/// in every checkpoint as `setting.NAME`. `--checkpoint-every` may differ.
pub fn settings(cfg: &TrainConfig, data: &Shard) -> Vec<(&'static str, String)> {
    vec![
        ("--batch", cfg.batch.to_string()),
        ("--lr", cfg.lr.to_string()),
        ("--schedule", format!("{:?}", cfg.schedule).to_lowercase()),
        ("--seed", cfg.seed.to_string()),
        ("--epochs", cfg.epochs.to_string()),
        ("--max-steps", cfg.max_steps.map_or("none".into(), |n| n.to_string())),
        ("--ablate", cfg.ablate.map_or("none".into(), super::Ablation::name)),
        ("--head", format!("{:?}", cfg.head).to_lowercase()),
        ("loss", cfg.loss.flags()),
        ("--int8-weights", cfg.int8_weights.to_string()),
        ("--prior-offsets", cfg.prior_offsets.to_string()),
        (
            "--init",
            cfg.init.as_ref().map_or("none".into(), |p| p.display().to_string()),
        ),
        ("training samples", data.len().to_string()),
        ("training data", data.source.clone()),
    ]
}

/// Where a resumed run starts.
pub struct Resumed {
    /// Epochs done.
    pub epoch: usize,
    /// Steps done in the current epoch.
    pub step_in_epoch: usize,
    /// The curve so far.
    pub curve: Curve,
}

/// The value of a setting that checkpoints did not record when they were
/// first written: a checkpoint without it was made with this value, and
/// still resumes (the loss balance, `--int8-weights` and `--init` became
/// settable after the first runs).
fn made_without(name: &str) -> Option<String> {
    match name {
        "loss" => Some(super::LossWeights::default().flags()),
        "--int8-weights" => Some(false.to_string()),
        "--init" => Some("none".into()),
        _ => None,
    }
}

/// Loads the checkpoint at `at` into `model` and `adam`, refusing one made
/// with other `settings`; `None` when there is none.
pub fn resume(
    at: &Path,
    settings: &[(&str, String)],
    model: &FloatModel,
    adam: &mut Adam,
    dev: &Device,
) -> Result<Option<Resumed>> {
    if !at.exists() {
        return Ok(None);
    }
    let (tensors, meta) =
        read_safetensors(at, dev).with_context(|| format!("cannot read checkpoint {}", at.display()))?;
    let num = |k: &str| -> Result<u64> {
        meta.get(k)
            .and_then(|v| v.parse().ok())
            .with_context(|| format!("checkpoint lacks `{k}`"))
    };
    for (name, value) in settings {
        let recorded = meta
            .get(&format!("setting.{name}"))
            .cloned()
            .or_else(|| made_without(name));
        match recorded.as_ref() {
            Some(recorded) if recorded == value => {}
            recorded => bail!(
                "checkpoint {} was made with {name} = {}, this run has {value}; resume with the same \
                 settings, or delete the checkpoint to start afresh",
                at.display(),
                recorded.map_or("(not recorded)", String::as_str)
            ),
        }
    }
    for (name, var) in model.named_vars() {
        var.set(tensors.get(&name).with_context(|| format!("checkpoint lacks {name}"))?)?;
    }
    adam.restore(&tensors, num("adam_t")?)?;
    let curve = match meta.get("curve") {
        Some(text) => Curve::from_csv(text).with_context(|| format!("checkpoint {}", at.display()))?,
        None => Curve::default(),
    };
    Ok(Some(Resumed {
        epoch: num("epoch")? as usize,
        step_in_epoch: num("step_in_epoch")? as usize,
        curve,
    }))
}

/// Writes the checkpoint: after `epoch` epochs and `step` steps of the next.
pub fn save(
    at: &Path,
    settings: &[(&str, String)],
    model: &FloatModel,
    adam: &Adam,
    (epoch, step): (usize, usize),
    curve: &Curve,
) -> Result<()> {
    let mut tensors: Vec<(String, Tensor)> = model
        .named_vars()
        .into_iter()
        .map(|(n, v)| (n, v.as_tensor().clone()))
        .collect();
    tensors.extend(adam.state());
    let mut meta = HashMap::new();
    meta.insert("epoch".into(), epoch.to_string());
    meta.insert("step_in_epoch".into(), step.to_string());
    meta.insert("adam_t".into(), adam.steps().to_string());
    meta.insert("curve".into(), curve.to_csv());
    for (name, value) in settings {
        meta.insert(format!("setting.{name}"), value.clone());
    }
    save_tensors(at, &tensors, &meta)
}
