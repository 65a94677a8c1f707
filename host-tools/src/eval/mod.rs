//! Evaluation: the metrics, the physics baselines, the methods that make
//! maps (one int8 runner), int8-against-float agreement and the tables.
//! Depends on [`crate::data`] and the kernel.

pub mod baselines;
pub mod metrics;
