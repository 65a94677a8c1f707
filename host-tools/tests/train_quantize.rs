//! Training falls, weights round-trip, quantization gives a blob the kernel
//! takes, and bad inputs are refused by name.

use candle_core::Device;
use eomap_tools::data::sample::make_sample;
use eomap_tools::data::shard::Shard;
use eomap_tools::data::sim::{sample_times, simulate_scene};
use eomap_tools::float::model::FloatModel;
use eomap_tools::float::train::{batch_targets, losses, Adam, LossWeights};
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
        let l = losses(&out.steps, &e, &m, &LossWeights::default(), None).unwrap();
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
        let args = eomap_tools::cli::quantize::QuantizeArgs {
            weights: path.clone(),
            calib: dir.path().to_path_buf(),
            out: out.clone(),
            safe: false,
            max_later: None,
            head_bits: Some(12),
            activation_bits: Some(12),
            range_headroom: 1.25,
            limit: 8,
            wide_activations: Vec::new(),
            floor: None,
            floor_dilation: 0,
            sign: Some(eomap_tools::signing::test_key_paths().0),
            tie_margin: None,
            tie_calib: None,
        };
        let err = args.run().unwrap_err();
        assert!(format!("{err:#}").contains("ablate"), "{err:#}");
        assert!(!out.exists());
        assert!(
            !eomap_tools::signing::signature_path(&out).exists(),
            "no signature of a blob never written"
        );
    }
}

#[test]
fn quantized_blob_is_accepted_and_tracks_the_float_layers() {
    let data = tiny_shard(2, 4);
    let model = FloatModel::new(&Device::Cpu, 5, true).unwrap();
    let options = eomap_tools::quantize::Options {
        limit: 8,
        ..Default::default()
    };
    let q = eomap_tools::quantize::quantize(&model, &data, options).unwrap();
    eomap::Weights::parse(&q.blob).expect("the kernel takes the blob");
    // Three range methods, each with and without bias correction; the kept one is among them.
    assert_eq!(q.tried.len(), 6);
    assert!(q.tried.contains(&q.kept));
    let first = &q.layers[0];
    assert_eq!(first.name, "enc1a");
    assert!(first.sqnr_db.unwrap() > 25.0, "{:?}", first.sqnr_db);
    // Shared scales: a pool keeps its input's zero point and scale.
    assert_eq!(q.layers[2].output, q.layers[1].output);
    // Every layer with an int8 output says what rounding it alone does to the
    // map; the softmax and the head have none.
    for l in &q.layers {
        let has_grid = l.output.is_some() && l.name != "head";
        assert_eq!(l.alone.is_some(), has_grid, "{}", l.name);
        if let Some(a) = &l.alone {
            assert!(a.cells() > 0, "{}", l.name);
        }
    }
    // The same measure tells a coarse grid from the calibrated one.
    use eomap_tools::quantize::report::alone_agreement;
    let grid = |scale_times: f64| -> Vec<Option<eomap_tools::quantize::calibrate::QParams>> {
        q.layers
            .iter()
            .map(|l| {
                (l.name == "dec1b").then(|| {
                    let p = l.output.unwrap();
                    eomap_tools::quantize::calibrate::QParams {
                        scale: p.scale * scale_times,
                        ..p
                    }
                })
            })
            .collect()
    };
    let at = q.layers.iter().position(|l| l.name == "dec1b").unwrap();
    let mut float = Vec::new();
    eomap_tools::float::predict_bits(&model, &data, 8, 4, |_, bits| float.push(bits)).unwrap();
    let calibrated = alone_agreement(&model, &grid(1.0), &data, &float).unwrap()[at]
        .clone()
        .unwrap();
    let coarse = alone_agreement(&model, &grid(64.0), &data, &float).unwrap()[at]
        .clone()
        .unwrap();
    assert_eq!(
        calibrated.within_percent(1),
        q.layers[at].alone.as_ref().unwrap().within_percent(1)
    );
    assert!(
        coarse.within_percent(1) < calibrated.within_percent(1),
        "{} against {}",
        coarse.within_percent(1),
        calibrated.within_percent(1)
    );
    // Each kind of rounding, on every layer at once, over the same cells; a
    // grid 16 times finer over the same ranges costs the map less.
    let s = &q.sources;
    for a in [&s.weights, &s.activations, &s.finer, &s.finer_full_range] {
        assert_eq!(a.cells(), calibrated.cells());
    }
    assert!(s.finer.within_percent(1) >= s.activations.within_percent(1));
    assert!(
        s.weights.within_percent(0) < 100.0,
        "rounding these weights moves some cell"
    );
    // Weights already on their int8 grids lose nothing to the rounding.
    for (w, _) in model.params.iter().flatten() {
        w.set(&eomap_tools::float::weight_grid::snapped(w.as_tensor()).unwrap())
            .unwrap();
    }
    let mut on_grid_float = Vec::new();
    eomap_tools::float::predict_bits(&model, &data, 8, 4, |_, bits| on_grid_float.push(bits)).unwrap();
    let act: Vec<_> = q.layers.iter().map(|l| l.output).collect();
    use eomap_tools::quantize::report::{parse_wide, rounding_sources};
    let all = parse_wide(&["all".to_string()]).unwrap();
    let sources = rounding_sources(&model, &act, &Vec::new(), &act, Some(&all), &data, &on_grid_float).unwrap();
    assert_eq!(sources.weights.within_percent(1), 100.0);
    // The mixed row with every layer wide is the finer row over the same
    // ranges; with none wide, it is the int8 activations row.
    let (wide, finer) = (sources.wide.as_ref().unwrap(), &sources.finer_full_range);
    assert_eq!(wide.cells(), finer.cells());
    for codes in [0, 1, 2] {
        assert_eq!(wide.within_percent(codes), finer.within_percent(codes));
    }
    assert_eq!(wide.later_by_more_than_percent(1), finer.later_by_more_than_percent(1));
    let none = [false; eomap::arch::LAYER_COUNT];
    let sources = rounding_sources(&model, &act, &Vec::new(), &act, Some(&none), &data, &on_grid_float).unwrap();
    let (wide, int8) = (sources.wide.as_ref().unwrap(), &sources.activations);
    for codes in [0, 1, 2] {
        assert_eq!(wide.within_percent(codes), int8.within_percent(codes));
    }
    assert!(
        finer.within_percent(0) > int8.within_percent(0),
        "the finer grid moves fewer cells than int8"
    );
}

