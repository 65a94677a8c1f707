//! What the quantizer reports: each layer's int8 output against float.

use super::calibrate::QParams;
use crate::data::shard::Shard;
use crate::float::model::{input_tensor, FloatModel};
use anyhow::{Context, Result};
use candle_core::Device;
use eomap::arch::{LAYERS, LAYER_COUNT};

/// What the quantizer reports per layer.
#[derive(Clone, Debug)]
pub struct LayerReport {
    /// Spec name.
    pub name: &'static str,
    /// Output scale and zero point (none for softmax and head).
    pub output: Option<QParams>,
    /// SQNR of the int8 output against the float output, dB.
    pub sqnr_db: Option<f64>,
}

/// SQNR of every layer's int8 output against the float output on `n` samples.
pub fn layer_report(
    model: &FloatModel,
    blob: &[u8],
    act: &[Option<QParams>],
    data: &Shard,
    n: usize,
) -> Result<Vec<LayerReport>> {
    let weights = eomap::Weights::parse(blob).map_err(|e| anyhow::anyhow!("blob: {e}"))?;
    let int8 = eomap::Model::new(weights);
    let mut ws = Box::new(eomap::Workspace::new());
    let mut signal = [0f64; LAYER_COUNT];
    let mut noise = [0f64; LAYER_COUNT];
    for i in 0..n {
        let f = model.forward(&input_tensor(&[data.input(i)], &Device::Cpu)?, true)?;
        // Float outputs are [1][C][H][W]; the kernel's are channels-last.
        let floats: Vec<Option<Vec<f32>>> = f
            .outputs
            .iter()
            .map(|o| {
                o.as_ref()
                    .and_then(|t| t.permute((0, 2, 3, 1)).ok()?.flatten_all().ok()?.to_vec1().ok())
            })
            .collect();
        let raster = eomap::Raster::from_slice(data.input(i)).context("raster size")?;
        let mut eom = eomap::Eom::free();
        int8.predict_observed(&raster, &mut ws, &mut eom, |k, q| {
            if let (Some(qp), Some(Some(fv))) = (act[k], floats.get(k)) {
                if q.len() == fv.len() {
                    for (&qi, &fi) in q.iter().zip(fv) {
                        let d = qp.dequantize(qi as i32);
                        signal[k] += (fi as f64).powi(2);
                        noise[k] += (d - fi as f64).powi(2);
                    }
                }
            }
        })
        .map_err(|e| anyhow::anyhow!("inference: {e}"))?;
    }
    Ok(LAYERS
        .iter()
        .enumerate()
        .map(|(k, l)| LayerReport {
            name: l.name,
            output: act[k],
            sqnr_db: (noise[k] > 0.0 && signal[k] > 0.0).then(|| 10.0 * (signal[k] / noise[k]).log10()),
        })
        .collect())
}
