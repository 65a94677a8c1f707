//! What the quantizer reports: each layer's quantized output against float,
//! and what rounding that layer alone to its grid does to the map.
//!
//! A layer's SQNR says how far its int8 output is from float; it does not say
//! how much of the map's disagreement comes from it (a 30 dB layer whose
//! error the next layers average out can cost less than a 38 dB one just
//! before the head). So each layer is also rounded to its int8 grid alone,
//! in an otherwise float network, and the map compared with float's cell by
//! cell.
//!
//! The per-layer view cannot say whether int8 could ever match float cell by
//! cell, so [`rounding_sources`] also rounds every layer at once, one kind
//! of rounding at a time: the weights to their int8 grids; the activations
//! to theirs; the activations to grids [`FINER_BITS`] bits finer, over the
//! same ranges and over the observed min..max. And, when asked, the finer
//! grid on some layers only, the rest int8 ([`RoundingSources::wide`]): what
//! a kernel with wider activations on just those layers would give, before
//! anyone builds it.

use super::calibrate::QParams;
use super::params::BiasCorrection;
use crate::data::shard::{batches, Shard};
use crate::eval::agreement::Agreement;
use crate::float::model::{input_tensor, to_bits, FloatModel};
use crate::float::weight_grid::snapped;
use anyhow::{Context, Result};
use candle_core::{Device, Tensor, Var};
use eomap::arch::{LayerKind, LAYERS, LAYER_COUNT};

/// What the quantizer reports per layer.
#[derive(Clone, Debug)]
pub struct LayerReport {
    /// Spec name.
    pub name: &'static str,
    /// Output scale and zero point (none for softmax and head).
    pub output: Option<QParams>,
    /// SQNR of the int8 output against the float output, dB.
    pub sqnr_db: Option<f64>,
    /// The map with only this layer's output rounded to its int8 grid, against
    /// the float map (`None` for the softmax and the head, whose outputs are
    /// not int8 activations).
    pub alone: Option<Agreement>,
}

/// For every layer with an int8 output grid in `act` (not the head), the
/// agreement with `float` (the float model's maps of the first samples of
/// `data`) of the map whose only rounding is that layer's output.
pub fn alone_agreement(
    model: &FloatModel,
    act: &[Option<QParams>],
    data: &Shard,
    float: &[Vec<u8>],
) -> Result<Vec<Option<Agreement>>> {
    let mut out = Vec::with_capacity(LAYER_COUNT);
    for (k, (q, layer)) in act.iter().zip(LAYERS.iter()).enumerate() {
        // The head's grid is its table's index, not an int8 activation: the
        // head bits were chosen by their own measure (`docs/log/2026-12-22-model-card.md`).
        let q = match q {
            Some(q) if layer.kind != eomap::arch::LayerKind::Head => *q,
            _ => {
                out.push(None);
                continue;
            }
        };
        let agreement = agreement_edited(model, data, float, |j, t| if j == k { q.round_trip(&t) } else { Ok(t) })?;
        out.push(Some(agreement));
    }
    Ok(out)
}

/// Extra bits of the finer activation grids [`rounding_sources`] tries:
/// 12-bit activations (an int16 type with headroom).
pub const FINER_BITS: u32 = 4;

/// What each kind of rounding, applied to every layer at once, does to the
/// map against float (the head's table index stays float in all four).
#[derive(Clone, Debug)]
pub struct RoundingSources {
    /// Weights rounded per channel to int8 and the biases corrected as the
    /// blob's are, activations float.
    pub weights: Agreement,
    /// Activations rounded to their int8 grids, weights float.
    pub activations: Agreement,
    /// Activations on grids [`FINER_BITS`] bits finer over the same ranges.
    pub finer: Agreement,
    /// Activations on grids [`FINER_BITS`] bits finer over the observed min..max.
    pub finer_full_range: Agreement,
    /// The layers asked for ([`Wide`]) on grids [`FINER_BITS`] bits finer over
    /// the observed min..max, every other layer on its int8 grid, weights float.
    pub wide: Option<Agreement>,
}

/// Which layers' activations to round to the finer grid, by spec index.
pub type Wide = [bool; LAYER_COUNT];

/// The layers whose activations can be made wider: every layer with an
/// activation grid (not the softmax, whose weights are a table's output,
/// nor the head, whose grid is its table's index).
pub fn can_be_wide(kind: LayerKind) -> bool {
    !matches!(kind, LayerKind::Softmax | LayerKind::Head)
}

