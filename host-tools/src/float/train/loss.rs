//! The paper's loss (see [`super`] for the terms and why `L_s` is divided by `T`).

use anyhow::Result;
use candle_core::Tensor;

/// β of the hard and unseen losses.
pub const BETA: f64 = 100.0;
/// γ_h.
pub const GAMMA_HARD: f64 = 1000.0;
/// γ_u.
pub const GAMMA_UNSEEN: f64 = 1000.0;

/// How the hard and unseen losses count a late cell.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Late {
    /// The paper's `σ(β (P - E))`: a smooth count of late cells, with a
    /// gradient only within about `4/β` steps of `E`.
    #[default]
    Sigmoid,
    /// `max(P - E, 0)`, steps late: the pinball (quantile) loss. Its
    /// gradient is the same however late a cell is, and against the soft
    /// loss it puts each cell at the quantile `w_s / (γ_h T)` of its
    /// earliest occupancy (`w_s / ((γ_h + γ_u) T)` on unseen vehicles' cells).
    Linear,
}

impl Late {
    fn of(self, diff: &Tensor, beta: f64) -> Result<Tensor> {
        Ok(match self {
            Late::Sigmoid => candle_nn::ops::sigmoid(&(diff * beta)?)?,
            Late::Linear => diff.relu()?,
        })
    }
}

/// The balance of the loss terms: `L = w_rec·L_rec + γ_h·L_h + w_s·L_s +
/// γ_u·L_u`, with `β` the sharpness of "late" in `L_h` and `L_u`. The
/// defaults are the paper's point (`w_rec = w_s = 1`); `eomap train` takes
/// every weight as a flag so the balance can be swept as a family
/// (`docs/log/2026-12-22-model-card.md`, "Levers measured").
#[derive(Clone, Copy, Debug, PartialEq, clap::Args)]
pub struct LossWeights {
    /// How a late cell is counted in L_h and L_u.
    #[arg(long, value_enum, default_value_t)]
    pub late: Late,
    /// β of the hard and unseen losses: `σ(β (P - E))` has a gradient within about 4/β steps of `E`.
    #[arg(long, default_value_t = BETA, value_parser = crate::flags::positive_weight)]
    pub beta: f64,
    /// γ_h, the weight of the hard loss L_h (never late).
    #[arg(long, default_value_t = GAMMA_HARD, value_parser = crate::flags::weight)]
    pub gamma_hard: f64,
    /// γ_u, the weight of the unseen loss L_u.
    #[arg(long, default_value_t = GAMMA_UNSEEN, value_parser = crate::flags::weight)]
    pub gamma_unseen: f64,
    /// The weight of the soft loss L_s (not too early).
    #[arg(long, default_value_t = 1.0, value_parser = crate::flags::weight)]
    pub soft_weight: f64,
    /// The weight of the reconstruction loss L_rec (squared error).
    #[arg(long, default_value_t = 1.0, value_parser = crate::flags::weight)]
    pub rec_weight: f64,
}

impl Default for LossWeights {
    /// The paper's balance.
    fn default() -> Self {
        Self {
            late: Late::Sigmoid,
            beta: BETA,
            gamma_hard: GAMMA_HARD,
            gamma_unseen: GAMMA_UNSEEN,
            soft_weight: 1.0,
            rec_weight: 1.0,
        }
    }
}

impl LossWeights {
    /// The flags that set this balance, as `eomap train` takes them (for
    /// the checkpoint's settings and the weights' metadata).
    pub fn flags(&self) -> String {
        format!(
            "--late {} --beta {} --gamma-hard {} --gamma-unseen {} --soft-weight {} --rec-weight {}",
            format!("{:?}", self.late).to_lowercase(),
            self.beta,
            self.gamma_hard,
            self.gamma_unseen,
            self.soft_weight,
            self.rec_weight
        )
    }
}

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

impl Ablation {
    /// The flag's value, as `--ablate` takes it and settings and metadata record it.
    pub fn name(self) -> String {
        format!("{self:?}").to_lowercase()
    }
}

/// The loss terms of one batch.
pub struct Losses {
    /// The weighted sum to minimise.
    pub total: Tensor,
    /// `[L_rec, L_h, L_s, L_u]`, unweighted.
    pub terms: [f32; 4],
}

