//! Adam (β1 0.9, β2 0.999, ε 1e-8), written out so that its moments go
//! into the checkpoint and an interrupted run resumes exactly.

use anyhow::{Context, Result};
use candle_core::{Tensor, Var};
use std::collections::HashMap;

/// Adam over a fixed list of variables.
pub struct Adam {
    vars: Vec<(String, Var)>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    t: u64,
    /// Per variable, a factor on the learning rate (1 unless [`Adam::scale_rate`]).
    rate_scale: Vec<f64>,
    /// The learning rate of the next step.
    pub lr: f64,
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
        let rate_scale = vec![1.0; vars.len()];
        Ok(Self {
            vars,
            m,
            v,
            t: 0,
            rate_scale,
            lr,
        })
    }

    /// Makes the variable `name` (if there is one) learn at `scale` times the rate.
    pub fn scale_rate(&mut self, name: &str, scale: f64) {
        for ((n, _), s) in self.vars.iter().zip(&mut self.rate_scale) {
            if n == name {
                *s = scale;
            }
        }
    }

    /// Steps taken.
    pub fn steps(&self) -> u64 {
        self.t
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
            let lr = self.lr * self.rate_scale.get(k).copied().unwrap_or(1.0);
            var.set(&(var.as_tensor() - (update * lr)?)?.detach())?;
        }
        Ok(())
    }

    /// The moments as named tensors, for a checkpoint.
    pub fn state(&self) -> Vec<(String, Tensor)> {
        let mut out = Vec::new();
        for (k, (name, _)) in self.vars.iter().enumerate() {
            out.push((format!("adam.m.{name}"), self.m[k].clone()));
            out.push((format!("adam.v.{name}"), self.v[k].clone()));
        }
        out
    }

    /// The moments and step count of a checkpoint.
    pub fn restore(&mut self, tensors: &HashMap<String, Tensor>, t: u64) -> Result<()> {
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