/// Parses `all` or spec layer names into a [`Wide`] set, refusing a name the
/// spec does not have or a layer without an activation grid.
pub fn parse_wide(names: &[String]) -> Result<Wide> {
    let mut wide = [false; LAYER_COUNT];
    for name in names {
        if name == "all" {
            for (w, l) in wide.iter_mut().zip(LAYERS.iter()) {
                *w |= can_be_wide(l.kind);
            }
            continue;
        }
        let Some(k) = LAYERS.iter().position(|l| l.name == name) else {
            let known: Vec<&str> = LAYERS.iter().filter(|l| can_be_wide(l.kind)).map(|l| l.name).collect();
            anyhow::bail!(
                "no layer {name:?} in the spec; the layers are: all, {}",
                known.join(", ")
            );
        };
        if !can_be_wide(LAYERS[k].kind) {
            anyhow::bail!("layer {name:?} has no activation grid to widen ({:?})", LAYERS[k].kind);
        }
        wide[k] = true;
    }
    Ok(wide)
}

/// The map of `model` with every layer's output passed through `edit`, against `float`.
fn agreement_edited(
    model: &FloatModel,
    data: &Shard,
    float: &[Vec<u8>],
    edit: impl Fn(usize, Tensor) -> Result<Tensor>,
) -> Result<Agreement> {
    let mut agreement = Agreement::default();
    for idx in batches(float.len(), 16) {
        let rasters: Vec<&[i8]> = idx.iter().map(|&i| data.input(i)).collect();
        let f = model.forward_edited(&input_tensor(&rasters, &Device::Cpu)?, false, &edit)?;
        for (&i, bits) in idx.iter().zip(to_bits(&f.steps)?) {
            agreement.add(&float[i], &bits, &data.decided(i));
        }
    }
    Ok(agreement)
}

/// Every layer's output but the head's rounded with `round(grid, output)`.
fn round_activations<'a>(
    act: &'a [Option<QParams>],
    round: impl Fn(&QParams, &Tensor) -> Result<Tensor> + 'a,
) -> impl Fn(usize, Tensor) -> Result<Tensor> + 'a {
    move |k, t| match act.get(k).copied().flatten() {
        Some(q) if LAYERS[k].kind != LayerKind::Head => round(&q, &t),
        _ => Ok(t),
    }
}

/// Every layer's output but the head's rounded: the `wide` ones to the
/// finer grid over `full_range`, the others to their int8 grid in `act`.
fn round_mixed<'a>(
    act: &'a [Option<QParams>],
    full_range: &'a [Option<QParams>],
    wide: &'a Wide,
) -> impl Fn(usize, Tensor) -> Result<Tensor> + 'a {
    let int8 = round_activations(act, |q, t| q.round_trip(t));
    let finer = round_activations(full_range, |q, t| q.round_trip_finer(t, FINER_BITS));
    move |k, t| {
        if wide.get(k).copied().unwrap_or(false) {
            finer(k, t)
        } else {
            int8(k, t)
        }
    }
}

/// [`RoundingSources`] of `model` on the first samples of `data` (`float`:
/// the float maps of those samples). `act` are the blob's activation grids,
/// `full_range` the min..max ones, `correction` the blob's bias correction
/// (empty for none), `wide` the layers of the mixed row (none: no such row).
pub fn rounding_sources(
    model: &FloatModel,
    act: &[Option<QParams>],
    correction: &BiasCorrection,
    full_range: &[Option<QParams>],
    wide: Option<&Wide>,
    data: &Shard,
    float: &[Vec<u8>],
) -> Result<RoundingSources> {
    let mut params = Vec::with_capacity(model.params.len());
    for (i, p) in model.params.iter().enumerate() {
        let l = model.layer(i);
        params.push(match p {
            Some((w, b)) => {
                let rounded = snapped(w.as_tensor())?;
                let mut bias: Vec<f32> = b.as_tensor().to_vec1()?;
                if let Some(shift) = correction.get(i).and_then(Option::as_ref) {
                    for (b, s) in bias.iter_mut().zip(shift) {
                        *b = (*b as f64 - s) as f32;
                    }
                }
                let bias = Tensor::from_vec(bias, l.out_channels, rounded.device())?;
                Some((Var::from_tensor(&rounded)?, Var::from_tensor(&bias)?))
            }
            None => None,
        });
    }
    let int8_weights = FloatModel {
        params,
        attention: model.attention,
        prior: model.prior,
        int8_weights: false,
        head: model.head,
        prior_offsets: model.prior_offsets.clone(),
    };
    let keep = |_: usize, t: Tensor| Ok(t);
    Ok(RoundingSources {
        weights: agreement_edited(&int8_weights, data, float, keep)?,
        activations: agreement_edited(model, data, float, round_activations(act, |q, t| q.round_trip(t)))?,
        finer: agreement_edited(
            model,
            data,
            float,
            round_activations(act, |q, t| q.round_trip_finer(t, FINER_BITS)),
        )?,
        finer_full_range: agreement_edited(
            model,
            data,
            float,
            round_activations(full_range, |q, t| q.round_trip_finer(t, FINER_BITS)),
        )?,
        wide: match wide {
            Some(wide) => Some(agreement_edited(
                model,
                data,
                float,
                round_mixed(act, full_range, wide),
            )?),
            None => None,
        },
    })
}

