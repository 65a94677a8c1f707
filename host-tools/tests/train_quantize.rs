//! Training falls, weights round-trip, quantization gives a blob the kernel
//! takes, and bad inputs are refused by name.

use candle_core::Device;
use eomap_tools::float::model::FloatModel;
use eomap_tools::data::sample::make_sample;
use eomap_tools::data::shard::Shard;
use eomap_tools::data::sim::{sample_times, simulate_scene};
use eomap_tools::float::train::{batch_targets, losses, Adam};
use std::collections::HashMap;

fn tiny_shard(scenes: u64, per_scene: usize) -> Shard {
    let samples: Vec<_> = (0..scenes)
        .flat_map(|i| {
            let w = simulate_scene(77, i);
            sample_times(&w)
                .into_iter()
                .step_by(7)
                .take(per_scene)
                .filter_map(move |t| make_sample(&w, t))
                .collect::<Vec<_>>()
        })
        .collect();
    Shard::from_samples(&samples, "test", Some(77))
}

fn batch(data: &Shard, n: usize) -> (candle_core::Tensor, candle_core::Tensor, candle_core::Tensor) {
    let idx: Vec<usize> = (0..n.min(data.len())).collect();
    batch_targets(data, &idx, &Device::Cpu).unwrap()
}

#[test]
fn loss_falls_and_weights_round_trip() {
    let data = tiny_shard(2, 2);
    let (x, e, m) = batch(&data, 4);
    let model = FloatModel::new(&Device::Cpu, 3, true).unwrap();
    let mut adam = Adam::new(model.named_vars(), 1e-3).unwrap();
    let mut history = Vec::new();
    let mut rec = Vec::new();
    for _ in 0..25 {
        let out = model.forward(&x, false).unwrap();
        let l = losses(&out.steps, &e, &m, None).unwrap();
        history.push(l.total.to_scalar::<f32>().unwrap());
        rec.push(l.terms[0]);
        adam.step(&l.total).unwrap();
    }
    // Cells where P = E (the known-occupied ones, P = E = 0) add a constant
    // γ_h·σ(0) = 500 each to the mean hard loss, so the total cannot fall far;
    // the reconstruction term shows the learning.
    let (first, last) = (history[0], history[history.len() - 1]);
    assert!(last < 0.95 * first, "loss {first} -> {last}: {history:?}");
    assert!(rec[24] < 0.8 * rec[0], "L_rec {rec:?}");

    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("w.safetensors");
    model.save(&path, &HashMap::new()).unwrap();
    let loaded = FloatModel::load(&path, &Device::Cpu).unwrap();
    let a: Vec<f32> = model
        .forward(&x, false)
        .unwrap()
        .steps
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    let b: Vec<f32> = loaded
        .forward(&x, false)
        .unwrap()
        .steps
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    assert_eq!(a, b);

    // Weights trained with a part ablated load as they were trained, and the quantizer
    // refuses them: the kernel runs the whole network.
    for (ablated, attention, prior) in [("attention", false, true), ("prior", true, false)] {
        let path = dir.path().join(format!("{ablated}.safetensors"));
        model
            .save(&path, &HashMap::from([("ablate".to_string(), ablated.to_string())]))
            .unwrap();
        let loaded = FloatModel::load(&path, &Device::Cpu).unwrap();
        assert_eq!((loaded.attention, loaded.prior), (attention, prior), "{ablated}");
        let out = dir.path().join("never.bin");
        let err = eomap_tools::commands::quantize(&path, dir.path(), &out, 0.25, 8).unwrap_err();
        assert!(format!("{err:#}").contains("ablate"), "{err:#}");
        assert!(!out.exists());
    }
}

#[test]
fn quantized_blob_is_accepted_and_tracks_the_float_layers() {
    let data = tiny_shard(2, 4);
    let model = FloatModel::new(&Device::Cpu, 5, true).unwrap();
    let q =
        eomap_tools::quantize::quantize(&model, &data, 8, eomap_tools::quantize::DEFAULT_MAX_LATER_PERCENT).unwrap();
    eomap::Weights::parse(&q.blob).expect("the kernel takes the blob");
    // Three range methods, each with and without bias correction; the kept one is among them.
    assert_eq!(q.tried.len(), 6);
    assert!(q.tried.contains(&q.kept));
    let first = &q.layers[0];
    assert_eq!(first.name, "enc1a");
    assert!(first.sqnr_db.unwrap() > 25.0, "{:?}", first.sqnr_db);
    // Shared scales: a pool keeps its input's zero point and scale.
    assert_eq!(q.layers[2].output, q.layers[1].output);
}

