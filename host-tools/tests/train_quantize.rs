//! Training falls, weights round-trip, quantization gives a blob the kernel
//! takes, and bad inputs are refused by name.

use candle_core::Device;
use eomap_tools::model::FloatModel;
use eomap_tools::sample::make_sample;
use eomap_tools::shard::Shard;
use eomap_tools::sim::{sample_times, simulate_scene};
use eomap_tools::train::{batch_targets, losses, Adam};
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
    let loaded = FloatModel::load(&path, &Device::Cpu, true).unwrap();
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
}

#[test]
fn quantized_blob_is_accepted_and_tracks_the_float_layers() {
    let data = tiny_shard(2, 4);
    let model = FloatModel::new(&Device::Cpu, 5, true).unwrap();
    let q =
        eomap_tools::quantize::quantize(&model, &data, 8, eomap_tools::quantize::DEFAULT_MAX_LATER_PERCENT).unwrap();
    eomap::Weights::parse(&q.blob).expect("the kernel takes the blob");
    assert_eq!(q.tried.len(), 3);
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
    let err = format!("{:#}", FloatModel::load(&partial, &Device::Cpu, true).err().unwrap());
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
    let before = eomap_tools::train::evaluate_float(&model, &data, &Device::Cpu, 8)
        .unwrap()
        .row();
    assert!(before.mr > 0.0, "{before:?}");
    let target = before.mr / 2.0;
    let m = eomap_tools::margin::calibrate(&model, &data, target).unwrap();
    assert!(m.shift > 0.0 && m.after.mr <= target, "{m:?}");
    assert!(m.after.aggressiveness > m.before.aggressiveness, "{m:?}");
    // The model keeps the shift: evaluating again gives the calibrated row.
    let again = eomap_tools::train::evaluate_float(&model, &data, &Device::Cpu, 8)
        .unwrap()
        .row();
    assert_eq!(again.mr, m.after.mr);
    // Nothing to calibrate on is an error, not a silent no-op.
    let err = format!(
        "{:#}",
        eomap_tools::margin::calibrate(&model, &Shard::default(), 1.0).unwrap_err()
    );
    assert!(err.contains("empty"), "{err}");
}
