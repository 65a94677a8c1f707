//! The weights' int8 grid: per output channel, symmetric, codes
//! `[-127, 127]`. The quantizer writes the blob's weights on it, and
//! `eomap train --int8-weights` trains the float model with its weights
//! rounded to it (straight through), so that the int8 weights are the float
//! model's own and rounding them costs the map nothing (all but a dead
//! channel's, whose scale the quantizer must raise to fit its bias:
//! `quantize::params::channel_weights_fitting`).

use anyhow::Result;
use candle_core::{Tensor, D};

/// Per-output-channel symmetric int8 weights `[-127, 127]` of one layer, and each channel's scale.
pub fn channel_weights(w: &[f32], out_channels: usize) -> (Vec<i8>, Vec<f64>) {
    let per = w.len() / out_channels.max(1);
    let (mut codes, mut scales) = (Vec::with_capacity(w.len()), Vec::with_capacity(out_channels));
    for wc in w.chunks(per.max(1)) {
        let max = wc.iter().fold(0f32, |m, &x| m.max(x.abs())).max(1e-12);
        let ws = max as f64 / 127.0;
        codes.extend(wc.iter().map(|&x| (x as f64 / ws).round().clamp(-127.0, 127.0) as i8));
        scales.push(ws);
    }
    (codes, scales)
}

/// The weights as int8 represents them: [`channel_weights`] turned back into real values.
pub fn dequantized_channel_weights(w: &[f32], out_channels: usize) -> Vec<f32> {
    let (codes, scales) = channel_weights(w, out_channels);
    let per = (w.len() / out_channels.max(1)).max(1);
    codes
        .iter()
        .enumerate()
        .map(|(j, &c)| (c as f64 * scales[j / per]) as f32)
        .collect()
}

/// `w` (`[out, in, k, k]`) rounded to its int8 grid in the forward pass,
/// with the gradient of the identity (the straight-through estimator):
/// `w + (round(w) − w)` with the rounding detached. The rounding is
/// [`dequantized_channel_weights`]'s in f32.
pub fn straight_through(w: &Tensor) -> Result<Tensor> {
    let fixed = w.detach();
    let out = fixed.dim(0)?;
    let scale = (fixed
        .flatten_from(1)?
        .abs()?
        .max_keepdim(D::Minus1)?
        .clamp(1e-12, f32::MAX)?
        / 127.0)?;
    let scale = scale.reshape((out, 1, 1, 1))?;
    let rounded = fixed
        .broadcast_div(&scale)?
        .round()?
        .clamp(-127.0, 127.0)?
        .broadcast_mul(&scale)?;
    Ok((w + (rounded - fixed)?.detach())?)
}

/// `w` (`[out, in, k, k]`) on its int8 grid: [`dequantized_channel_weights`] as a tensor.
pub fn snapped(w: &Tensor) -> Result<Tensor> {
    let v: Vec<f32> = w.flatten_all()?.to_vec1()?;
    Ok(Tensor::from_vec(
        dequantized_channel_weights(&v, w.dim(0)?),
        w.dims(),
        w.device(),
    )?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    /// The straight-through rounding gives the grid's values forward (as
    /// the quantizer's rounding does, to f32 precision) and passes the
    /// gradient through unchanged.
    #[test]
    fn straight_through_rounds_forward_and_passes_the_gradient() {
        let v: Vec<f32> = (0..2 * 3 * 3 * 3)
            .map(|i| ((i * 37 % 23) as f32 - 11.0) * 0.013)
            .collect();
        let w = Var::from_vec(v.clone(), (2, 3, 3, 3), &Device::Cpu).unwrap();
        let forward = straight_through(w.as_tensor()).unwrap();
        let got: Vec<f32> = forward.flatten_all().unwrap().to_vec1().unwrap();
        for (a, b) in got.iter().zip(dequantized_channel_weights(&v, 2)) {
            assert!((a - b).abs() <= 1e-6 * b.abs().max(1e-3), "{a} against {b}");
        }
        assert_ne!(got, v, "the weights moved onto the grid");
        let grads = (forward * 3.0).unwrap().sum_all().unwrap().backward().unwrap();
        let g: Vec<f32> = grads.get(&w).unwrap().flatten_all().unwrap().to_vec1().unwrap();
        assert!(g.iter().all(|&x| x == 3.0), "{g:?}");
    }

    /// Snapped weights are on their grid: rounding them again changes nothing.
    #[test]
    fn snapping_twice_is_snapping_once() {
        let v: Vec<f32> = (0..4 * 2).map(|i| (i as f32 - 3.3) * 0.7).collect();
        let w = Tensor::from_vec(v, (4, 2, 1, 1), &Device::Cpu).unwrap();
        let once = snapped(&w).unwrap();
        let twice = snapped(&once).unwrap();
        assert_eq!(
            once.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
            twice.flatten_all().unwrap().to_vec1::<f32>().unwrap()
        );
    }
}