/// SQNR of every layer's int8 output against the float output on `n`
/// samples, and each layer's map alone against `float` (the float model's
/// maps of the first samples of `data`, as the quantizer already has them).
pub fn layer_report(
    model: &FloatModel,
    blob: &[u8],
    act: &[Option<QParams>],
    data: &Shard,
    float: &[Vec<u8>],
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
    // An upsampling has no int8 tensor of its own (the convolution after it
    // reads its input through it): its values are its input's, each four
    // times, so its SQNR is its input's.
    for (k, l) in LAYERS.iter().enumerate() {
        if let (LayerKind::Upsample, Some(&from)) = (l.kind, l.inputs.first()) {
            if let (Some(&s), Some(&e)) = (signal.get(from as usize), noise.get(from as usize)) {
                (signal[k], noise[k]) = (s, e);
            }
        }
    }
    let alone = alone_agreement(model, act, data, float.get(..n).unwrap_or(float))?;
    Ok(LAYERS
        .iter()
        .zip(alone)
        .enumerate()
        .map(|(k, (l, alone))| LayerReport {
            name: l.name,
            output: act[k],
            sqnr_db: (noise[k] > 0.0 && signal[k] > 0.0).then(|| 10.0 * (signal[k] / noise[k]).log10()),
            alone,
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Tensor;

    #[test]
    fn wide_layers_are_named_as_in_the_spec() {
        let names = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        let some = parse_wide(&names(&["enc1b", "dec1a"])).unwrap();
        let picked: Vec<&str> = LAYERS
            .iter()
            .zip(some)
            .filter(|(_, w)| *w)
            .map(|(l, _)| l.name)
            .collect();
        assert_eq!(picked, ["enc1b", "dec1a"]);
        let all = parse_wide(&names(&["all"])).unwrap();
        for (l, w) in LAYERS.iter().zip(all) {
            assert_eq!(w, can_be_wide(l.kind), "{}", l.name);
        }
        assert!(!all[LAYER_COUNT - 1], "the head is not an activation");
        let err = format!("{:#}", parse_wide(&names(&["enc9"])).unwrap_err());
        assert!(err.contains("enc9") && err.contains("dec1b"), "{err}");
        for grid_less in ["head", "softmax"] {
            let err = format!("{:#}", parse_wide(&names(&[grid_less])).unwrap_err());
            assert!(err.contains(grid_less) && err.contains("no activation grid"), "{err}");
        }
    }

    /// By hand: scale 0.5, zero point -128 covers 0 ..= 127.5; values round to
    /// the nearest half and clamp at both ends, as the scalar round trip does.
    #[test]
    fn round_trip_rounds_and_clamps() {
        let q = QParams {
            scale: 0.5,
            zero_point: -128,
            bits: eomap::ops::ActivationBits::INT8,
        };
        let values = [-3.0f32, 0.2, 0.3, 10.74, 200.0, 5000.0];
        let t = Tensor::new(&values, &Device::Cpu).unwrap();
        let r: Vec<f32> = q.round_trip(&t).unwrap().to_vec1().unwrap();
        assert_eq!(r, vec![0.0, 0.0, 0.5, 10.5, 127.5, 127.5]);
        let scalar: Vec<f32> = values.iter().map(|&v| q.dequantize(q.quantize(v)) as f32).collect();
        assert_eq!(r, scalar);
        // At 12 bits, zero point -2048: 0 ..= 2047.5.
        let wide = QParams {
            zero_point: -2048,
            bits: eomap::ops::ActivationBits::INT12,
            ..q
        };
        let r: Vec<f32> = wide.round_trip(&t).unwrap().to_vec1().unwrap();
        assert_eq!(r, vec![0.0, 0.0, 0.5, 10.5, 200.0, 2047.5]);
        let scalar: Vec<f32> = values
            .iter()
            .map(|&v| wide.dequantize(wide.quantize(v)) as f32)
            .collect();
        assert_eq!(r, scalar);
    }

    /// By hand: four bits finer, the same grid has steps of 1/32 and ends
    /// one fine step below 128 (the int8 grid's last code plus fifteen).
    #[test]
    fn a_finer_round_trip_keeps_the_range_with_smaller_steps() {
        let q = QParams {
            scale: 0.5,
            zero_point: -128,
            bits: eomap::ops::ActivationBits::INT8,
        };
        let t = Tensor::new(&[-3.0f32, 0.2, 10.74, 200.0], &Device::Cpu).unwrap();
        let r: Vec<f32> = q.round_trip_finer(&t, 4).unwrap().to_vec1().unwrap();
        assert_eq!(r, vec![0.0, 0.1875, 10.75, 127.96875]);
        let plain: Vec<f32> = q.round_trip_finer(&t, 0).unwrap().to_vec1().unwrap();
        assert_eq!(plain, q.round_trip(&t).unwrap().to_vec1::<f32>().unwrap());
    }
}
