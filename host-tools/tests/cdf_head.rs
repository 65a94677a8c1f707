//! The distributional head (`eomap train --head cdf`): its decision is the
//! best step for its trade-off, its loss is the mean cross-entropy, and a
//! model with it trains, saves, loads, calibrates and reaches the frontier,
//! while the int8 paths refuse it by name.

use assert_cmd::Command;
use candle_core::{Device, Tensor};
use eomap::geometry::T;
use eomap_tools::float::margin::{calibrate, Target};
use eomap_tools::float::model::{cdf_of, cdf_steps, FloatModel, HeadKind, CDF_BINS, CDF_LAMBDA, CDF_LAMBDA_KEY};
use eomap_tools::float::train::{batch_targets, cdf_loss, evaluate_float, Adam};
use rand::{Rng, SeedableRng};
use std::collections::HashMap;

mod common;

/// Runs `eomap` with `args`.
fn eomap(args: &[&std::ffi::OsStr]) -> std::process::Output {
    Command::cargo_bin("eomap").unwrap().args(args).output().unwrap()
}

/// A model's prior offsets, flat (`[T][bins]`); it must have them.
fn offsets_of(model: &FloatModel) -> Vec<f32> {
    let table = model.prior_offsets.as_ref().expect("the model has prior offsets");
    table.as_tensor().flatten_all().unwrap().to_vec1().unwrap()
}

/// A one-scene simulated set in `dir/data` (seed `seed`), read back, and the
/// input and truth of its first `n` samples.
fn small_set(
    dir: &std::path::Path,
    seed: u64,
    n: usize,
) -> (std::path::PathBuf, eomap_tools::data::shard::Shard, Tensor, Tensor) {
    let data_dir = dir.join("data");
    common::simulate(&data_dir, seed, 1);
    let data = eomap_tools::data::shard::read_dir(&data_dir).unwrap();
    let idx: Vec<usize> = (0..n.min(data.len())).collect();
    let (x, e, _) = batch_targets(&data, &idx, &Device::Cpu).unwrap();
    (data_dir, data, x, e)
}

/// `c_k` and the decision by plain loops: the running maximum of the
/// sigmoids, then the `k` of least `c_k + λ (31 − k)`.
fn naive_cost_and_best(logits: &[f32], lambda: f64) -> (Vec<f64>, f64) {
    let mut c = vec![0.0f64];
    for &z in logits {
        let q = 1.0 / (1.0 + (-(z as f64)).exp());
        c.push(q.max(*c.last().unwrap()));
    }
    let cost: Vec<f64> = (0..c.len()).map(|k| c[k] + lambda * (31 - k) as f64).collect();
    let best = cost.iter().copied().fold(f64::INFINITY, f64::min);
    (cost, best)
}

#[test]
fn the_decision_takes_the_least_expected_miss_plus_lambda_aggressiveness() {
    // By hand: no vehicle before step 10, then one with probability 1/2.
    // At λ = 0.01, k = 10 costs 0 + 0.21 and k = 30 costs 0.5 + 0.01: 10.
    // At λ = 0.1 the step is worth more: k = 30 costs 0.6, k = 10 costs 2.1.
    let mut logits = vec![-40.0f32; CDF_BINS];
    for z in logits.iter_mut().skip(10) {
        *z = 0.0;
    }
    let t = Tensor::from_vec(logits.clone(), (1, CDF_BINS, 1, 1), &Device::Cpu).unwrap();
    let free = Tensor::ones((1, 1, 1), candle_core::DType::F32, &Device::Cpu).unwrap();
    let at = |lambda: f64, mask: &Tensor| -> f32 {
        let p = cdf_steps(&cdf_of(&t).unwrap(), mask, lambda).unwrap();
        p.flatten_all().unwrap().to_vec1::<f32>().unwrap()[0]
    };
    assert_eq!(at(0.01, &free), 10.0);
    assert_eq!(at(0.1, &free), T as f32);
    // A cell the input shows occupied is 0 whatever the trade-off.
    assert_eq!(at(0.1, &free.zeros_like().unwrap()), 0.0);

    // Random logits, bins out of order too: the chosen step's cost is the least.
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let cells = 64;
    let logits: Vec<f32> = (0..CDF_BINS * cells).map(|_| rng.random_range(-9.0..3.0)).collect();
    let t = Tensor::from_vec(logits.clone(), (1, CDF_BINS, 8, 8), &Device::Cpu).unwrap();
    let mask = Tensor::ones((1, 8, 8), candle_core::DType::F32, &Device::Cpu).unwrap();
    for lambda in [1e-4, 3e-3, 0.02, 0.5] {
        let p: Vec<f32> = cdf_steps(&cdf_of(&t).unwrap(), &mask, lambda)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        for (cell, &k) in p.iter().enumerate() {
            let own: Vec<f32> = (0..CDF_BINS).map(|j| logits[j * cells + cell]).collect();
            let (cost, best) = naive_cost_and_best(&own, lambda);
            assert!(k >= 0.0 && k <= T as f32 && k.fract() == 0.0, "{k}");
            assert!(
                (cost[k as usize] - best).abs() < 1e-6,
                "cell {cell} λ {lambda}: k {k} {cost:?}"
            );
        }
    }
}

