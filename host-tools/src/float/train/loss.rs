//! The paper's loss (see [`super`] for the terms and why `L_s` is divided by `T`).

use anyhow::Result;
use candle_core::Tensor;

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