/// `--int8-weights`: the model learns through weights rounded to their
/// int8 grid, saves them on it, and its int8 blob then holds its own
/// weights (rounding them costs the map nothing).
#[test]
fn weights_trained_on_their_int8_grid_are_saved_on_it() {
    use eomap_tools::float::weight_grid::snapped;
    let data = tiny_shard(2, 2);
    let (x, e, m) = batch(&data, 4);
    let mut model = FloatModel::new(&Device::Cpu, 3, true).unwrap();
    model.int8_weights = true;
    let mut adam = Adam::new(model.named_vars(), 1e-3).unwrap();
    let mut rec = Vec::new();
    for _ in 0..25 {
        let out = model.forward(&x, false).unwrap();
        let l = losses(&out.steps, &e, &m, &LossWeights::default(), None).unwrap();
        rec.push(l.terms[0]);
        adam.step(&l.total).unwrap();
    }
    assert!(rec[24] < 0.8 * rec[0], "learns through the rounding: L_rec {rec:?}");
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("w.safetensors");
    model.save(&path, &HashMap::new()).unwrap();
    let loaded = FloatModel::load(&path, &Device::Cpu).unwrap();
    let mut on_grid = 0;
    for ((_, saved), (_, latent)) in loaded.named_vars().iter().zip(model.named_vars()) {
        let (saved, latent) = (saved.as_tensor(), latent.as_tensor());
        let values = |t: &candle_core::Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        if saved.rank() == 4 {
            assert_eq!(values(saved), values(&snapped(saved).unwrap()), "saved on the grid");
            assert_eq!(
                values(saved),
                values(&snapped(latent).unwrap()),
                "the latent weights, rounded"
            );
            on_grid += 1;
        } else {
            assert_eq!(values(saved), values(latent), "biases as trained");
        }
    }
    assert!(on_grid > 10);
    let q = eomap_tools::quantize::quantize(&loaded, &data, eomap_tools::quantize::Options::default()).unwrap();
    assert_eq!(q.sources.weights.within_percent(0), 100.0);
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
        eomap_tools::quantize::quantize(&model, &empty, eomap_tools::quantize::Options::default())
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
    let before = eomap_tools::float::train::evaluate_float(&model, &data, 8)
        .unwrap()
        .row();
    assert!(before.mr > 0.0, "{before:?}");
    let target = before.mr / 2.0;
    let m = eomap_tools::float::margin::calibrate(&model, &data, eomap_tools::float::margin::Target::MaxMr(target))
        .unwrap();
    assert!(m.shift > 0.0 && m.after.mr <= target, "{m:?}");
    assert!(m.after.aggressiveness > m.before.aggressiveness, "{m:?}");
    // The model keeps the shift: evaluating again gives the calibrated row.
    let again = eomap_tools::float::train::evaluate_float(&model, &data, 8)
        .unwrap()
        .row();
    assert_eq!(again.mr, m.after.mr);
    // An aggressiveness target below the model's: the bias goes up (a later map) until within it.
    use eomap_tools::float::margin::Target;
    let budget = m.after.aggressiveness - 1.0;
    let a = eomap_tools::float::margin::calibrate(&model, &data, Target::MaxAggressiveness(budget)).unwrap();
    assert!(a.shift < 0.0 && a.after.aggressiveness <= budget, "{a:?}");
    assert!(
        a.after.aggressiveness > budget - 0.2,
        "the largest shift within the budget: {a:?}"
    );
    assert!(a.after.mr >= m.after.mr, "{a:?}");
    // Nothing to calibrate on is an error, not a silent no-op.
    let err = format!(
        "{:#}",
        eomap_tools::float::margin::calibrate(
            &model,
            &Shard::default(),
            eomap_tools::float::margin::Target::MaxMr(1.0)
        )
        .unwrap_err()
    );
    assert!(err.contains("empty"), "{err}");
}