#[test]
fn the_loss_is_the_mean_cross_entropy_of_the_bins_over_free_cells() {
    // Two cells: one free with E = 5 and logits z_j = 0.1 j - 1, one masked (its terms are left out).
    let z: Vec<f32> = (0..CDF_BINS).map(|j| 0.1 * j as f32 - 1.0).collect();
    let mut logits = Vec::new();
    for &zj in &z {
        logits.extend([zj, 5.0]);
    }
    let logits = Tensor::from_vec(logits, (1, CDF_BINS, 1, 2), &Device::Cpu).unwrap();
    let e = Tensor::from_vec(vec![5.0f32, 0.0], (1, 1, 2), &Device::Cpu).unwrap();
    let mask = Tensor::from_vec(vec![1.0f32, 0.0], (1, 1, 2), &Device::Cpu).unwrap();
    let by_hand: f64 = z
        .iter()
        .enumerate()
        .map(|(j, &zj)| {
            let q = 1.0 / (1.0 + (-(zj as f64)).exp());
            if j >= 5 {
                -q.ln()
            } else {
                -(1.0 - q).ln()
            }
        })
        .sum::<f64>()
        / (CDF_BINS as f64 + 1.0);
    let got = cdf_loss(&logits, &e, &mask).unwrap().to_scalar::<f32>().unwrap() as f64;
    assert!((got - by_hand).abs() < 1e-5, "{got} against {by_hand}");
}

