//! Bias correction of the int8 weights' rounding error.

use super::params::BiasCorrection;
use crate::data::shard::{batches, Shard};
use crate::float::model::{input_tensor, FloatModel};
use crate::float::weight_grid::snapped;
use anyhow::{Context, Result};
use candle_core::{Device, Tensor};
use eomap::arch::{LayerKind, INPUT, LAYERS, LAYER_COUNT, NONE};

/// Samples the bias correction is measured on (at most).
pub const BIAS_CORRECTION_SAMPLES: usize = 128;

/// Bias correction (Nagel et al., "Data-Free Quantization Through Weight
/// Equalization and Bias Correction", ICCV 2019, §4.2, with the expectation
/// taken over calibration data instead of batch-norm statistics).
///
/// Rounding a channel's weights adds `conv(x, ε)` to its pre-activation,
/// with `ε` the weights' rounding error; over inputs that are mostly
/// positive (after a ReLU, or the raster) its mean is not zero. This takes
/// that mean, per convolution and output channel, over the float model's own
/// inputs to the layer on the calibration set, off the bias.
///
/// Why not measure `int8 − float` at the layer outputs instead: most raster
/// cells are alike (empty road), so a channel's output rounding error is
/// nearly the same constant on most cells and does not average out; taking
/// it off the bias moves those cells across a rounding boundary (measured:
/// corrections oscillating with a gain of about 3.7). The weight error alone
/// is linear in the input and averages cleanly.
pub fn bias_correction(model: &FloatModel, data: &Shard, n: usize) -> Result<BiasCorrection> {
    let dev = Device::Cpu;
    let n = n.min(data.len()).min(BIAS_CORRECTION_SAMPLES);
    // The weights' rounding error, per layer with weights: ε = dequantized − float.
    let mut errors: Vec<Option<Tensor>> = Vec::with_capacity(LAYER_COUNT);
    for (i, l) in LAYERS.iter().enumerate() {
        errors.push(match (&model.params[i], l.kind) {
            (Some((w, _)), LayerKind::Conv | LayerKind::Head) => {
                let t = w.as_tensor();
                Some((snapped(t)? - t)?)
            }
            _ => None,
        });
    }
    // One sum per output channel (the distributional head has one per bin).
    let mut sums: Vec<Option<Vec<f64>>> = errors
        .iter()
        .enumerate()
        .map(|(i, e)| e.as_ref().map(|_| vec![0.0; model.layer(i).out_channels]))
        .collect();
    for idx in batches(n, 8) {
        let rasters: Vec<&[i8]> = idx.iter().map(|&i| data.input(i)).collect();
        let input = input_tensor(&rasters, &dev)?;
        let f = model.forward(&input, true)?;
        let tensor = |slot: u8| -> Result<Tensor> {
            match slot {
                INPUT => Ok(input.clone()),
                j => f.outputs[j as usize].clone().context("layer output dropped"),
            }
        };
        for (i, l) in LAYERS.iter().enumerate() {
            let (Some(eps), Some(sum)) = (&errors[i], &mut sums[i]) else {
                continue;
            };
            let x = if l.inputs[1] == NONE {
                tensor(l.inputs[0])?
            } else {
                Tensor::cat(&[&tensor(l.inputs[0])?, &tensor(l.inputs[1])?], 1)?
            };
            let shift: Vec<f32> = crate::float::model::conv2d_same(&x, eps, l.dilation.max(1))?
                .mean_keepdim(3)?
                .mean_keepdim(2)?
                .sum_keepdim(0)?
                .flatten_all()?
                .to_vec1()?;
            for (s, &v) in sum.iter_mut().zip(&shift) {
                *s += v as f64;
            }
        }
    }
    Ok(sums
        .into_iter()
        .map(|s| s.map(|v| v.into_iter().map(|x| x / n.max(1) as f64).collect()))
        .collect())
}