/// The distributional head's loss (experiment): the mean binary cross-entropy
/// of every bin's logit `z_j` (`[B, bins, 64, 64]`) against `1[E <= j]`, over
/// the cells `mask` (`[B, 64, 64]`) leaves free. A proper scoring rule: its
/// minimum is the true `Pr(E <= j)`, so the decision can be taken afterwards.
pub fn cdf_loss(logit: &Tensor, e: &Tensor, mask: &Tensor) -> Result<Tensor> {
    let (b, bins, h, w) = logit.dims4()?;
    let js: Vec<f32> = (0..bins).map(|j| j as f32).collect();
    let js = Tensor::from_vec(js, (1, bins, 1, 1), logit.device())?;
    let y = e
        .reshape((b, 1, h, w))?
        .broadcast_le(&js)?
        .to_dtype(candle_core::DType::F32)?;
    // softplus(z) - y z, stably: relu(z) + ln(1 + exp(-|z|)) - y z.
    let softplus = (logit.relu()? + ((logit.abs()?.neg()?.exp()? + 1.0)?.log()?))?;
    let bce = (softplus - (y * logit)?)?;
    let m = mask.reshape((b, 1, h, w))?;
    let total = bce.broadcast_mul(&m)?.sum_all()?;
    let cells = (m.sum_all()? * bins as f64)?;
    Ok((total / (cells + 1.0)?)?)
}

/// The paper's loss on predictions `p`, truth `e`, unseen mask `m` (all
/// `[B, 64, 64]`, steps), balanced by `w`; an ablated term is left out.
pub fn losses(p: &Tensor, e: &Tensor, m: &Tensor, w: &LossWeights, ablate: Option<Ablation>) -> Result<Losses> {
    let diff = (p - e)?;
    let rec = diff.sqr()?.mean_all()?;
    let late = w.late.of(&diff, w.beta)?;
    let hard = late.mean_all()?;
    let soft = (p.mean_all()?.neg()? / eomap::geometry::T as f64)?;
    let unseen = (m * &late)?.mean_all()?;
    let mut total = (&rec * w.rec_weight)?;
    if ablate != Some(Ablation::Hard) {
        total = (total + (&hard * w.gamma_hard)?)?;
    }
    if ablate != Some(Ablation::Soft) {
        total = (total + (&soft * w.soft_weight)?)?;
    }
    if ablate != Some(Ablation::Unseen) {
        total = (total + (&unseen * w.gamma_unseen)?)?;
    }
    let scalar = |t: &Tensor| -> Result<f32> { Ok(t.to_scalar::<f32>()?) };
    Ok(Losses {
        terms: [scalar(&rec)?, scalar(&hard)?, scalar(&soft)?, scalar(&unseen)?],
        total,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    /// Each weight scales its own term and nothing else: the total is the
    /// weighted sum of the unweighted terms, for the paper's balance and for
    /// one with every weight moved.
    #[test]
    fn the_total_is_the_weighted_sum_of_the_terms() {
        let dev = Device::Cpu;
        let p = Tensor::new(&[[[3.0f32, 10.0], [29.0, 0.0]]], &dev).unwrap();
        let e = Tensor::new(&[[[3.2f32, 9.9], [30.0, 0.0]]], &dev).unwrap();
        let m = Tensor::new(&[[[0.0f32, 1.0], [1.0, 0.0]]], &dev).unwrap();
        let moved = LossWeights {
            late: Late::Sigmoid,
            beta: 10.0,
            gamma_hard: 100.0,
            gamma_unseen: 10.0,
            soft_weight: 3.0,
            rec_weight: 0.0,
        };
        let linear = LossWeights {
            late: Late::Linear,
            gamma_hard: 2.0,
            ..moved
        };
        for w in [LossWeights::default(), moved, linear] {
            let l = losses(&p, &e, &m, &w, None).unwrap();
            let late = |d: f64| match w.late {
                Late::Sigmoid => 1.0 / (1.0 + (-w.beta * d).exp()),
                Late::Linear => d.max(0.0),
            };
            // By hand: the four cells' P - E, the late share, the unseen cells.
            let diffs = [-0.2f64, 0.1, -1.0, 0.0];
            let rec = diffs.iter().map(|d| d * d).sum::<f64>() / 4.0;
            let hard = diffs.iter().map(|&d| late(d)).sum::<f64>() / 4.0;
            let soft = -(3.0 + 10.0 + 29.0) / 4.0 / eomap::geometry::T as f64;
            let unseen = (late(0.1) + late(-1.0)) / 4.0;
            let want = w.rec_weight * rec + w.gamma_hard * hard + w.soft_weight * soft + w.gamma_unseen * unseen;
            let total = l.total.to_scalar::<f32>().unwrap() as f64;
            assert!(
                (total - want).abs() < 1e-3 * want.abs().max(1.0),
                "{w:?}: {total} against {want}"
            );
            assert!((l.terms[0] as f64 - rec).abs() < 1e-5);
            assert!((l.terms[1] as f64 - hard).abs() < 1e-5);
        }
    }
}