#[test]
fn a_distributional_model_trains_round_trips_and_calibrates_its_tradeoff() {
    let dir = tempfile::tempdir().unwrap();
    let (data_dir, data, x, e) = small_set(dir.path(), 3, 8);
    let model = FloatModel::new(&Device::Cpu, 3, true)
        .unwrap()
        .with_cdf_head(3)
        .unwrap();
    assert_eq!(model.head, HeadKind::Cdf { lambda: CDF_LAMBDA });
    let mask = eomap_tools::float::model::free_mask(&x).unwrap();
    let mut adam = Adam::new(model.named_vars(), 1e-3).unwrap();
    let mut history = Vec::new();
    for _ in 0..20 {
        let out = model.forward(&x, false).unwrap();
        assert_eq!(out.logit.dims(), [x.dim(0).unwrap(), CDF_BINS, 64, 64]);
        let l = cdf_loss(&out.logit, &e, &mask).unwrap();
        history.push(l.to_scalar::<f32>().unwrap());
        adam.step(&l).unwrap();
    }
    assert!(history[19] < 0.9 * history[0], "{history:?}");

    // The score `eval` prints is the training loss, counted cell by cell
    // (the batch mean divides by one cell-bin more); a map head has none.
    let score = eomap_tools::float::cross_entropy(&model, &data, 8).unwrap().unwrap();
    let loss = cdf_loss(&model.forward(&x, false).unwrap().logit, &e, &mask).unwrap();
    let (loss, terms) = (loss.to_scalar::<f32>().unwrap() as f64, score.terms.0 as f64);
    assert!(
        (score.all * terms / (terms + 1.0) - loss).abs() < 1e-4 * loss,
        "{score:?} against {loss}"
    );
    assert!(score.terms.1 > 0 && score.terms.1 < score.terms.0, "{score:?}");
    let map_head = FloatModel::new(&Device::Cpu, 3, true).unwrap();
    assert_eq!(eomap_tools::float::cross_entropy(&map_head, &data, 8).unwrap(), None);

    // Saved with a trade-off, loaded with it: the same maps.
    let path = dir.path().join("cdf.safetensors");
    let meta = HashMap::from([(CDF_LAMBDA_KEY.to_string(), "0.002".to_string())]);
    model.save(&path, &meta).unwrap();
    let loaded = FloatModel::load(&path, &Device::Cpu).unwrap();
    assert_eq!(loaded.head, HeadKind::Cdf { lambda: 0.002 });
    let maps = |m: &FloatModel| -> Vec<f32> {
        m.forward(&x, false)
            .unwrap()
            .steps
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap()
    };
    // `eval` prints it and writes it to its JSON, over the whole set.
    let json = dir.path().join("eval.json");
    let o = eomap(&[
        "eval".as_ref(),
        "--data".as_ref(),
        data_dir.as_os_str(),
        "--float".as_ref(),
        path.as_os_str(),
        "--json".as_ref(),
        json.as_os_str(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stdout).contains("float cross-entropy"));
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let whole = eomap_tools::float::cross_entropy(&loaded, &data, data.len())
        .unwrap()
        .unwrap();
    let printed = v["float_cross_entropy"]["all"].as_f64().unwrap();
    assert!((printed - whole.all).abs() < 1e-9, "{printed} against {whole:?}");
    let mut at_default = FloatModel::load(&path, &Device::Cpu).unwrap();
    at_default.head = HeadKind::Cdf { lambda: 0.002 };
    assert_eq!(maps(&loaded), maps(&at_default));

    // The margin moves the trade-off, not the weights: an MR target below the model's is met.
    let before = evaluate_float(&loaded, &data, 8).unwrap().row();
    if before.mr > 0.0 {
        let m = calibrate(&loaded, &data, Target::MaxMr(before.mr / 2.0)).unwrap();
        let lambda = m.lambda.expect("a distributional head's margin gives a trade-off");
        assert!(lambda < 0.002 && m.shift > 0.0, "{m:?}");
        assert!(
            m.after.mr <= before.mr / 2.0 && m.after.aggressiveness >= before.aggressiveness,
            "{m:?}"
        );
    }
    // Half way to the free map (aggressiveness 1): a larger trade-off, a later map.
    let budget = 1.0 + (before.aggressiveness - 1.0) / 2.0;
    let m = calibrate(&loaded, &data, Target::MaxAggressiveness(budget)).unwrap();
    assert!(m.after.aggressiveness <= budget && m.lambda.unwrap() > 0.002, "{m:?}");

    // Quantized: a version-5 blob with its trade-off, whose maps the
    // frontier's per-trade-off path reproduces exactly, and which agrees with float.
    let blob_path = dir.path().join("cdf.bin");
    let quantize = |extra: &[&str]| {
        Command::cargo_bin("eomap")
            .unwrap()
            .args(["quantize", "--weights"])
            .arg(&path)
            .arg("--calib")
            .arg(&data_dir)
            .arg("--out")
            .arg(&blob_path)
            .args(extra)
            .output()
            .unwrap()
    };
    let o = quantize(&["--safe"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("trade-off"));
    assert!(!blob_path.exists());
    let o = quantize(&[]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let bytes = std::fs::read(&blob_path).unwrap();
    // Version 8: the quantizer writes the interpolated table.
    assert_eq!(bytes[4..6], eomap::blob::VERSION.to_le_bytes());
    assert!(String::from_utf8_lossy(&o.stdout).contains("tie margin"));
    let int8 = eomap_tools::eval::methods::Int8::parse(&bytes).unwrap();
    assert_eq!(int8.head(), eomap::arch::HeadKind::Distribution);
    let lambda = int8.tradeoff().unwrap();
    assert!((lambda - 0.002).abs() < 1e-7, "{lambda}");
    let n = data.len().min(12);
    let direct = int8.predict_all(&data, n).unwrap();
    let at = int8.tradeoff_maps(&data, &[lambda, 0.05]).unwrap();
    assert_eq!(at[0].1[..n], direct[..]);
    let steps = |m: &Vec<Vec<u8>>| -> u64 { m.iter().flatten().map(|&b| b as u64).sum() };
    assert!(
        steps(&at[1].1) >= steps(&at[0].1),
        "a larger trade-off never makes a map earlier"
    );
    let float_maps = eomap_tools::float::tradeoff_maps(&loaded, &data, &[lambda]).unwrap();
    // The share of decided cells where a blob's maps decide float's step.
    let agree = |maps: &[Vec<u8>]| -> f64 {
        let (mut same, mut cells) = (0usize, 0usize);
        for (i, (f, q)) in float_maps[0].1.iter().zip(maps).enumerate() {
            for ((a, b), decided) in f.iter().zip(q).zip(data.decided(i)) {
                cells += decided as usize;
                same += (decided && a == b) as usize;
            }
        }
        same as f64 / cells as f64
    };
    let share = agree(&direct);
    assert!(
        share > 0.9,
        "int8 and float decide the same step on only {share} of the cells"
    );

    // By default a distributional head gets the widest activations the
    // kernel runs, 16 bits, and a 12-bit table index (4,096 `Q24`
    // probabilities, read interpolated: blob format 8). Asked for, it takes
    // 12-bit activations and a 14-bit index (16,384 entries).
    assert_eq!(bytes[18..20], 16u16.to_le_bytes(), "the header's activation bits");
    assert_eq!(
        bytes[4..6],
        eomap::blob::VERSION.to_le_bytes(),
        "the interpolated table's version"
    );
    let o = quantize(&["--activation-bits", "12", "--head-bits", "14"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let coarse = std::fs::read(&blob_path).unwrap();
    assert_eq!(coarse[18..20], 12u16.to_le_bytes(), "the header's activation bits");
    assert_eq!(coarse.len(), bytes.len() + 4 * (16384 - 4096), "the table's size");
    let coarse = eomap_tools::eval::methods::Int8::parse(&coarse).unwrap();
    assert_eq!(coarse.tradeoff(), int8.tradeoff());
    let coarse_maps = coarse.predict_all(&data, n).unwrap();
    assert!(agree(&coarse_maps) > 0.9, "{}", agree(&coarse_maps));
    // A 15-bit index is past the kernel's table.
    let o = quantize(&["--head-bits", "15"]);
    assert!(!o.status.success());
    // A margin given by hand is reported as given, and one that leans so far
    // that `check`'s same-step bar cannot hold is flagged before any check runs.
    let o = quantize(&["--tie-margin", "0.01,0"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("as --tie-margin gives it"), "{text}");
    assert!(text.contains("WARNING: same step on"), "{text}");
    // The margin chosen on another set (`--tie-calib`) says which; an empty one is refused.
    let o = quantize(&["--tie-calib", data_dir.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        text.contains(&format!("on the decided cells of {}", data_dir.display())),
        "{text}"
    );
    let empty = dir.path().join("no-samples");
    std::fs::create_dir_all(&empty).unwrap();
    assert!(!quantize(&["--tie-calib", empty.to_str().unwrap()]).status.success());
    std::fs::write(&blob_path, &bytes).unwrap();

    // The physics floor: the kernel's (`with_floor`) is the host's on the plain
    // maps; `quantize --floor` writes it; `check` gives float the same rule.
    use eomap::ops::floor::Floor;
    for floor in [
        Floor::plain(0),
        Floor::plain(3),
        Floor::dilated(1, 1),
        Floor::dilated(0, 2),
    ] {
        let floored = int8.with_floor(Some(floor)).unwrap();
        for (i, plain) in direct.iter().enumerate() {
            let mut by_host = plain.clone();
            eomap_tools::eval::frontier::floor_by_prior(&mut by_host, data.input(i), floor);
            assert_eq!(
                floored.predict(data.input(i)).unwrap(),
                by_host,
                "floor {floor:?}, sample {i}"
            );
        }
    }
    let floored_path = dir.path().join("cdf-floor.bin");
    let o = Command::cargo_bin("eomap")
        .unwrap()
        .args(["quantize", "--floor", "2", "--floor-dilation", "2", "--weights"])
        .arg(&path)
        .arg("--calib")
        .arg(&data_dir)
        .arg("--out")
        .arg(&floored_path)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let floored_bytes = std::fs::read(&floored_path).unwrap();
    let floored = eomap_tools::eval::methods::Int8::parse(&floored_bytes).unwrap();
    assert_eq!(floored.floor(), Some(Floor::dilated(2, 2)));
    assert_eq!(
        floored.predict(data.input(0)).unwrap(),
        int8.with_floor(Some(Floor::dilated(2, 2)))
            .unwrap()
            .predict(data.input(0))
            .unwrap()
    );
    let o = Command::cargo_bin("eomap")
        .unwrap()
        .args(["check", "--data"])
        .arg(&data_dir)
        .arg("--float")
        .arg(&path)
        .arg("--int8")
        .arg(&floored_path)
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&o.stdout);
    assert!(said.contains("physics floor (CM floor -2, dilated 2 cells)"), "{said}");

    // A trade-off in the metadata that is no positive number is refused when loading.
    let bad = dir.path().join("bad.safetensors");
    model
        .save(&bad, &HashMap::from([(CDF_LAMBDA_KEY.to_string(), "-1".to_string())]))
        .unwrap();
    let err = format!("{:#}", FloatModel::load(&bad, &Device::Cpu).err().unwrap());
    assert!(err.contains(CDF_LAMBDA_KEY), "{err}");

    // `eomap frontier` moves it by its trade-off, and `export-onnx` writes it.
    // The float model and its blob, each on the frontier by its trade-off.
    let out = dir.path().join("fr");
    for (flag, model, method) in [
        ("--float", &path, "float"),
        ("--int8", &blob_path, "int8"),
        ("--int8", &floored_path, "int8"),
    ] {
        let o = Command::cargo_bin("eomap")
            .unwrap()
            .args(["frontier", "--floor", "--calib"])
            .arg(&data_dir)
            .arg("--data")
            .arg(&data_dir)
            .arg(flag)
            .arg(model)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let json: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join("frontier.json")).unwrap()).unwrap();
        let curve = json["curves"]
            .as_array()
            .unwrap()
            .iter()
            .find(|c| c["method"] == method)
            .unwrap()
            .clone();
        assert_eq!(curve["shipped"]["knob"], "tradeoff", "{curve}");
        // With --floor the floored curve sits beside it, its shipped point at the blob's own floor.
        let floored_curve = json["curves"]
            .as_array()
            .unwrap()
            .iter()
            .find(|c| c["method"] == format!("{method}+cm"))
            .unwrap()
            .clone();
        assert_eq!(floored_curve["shipped"]["knob"], "tradeoff_floor");
        let own = if model == &floored_path { 2 } else { 0 };
        assert_eq!(floored_curve["shipped"]["steps"], own, "{method}");
    }
    let o = Command::cargo_bin("eomap")
        .unwrap()
        .args(["export-onnx", "--weights"])
        .arg(&path)
        .arg("--out")
        .arg(dir.path().join("x.onnx"))
        .output()
        .unwrap();
    // The ONNX graph takes the decision too (`tests/onnx.rs` runs it against candle).
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

/// The prior offsets (`train --prior-offsets`): zero at the start, so the
/// map is the model's own; the float table is row `k` where the kernel's
/// `prior_step` says `k`; they train, round-trip, quantize into a version-6
/// blob that agrees with float, and are refused where they do not belong.
#[test]
fn prior_offsets_follow_the_kernels_prior_step_and_reach_the_blob() {
    use eomap_tools::float::model::{prior_offsets, PRIOR_OFFSETS_NAME};
    let dir = tempfile::tempdir().unwrap();
    let (data_dir, data, x, _) = small_set(dir.path(), 4, 6);
    let idx: Vec<usize> = (0..x.dim(0).unwrap()).collect();
    let model = FloatModel::new(&Device::Cpu, 4, true)
        .unwrap()
        .with_cdf_head(4)
        .unwrap();
    let before = model
        .forward(&x, false)
        .unwrap()
        .logit
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    let mut model = model.with_prior_offsets().unwrap();
    let zero = model
        .forward(&x, false)
        .unwrap()
        .logit
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    assert_eq!(before, zero, "zero offsets change nothing");

    // A random table: the offsets of each cell are the row of the kernel's prior step.
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let v: Vec<f32> = (0..T * CDF_BINS).map(|_| rng.random_range(-6.0..6.0)).collect();
    let table = Tensor::from_vec(v.clone(), (T, CDF_BINS), &Device::Cpu).unwrap();
    let got = prior_offsets(&x, &table).unwrap();
    let got: Vec<f32> = got.flatten_all().unwrap().to_vec1().unwrap();
    let cells = 64 * 64;
    let mut covered = 0;
    for (b, &i) in idx.iter().enumerate() {
        let prior = &data.input(i)[eomap::channel::PRIOR * cells..(eomap::channel::PRIOR + 1) * cells];
        for (cell, &value) in prior.iter().enumerate() {
            let step = eomap::channel::prior_step(value);
            covered += usize::from(step.is_some());
            for j in 0..CDF_BINS {
                let expected = step.map_or(0.0, |k| v[k * CDF_BINS + j]);
                assert_eq!(
                    got[(b * CDF_BINS + j) * cells + cell],
                    expected,
                    "sample {i} cell {cell} bin {j}"
                );
            }
        }
    }
    assert!(covered > 0, "no prior cell in the samples");
    model.prior_offsets = Some(candle_core::Var::from_tensor(&table).unwrap());

    // Saved and loaded with the table; quantized into version 6, which agrees with float.
    let path = dir.path().join("offsets.safetensors");
    model.save(&path, &HashMap::new()).unwrap();
    let loaded = FloatModel::load(&path, &Device::Cpu).unwrap();
    assert_eq!(offsets_of(&loaded), v);
    let blob_path = dir.path().join("offsets.bin");
    let o = eomap(&[
        "quantize".as_ref(),
        "--weights".as_ref(),
        path.as_os_str(),
        "--calib".as_ref(),
        data_dir.as_os_str(),
        "--out".as_ref(),
        blob_path.as_os_str(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let bytes = std::fs::read(&blob_path).unwrap();
    assert_eq!(bytes[4..6], eomap::blob::VERSION.to_le_bytes());
    assert!(eomap::Weights::parse(&bytes).unwrap().prior_offsets());
    let int8 = eomap_tools::eval::methods::Int8::parse(&bytes).unwrap();
    let lambda = int8.tradeoff().unwrap();
    let n = data.len().min(12);
    let direct = int8.predict_all(&data, n).unwrap();
    let float_maps = eomap_tools::float::tradeoff_maps(&loaded, &data, &[lambda]).unwrap();
    let without = {
        let mut m = FloatModel::load(&path, &Device::Cpu).unwrap();
        m.prior_offsets = None;
        eomap_tools::float::tradeoff_maps(&m, &data, &[lambda]).unwrap()
    };
    let (mut same, mut moved, mut cells_seen) = (0usize, 0usize, 0usize);
    for (i, (f, q)) in float_maps[0].1.iter().zip(&direct).enumerate() {
        for (((a, b), c), decided) in f.iter().zip(q).zip(&without[0].1[i]).zip(data.decided(i)) {
            if decided {
                cells_seen += 1;
                same += usize::from(a == b);
                moved += usize::from(a != c);
            }
        }
    }
    assert!(moved > 0, "the offsets moved no float cell");
    let share = same as f64 / cells_seen as f64;
    assert!(
        share > 0.9,
        "int8 and float decide the same step on only {share} of the cells"
    );

    // Where they do not belong: a map head, and a map-head model whose file has them.
    let map = FloatModel::new(&Device::Cpu, 4, true).unwrap();
    assert!(map.with_prior_offsets().is_err());
    let o = Command::cargo_bin("eomap")
        .unwrap()
        .args(["train", "--prior-offsets", "--max-steps", "1", "--data"])
        .arg(&data_dir)
        .arg("--out")
        .arg(dir.path().join("map.safetensors"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--head cdf"));
    let bad = dir.path().join("bad.safetensors");
    let mut tensors: Vec<(String, Tensor)> = FloatModel::new(&Device::Cpu, 4, true)
        .unwrap()
        .named_vars()
        .into_iter()
        .map(|(n, v)| (n, v.as_tensor().clone()))
        .collect();
    tensors.push((PRIOR_OFFSETS_NAME.to_string(), table));
    eomap_tools::float::model::save_tensors(&bad, &tensors, &HashMap::new()).unwrap();
    let err = format!("{:#}", FloatModel::load(&bad, &Device::Cpu).err().unwrap());
    assert!(err.contains(PRIOR_OFFSETS_NAME), "{err}");

    // `eomap train --head cdf --prior-offsets` writes the table.
    let trained = dir.path().join("trained.safetensors");
    let o = Command::cargo_bin("eomap")
        .unwrap()
        .args([
            "train",
            "--head",
            "cdf",
            "--prior-offsets",
            "--max-steps",
            "2",
            "--batch",
            "2",
            "--data",
        ])
        .arg(&data_dir)
        .arg("--out")
        .arg(&trained)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let t = FloatModel::load(&trained, &Device::Cpu).unwrap();
    assert!(offsets_of(&t).iter().any(|&o| o != 0.0), "two steps moved no offset");
}