/// Bias correction measured by what it claims, on the blob the quantizer
/// writes: the first convolution's pre-activation as int8 computes it
/// (the blob's int8 weights and int32 bias at the scales its record holds;
/// the raster is exact in int8) differs from float by a per-channel mean
/// error, and the corrected blob's mean error is a small part of the
/// uncorrected one's.
#[test]
fn bias_correction_removes_most_of_the_mean_int8_error() {
    use eomap::arch::{LayerKind, LAYERS};
    use eomap_tools::float::model::{conv2d_same, input_tensor};
    use eomap_tools::quantize::bias::bias_correction;
    use eomap_tools::quantize::calibrate::{activation_params, observe, RangeMethod};
    use eomap_tools::quantize::params::layer_params;
    let dev = Device::Cpu;
    let data = tiny_shard(2, 3);
    let model = FloatModel::new(&dev, 11, true).unwrap();
    let bits = eomap::ops::ActivationBits::INT12;
    let grids = eomap_tools::quantize::calibrate::Grids {
        head_len: 4096,
        head: eomap::arch::HeadKind::Map,
        bits,
        headroom: 1.0,
    };
    let act = activation_params(&observe(&model, &data, 64).unwrap(), RangeMethod::MinMax, &grids);
    let correction = bias_correction(&model, &data, 64).unwrap();
    let layer = &LAYERS[0];
    let (cout, cin, k) = (layer.out_channels, layer.in_channels, layer.kernel);
    let rasters: Vec<&[i8]> = (0..data.len()).map(|i| data.input(i)).collect();
    let x = input_tensor(&rasters, &dev).unwrap();
    let (w, b) = model.params[0].as_ref().unwrap();
    let float = conv2d_same(&x, w.as_tensor(), 1)
        .unwrap()
        .broadcast_add(&b.as_tensor().reshape((1, cout, 1, 1)).unwrap())
        .unwrap();

    // Per output channel: mean over samples and cells of (int8's pre-activation − float's), real units.
    let mean_error = |corr: &[Option<Vec<f64>>]| -> Vec<f64> {
        let blob = eomap::blob::encode(&layer_params(&model, &act, (4096, 0), corr, bits).unwrap(), bits);
        let weights = eomap::Weights::parse(&blob).unwrap();
        let r = weights.layer(0).unwrap();
        let [codes, bias, requant, _] = r.sections;
        let word = |s: &[u8], i: usize| i32::from_le_bytes(s[4 * i..4 * i + 4].try_into().unwrap());
        // The weight scale of channel c from its requantization: m·2^(shift−31) = in·w / out.
        let w_scale: Vec<f64> = (0..cout)
            .map(|c| {
                let (m, shift) = (word(requant, 2 * c), word(requant, 2 * c + 1));
                m as f64 * 2f64.powi(shift - 31) * r.output_scale as f64 / r.input_scale as f64
            })
            .collect();
        // The blob stores [out][ky][kx][in] as i16; candle wants [out][in][ky][kx].
        let mut oihw = vec![0f32; cout * cin * k * k];
        for co in 0..cout {
            for tap in 0..k * k {
                for ci in 0..cin {
                    let at = ((co * k * k + tap) * cin + ci) * 2;
                    let q = i16::from_le_bytes([codes[at], codes[at + 1]]);
                    oihw[(co * cin + ci) * k * k + tap] = (q as f64 * w_scale[co]) as f32;
                }
            }
        }
        let bias: Vec<f32> = (0..cout)
            .map(|c| (word(bias, c) as f64 * r.input_scale as f64 * w_scale[c]) as f32)
            .collect();
        let wq = candle_core::Tensor::from_vec(oihw, w.as_tensor().dims(), &dev).unwrap();
        let bq = candle_core::Tensor::from_vec(bias, (1, cout, 1, 1), &dev).unwrap();
        let int8 = conv2d_same(&x, &wq, 1).unwrap().broadcast_add(&bq).unwrap();
        let per_channel: Vec<f32> = (int8 - &float)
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
        per_channel.into_iter().map(f64::from).collect()
    };
    let mean_abs = |v: &[f64]| v.iter().map(|e| e.abs()).sum::<f64>() / v.len() as f64;
    let before = mean_error(&[]);
    let after = mean_error(&correction);
    assert!(
        mean_abs(&before) > 1e-5,
        "rounding leaves a mean error to correct: {before:?}"
    );
    assert!(
        mean_abs(&after) < 0.1 * mean_abs(&before),
        "mean |error| {} before, {} after",
        mean_abs(&before),
        mean_abs(&after)
    );
    // Layers without weights get no correction.
    for (l, c) in LAYERS.iter().zip(&correction) {
        assert_eq!(c.is_some(), matches!(l.kind, LayerKind::Conv | LayerKind::Head));
    }
}
