//! Evaluation: the metrics, the physics baselines, the methods that make
//! maps (one int8 runner), int8-against-float agreement, the tables and
//! the seen-future oracle the frontier is read against.
//! Depends on [`crate::data`] and the kernel.

pub mod agreement;
pub mod baselines;
pub mod frontier;
pub mod inflow;
pub mod methods;
pub mod metrics;
pub mod oracle;
pub mod table;

use crate::data::shard::Shard;
use anyhow::Result;
use indicatif::ParallelProgressIterator;
pub use methods::Method;
use metrics::Metrics;
use rayon::prelude::*;

/// Metrics of every method over the data, and (if asked) every prediction.
pub fn evaluate(data: &Shard, methods: &[&dyn Method], keep: bool) -> Result<(Vec<Metrics>, Vec<Vec<u8>>)> {
    let n = data.len();
    let per_sample: Vec<Vec<Vec<u8>>> = (0..n)
        .into_par_iter()
        .progress_with(crate::progress(n as u64, "evaluate"))
        .map(|i| methods.iter().map(|m| m.predict(data, i)).collect::<Result<Vec<_>>>())
        .collect::<Result<_>>()?;
    let mut metrics = vec![Metrics::default(); methods.len()];
    let mut kept = vec![Vec::new(); if keep { methods.len() } else { 0 }];
    for (i, preds) in per_sample.iter().enumerate() {
        let d = data.drivable(i);
        for (k, p) in preds.iter().enumerate() {
            metrics[k].add(p, data.eom(i), data.unseen(i), &d);
            if keep {
                kept[k].extend_from_slice(p);
            }
        }
    }
    Ok((metrics, kept))
}