#[test]
fn bad_weights_and_empty_calibration_are_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let model = FloatModel::new(&Device::Cpu, 1, true).unwrap();
    let path = dir.path().join("w.safetensors");
    model.save(&path, &HashMap::new()).unwrap();
    // Drop one tensor.
    let bytes = std::fs::read(&path).unwrap();
    let t = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let kept: Vec<(String, safetensors::tensor::TensorView<'_>)> =
        t.tensors().into_iter().filter(|(n, _)| n != "dec2a.weight").collect();
    let partial = dir.path().join("partial.safetensors");
    std::fs::write(&partial, safetensors::serialize(kept, None).unwrap()).unwrap();
    let err = format!("{:#}", FloatModel::load(&partial, &Device::Cpu).err().unwrap());
    assert!(err.contains("dec2a.weight") && err.contains("missing"), "{err}");

    let empty = Shard::default();
    let err = format!(
        "{:#}",
        eomap_tools::quantize::quantize(&model, &empty, 8, eomap_tools::quantize::DEFAULT_MAX_LATER_PERCENT)
            .err()
            .unwrap()
    );
    assert!(err.contains("empty"), "{err}");
}

#[test]
fn margin_meets_its_target_by_trading_aggressiveness() {
    let data = tiny_shard(2, 4);
    // A fresh model is late on many cells; ask for half its MR.
    let model = FloatModel::new(&Device::Cpu, 5, true).unwrap();
    let before = eomap_tools::float::train::evaluate_float(&model, &data, &Device::Cpu, 8)
        .unwrap()
        .row();
    assert!(before.mr > 0.0, "{before:?}");
    let target = before.mr / 2.0;
    let m = eomap_tools::float::margin::calibrate(&model, &data, target).unwrap();
    assert!(m.shift > 0.0 && m.after.mr <= target, "{m:?}");
    assert!(m.after.aggressiveness > m.before.aggressiveness, "{m:?}");
    // The model keeps the shift: evaluating again gives the calibrated row.
    let again = eomap_tools::float::train::evaluate_float(&model, &data, &Device::Cpu, 8)
        .unwrap()
        .row();
    assert_eq!(again.mr, m.after.mr);
    // Nothing to calibrate on is an error, not a silent no-op.
    let err = format!(
        "{:#}",
        eomap_tools::float::margin::calibrate(&model, &Shard::default(), 1.0).unwrap_err()
    );
    assert!(err.contains("empty"), "{err}");
}

#[test]
fn bias_correction_cancels_the_mean_weight_rounding_error() {
    use eomap_tools::float::model::{conv2d_same, input_tensor};
    use eomap_tools::quantize::{bias_correction, dequantized_channel_weights};
    let data = tiny_shard(2, 3);
    let model = FloatModel::new(&Device::Cpu, 11, true).unwrap();
    let correction = bias_correction(&model, &data, 64).unwrap();
    // The first convolution reads the raster, which int8 represents exactly: its output
    // differs from float only by the weights' rounding, so the correction must cancel
    // the per-channel mean of that difference over the calibration inputs.
    let layer = &eomap::arch::LAYERS[0];
    let (w, _) = model.params[0].as_ref().unwrap();
    let float_w: Vec<f32> = w.as_tensor().flatten_all().unwrap().to_vec1().unwrap();
    let dequantized = dequantized_channel_weights(&float_w, layer.out_channels);
    let dequantized = candle_core::Tensor::from_vec(dequantized, w.as_tensor().dims(), &Device::Cpu).unwrap();
    let rasters: Vec<&[i8]> = (0..data.len()).map(|i| data.input(i)).collect();
    let x = input_tensor(&rasters, &Device::Cpu).unwrap();
    let mean_error: Vec<f32> = (conv2d_same(&x, &dequantized, 1).unwrap() - conv2d_same(&x, w.as_tensor(), 1).unwrap())
        .unwrap()
        .mean_keepdim(3)
        .unwrap()
        .mean_keepdim(2)
        .unwrap()
        .mean_keepdim(0)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    let shifts = correction[0].as_ref().expect("a convolution has a correction");
    assert_eq!(shifts.len(), layer.out_channels);
    let largest = mean_error.iter().fold(0f32, |m, e| m.max(e.abs()));
    assert!(
        largest > 1e-5,
        "rounding leaves a mean error to correct: {mean_error:?}"
    );
    for (c, (&e, &s)) in mean_error.iter().zip(shifts).enumerate() {
        // Taking the shift off the bias leaves no mean error.
        assert!(
            (e as f64 - s).abs() < 1e-3 * largest as f64 + 1e-7,
            "channel {c}: error {e}, shift {s}"
        );
    }
    // Layers without weights get none.
    for (l, c) in eomap::arch::LAYERS.iter().zip(&correction) {
        assert_eq!(
            c.is_some(),
            l.kind == eomap::arch::LayerKind::Conv || l.kind == eomap::arch::LayerKind::Head
        );
    }
}
