//! The `eomap` command end to end on small data.

use assert_cmd::Command;
use common::simulate;
use eomap_tools::data::shard::{read_dir, Shard};
use eomap_tools::eval::metrics::Metrics;
use std::path::Path;

mod common;

fn eomap() -> Command {
    Command::cargo_bin("eomap").unwrap()
}

#[test]
fn simulate_is_deterministic_and_has_unseen_vehicles() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    let said = simulate(&a, 11, 6);
    simulate(&b, 11, 6);
    // Same seed, same samples (the safetensors header's metadata order may differ).
    assert!(read_dir(&a).unwrap() == read_dir(&b).unwrap(), "same seed, same data");
    let data = read_dir(&a).unwrap();
    assert!(data.len() > 50, "{}", data.len());
    let with_unseen = (0..data.len()).filter(|&i| data.unseen(i).contains(&1)).count();
    let share = 100.0 * with_unseen as f64 / data.len() as f64;
    assert!(share >= 25.0, "{share}% of samples with unseen vehicles");
    assert!(said.contains(&format!("{share:.1}% with unseen vehicles")), "{said}");
    // Every sample's ego is drawn at full intensity in its own channel: a real raster.
    assert!((0..data.len()).all(|i| data.input(i)[6 * 4096..].contains(&127)));
}

#[test]
fn occlusion_hides_road_users_from_the_car_but_not_from_the_truth() {
    let dir = tempfile::tempdir().unwrap();
    let (plain, hidden) = (dir.path().join("plain"), dir.path().join("hidden"));
    simulate(&plain, 12, 4);
    let o = eomap()
        .args(["simulate", "--scenes", "4", "--seed", "12", "--occlusion", "--out"])
        .arg(&hidden)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (a, b) = (read_dir(&plain).unwrap(), read_dir(&hidden).unwrap());
    assert_eq!(a.len(), b.len());
    let unseen = |d: &Shard| {
        (0..d.len())
            .map(|i| d.unseen(i).iter().filter(|&&u| u == 1).count())
            .sum::<usize>()
    };
    let mut rasters_differ = 0;
    for i in 0..a.len() {
        assert_eq!(
            a.eom(i),
            b.eom(i),
            "sample {i}: the truth does not depend on what the car sees"
        );
        // A hidden vehicle may be unseen; a seen one never becomes unseen by hiding others.
        assert!(a.unseen(i).iter().zip(b.unseen(i)).all(|(&p, &h)| h >= p), "sample {i}");
        rasters_differ += usize::from(a.input(i) != b.input(i));
    }
    assert!(
        unseen(&b) > unseen(&a),
        "{} unseen cells with occlusion, {} without",
        unseen(&b),
        unseen(&a)
    );
    assert!(rasters_differ > 0, "no raster lost a hidden road user");
}

#[test]
fn eval_writes_json_and_a_dump_that_recomputes_the_metrics() {
    let dir = tempfile::tempdir().unwrap();
    let data_dir = dir.path().join("d");
    simulate(&data_dir, 3, 4);
    let (json, dump) = (dir.path().join("m.json"), dir.path().join("dump.safetensors"));
    let o = eomap()
        .args(["eval", "--baselines", "--data"])
        .arg(&data_dir)
        .arg("--json")
        .arg(&json)
        .arg("--dump")
        .arg(&dump)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let table = String::from_utf8(o.stdout).unwrap();
    for name in ["CV", "CA", "CM", "CY", "MR %", "MR unseen", "UR0.3", "MSE"] {
        assert!(table.contains(name), "{table}");
    }
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let data = read_dir(&data_dir).unwrap();
    assert_eq!(v["n_samples"], data.len() as u64);
    for key in [
        "mr",
        "mr_drivable",
        "mr_unseen",
        "aggressiveness",
        "ur_0.3",
        "ur_0.5",
        "ur_0.7",
        "mse",
    ] {
        assert!(v["models"]["cv"][key].is_number(), "{key}");
    }
    let bytes = std::fs::read(&dump).unwrap();
    let t = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let pred = t.tensor("pred.cv").unwrap();
    let mut m = Metrics::default();
    for i in 0..data.len() {
        let drivable: Vec<bool> = data.input(i)[..4096].iter().map(|&x| x > 0).collect();
        m.add(
            &pred.data()[i * 4096..(i + 1) * 4096],
            data.eom(i),
            data.unseen(i),
            &drivable,
        );
    }
    assert!((m.row().mr - v["models"]["cv"]["mr"].as_f64().unwrap()).abs() < 1e-9);
    assert!((m.row().mr_unseen - v["models"]["cv"]["mr_unseen"].as_f64().unwrap()).abs() < 1e-9);

    let pictures = dir.path().join("pics");
    let o = eomap()
        .args(["render", "--limit", "2", "--data"])
        .arg(&data_dir)
        .arg("--out")
        .arg(&pictures)
        .arg("--dump")
        .arg(&dump)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let pngs: Vec<_> = std::fs::read_dir(&pictures).unwrap().collect();
    assert_eq!(pngs.len(), 2);
}

#[test]
fn bad_input_is_a_clear_error_and_leaves_nothing_behind() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nope");
    let o = eomap()
        .args(["eval", "--baselines", "--data"])
        .arg(&missing)
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("nope"));

    // A truncated shard, then a foreign file: both named.
    let data_dir = dir.path().join("d");
    simulate(&data_dir, 4, 2);
    let shard = data_dir.join("shard-00000.safetensors");
    let bytes = std::fs::read(&shard).unwrap();
    std::fs::write(&shard, &bytes[..bytes.len() / 3]).unwrap();
    let json = dir.path().join("m.json");
    let o = eomap()
        .args(["eval", "--baselines", "--data"])
        .arg(&data_dir)
        .arg("--json")
        .arg(&json)
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("shard-00000.safetensors"), "{err}");
    assert!(!json.exists(), "no output after a failed run");
    std::fs::write(&shard, b"hello").unwrap();
    let o = eomap()
        .args(["eval", "--baselines", "--data"])
        .arg(&data_dir)
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(Shard::read(&shard).is_err());

    // An unknown flag value.
    let o = eomap()
        .args(["simulate", "--scenes", "many", "--out"])
        .arg(dir.path().join("x"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(!dir.path().join("x").exists());

    // A scene file with a bad line names the line.
    let scenes = dir.path().join("s.jsonl");
    std::fs::write(&scenes, "{\"id\":\"a\"}\n").unwrap();
    let o = eomap()
        .args(["samples", "--input"])
        .arg(&scenes)
        .arg("--out")
        .arg(dir.path().join("y"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("line 1"));
    assert!(!dir.path().join("y").exists());

    // simulate refuses to replace a directory holding other files.
    let mine = dir.path().join("mine");
    std::fs::create_dir(&mine).unwrap();
    std::fs::write(mine.join("notes.txt"), "keep me").unwrap();
    let o = eomap()
        .args(["simulate", "--scenes", "1", "--out"])
        .arg(&mine)
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert_eq!(std::fs::read_to_string(mine.join("notes.txt")).unwrap(), "keep me");
}

#[test]
fn upgrade_blob_rewrites_older_formats_and_refuses_the_rest() {
    let dir = tempfile::tempdir().unwrap();
    // The bundled blob is already the current version: a clear error, nothing written.
    let bundled = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../weights/eomap-int8.bin");
    let out = dir.path().join("up.bin");
    let upgrade = |input: &std::path::Path| {
        eomap()
            .args(["upgrade-blob", "--input"])
            .arg(input)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap()
    };
    let o = upgrade(&bundled);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    let version = u16::from_le_bytes([eomap::BUNDLED_BLOB[4], eomap::BUNDLED_BLOB[5]]);
    assert!(version >= eomap::blob::MAP_HEAD_VERSION);
    assert!(err.contains(&format!("unsupported blob version {version}")), "{err}");
    assert!(!out.exists());
    // A current blob whose head table has 256 entries (all format 1 could hold), and its
    // version-1 form: weights back to [out][in][ky][kx], a byte each; the head's int8
    // logit zero point 128 below its index of logit 0. The command gives the current bytes back.
    let mut layers = eomap::blob::testing::random_layers(9, eomap::ops::ActivationBits::INT8);
    let head = eomap::arch::LAYERS
        .iter()
        .position(|l| l.kind == eomap::arch::LayerKind::Head)
        .unwrap();
    layers[head].sections[3] = (0..256).map(|i| (i * 240 / 255) as u8).collect();
    layers[head].output_zero_point = 140;
    let current = eomap::blob::encode(&layers, eomap::ops::ActivationBits::INT8);
    let v1_layers: Vec<eomap::blob::LayerParams> = layers
        .iter()
        .zip(eomap::arch::LAYERS.iter())
        .map(|(p, l)| {
            let mut p = p.clone();
            if l.kind == eomap::arch::LayerKind::Conv {
                let (o, i, taps) = (l.out_channels, l.in_channels, l.kernel * l.kernel);
                let ohwi = p.sections[0].clone();
                p.sections[0] = (0..o * i * taps)
                    .map(|n| {
                        let (co, ci, tap) = (n / (i * taps), n / taps % i, n % taps);
                        let at = 2 * ((co * taps + tap) * i + ci);
                        i16::from_le_bytes([ohwi[at], ohwi[at + 1]]) as i8 as u8
                    })
                    .collect();
            }
            if l.kind == eomap::arch::LayerKind::Head {
                p.output_zero_point -= 128;
            }
            p
        })
        .collect();
    let v1_path = dir.path().join("v1.bin");
    std::fs::write(
        &v1_path,
        eomap::blob::encode_for(&v1_layers, 1, eomap::arch::ARCH_HASH, 0),
    )
    .unwrap();
    let o = upgrade(&v1_path);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stdout).contains("(version 1)"));
    assert_eq!(std::fs::read(&out).unwrap(), current);
}

/// Every numeric flag has a range: boundary and nonsense values of every
/// subcommand are refused with a message and a non-zero exit, never a panic,
/// and nothing is written.
#[test]
fn no_flag_value_panics() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let data = d.join("data");
    simulate(&data, 2, 1);
    let data = data.to_str().unwrap();
    let out = d.join("out");
    let out = out.to_str().unwrap();
    let weights = concat!(env!("CARGO_MANIFEST_DIR"), "/../weights/eomap-f32.safetensors");
    let blob = concat!(env!("CARGO_MANIFEST_DIR"), "/../weights/eomap-int8.bin");
    let with =
        |base: &[&str], extra: &[&str]| -> Vec<String> { base.iter().chain(extra).map(|s| s.to_string()).collect() };
    let sim = |extra: &[&str]| with(&["simulate", "--out", out], extra);
    let train = |extra: &[&str]| with(&["train", "--data", data, "--out", out], extra);
    let check = |extra: &[&str]| with(&["check", "--data", data, "--float", weights, "--int8", blob], extra);
    let quantize = |extra: &[&str]| {
        with(
            &["quantize", "--weights", weights, "--calib", data, "--out", out],
            extra,
        )
    };
    let margin = |extra: &[&str]| with(&["margin", "--weights", weights, "--calib", data, "--out", out], extra);
    let plain = |args: &[&str]| with(args, &[]);
    let cases: Vec<Vec<String>> = vec![
        sim(&["--scenes", "0"]),
        sim(&["--scenes", "-3"]),
        sim(&["--scenes", "1e99"]),
        sim(&["--shard-size", "0"]),
        sim(&["--shard-size", "99999999999"]),
        sim(&["--seed", "nan"]),
        train(&["--batch", "0"]),
        train(&["--epochs", "0"]),
        train(&["--max-steps", "0"]),
        train(&["--max-samples", "0"]),
        train(&["--lr", "nan"]),
        train(&["--lr", "-1"]),
        train(&["--lr", "inf"]),
        train(&["--checkpoint-every", "0"]),
        train(&["--beta", "0"]),
        train(&["--beta", "inf"]),
        train(&["--gamma-hard", "-1"]),
        train(&["--gamma-unseen", "nan"]),
        train(&["--soft-weight", "-0.5"]),
        train(&["--rec-weight", "x"]),
        train(&["--head", "cdf", "--late", "linear"]),
        train(&["--head", "cdf", "--ablate", "hard"]),
        train(&["--head", "quantile"]),
        check(&["--max-dmr", "nan"]),
        check(&["--max-dur", "-1"]),
        check(&["--max-later", "inf"]),
        quantize(&["--limit", "0"]),
        quantize(&["--max-later", "nan"]),
        quantize(&["--max-later", "101"]),
        quantize(&["--head-bits", "7"]),
        quantize(&["--head-bits", "15"]),
        quantize(&["--activation-bits", "7"]),
        quantize(&["--activation-bits", "17"]),
        quantize(&["--activation-bits", "x"]),
        quantize(&["--range-headroom", "0.9"]),
        quantize(&["--range-headroom", "nan"]),
        quantize(&["--range-headroom", "5"]),
        quantize(&["--wide-activations", "enc9"]),
        quantize(&["--wide-activations", "dec1a,head"]),
        quantize(&["--wide-activations", "softmax"]),
        check(&["--max-cell-off", "-1"]),
        check(&["--min-cells-within", "nan"]),
        plain(&["eval", "--data", data, "--baselines", "--v-in", "0"]),
        plain(&["eval", "--data", data, "--baselines", "--v-in", "inf"]),
        plain(&["frontier", "--calib", "nowhere", "--data", data, "--out", out]),
        plain(&[
            "frontier", "--calib", data, "--data", data, "--int8", weights, "--out", out,
        ]),
        margin(&["--max-mr", "nan"]),
        margin(&["--max-mr", "-0.5"]),
        margin(&["--max-aggr", "nan"]),
        margin(&["--max-aggr", "40"]),
        margin(&[]),
        margin(&["--max-mr", "1", "--max-aggr", "5"]),
        plain(&["firmware", "--scenes", "0"]),
        plain(&["firmware", "--scenes", "100000"]),
        plain(&["demo", "--out", out, "--scenes", "0"]),
        plain(&["render", "--data", data, "--out", out, "--limit", "0"]),
        plain(&["eval", "--data", data]),
        plain(&["eval", "--data", out, "--baselines"]),
        plain(&["upgrade-blob", "--input", weights, "--out", out]),
        plain(&["export-onnx", "--weights", blob, "--out", out]),
        plain(&["export-onnx", "--weights", data, "--out", out]),
        plain(&["firmware", "--blob", weights]),
        plain(&["render", "--data", data, "--out", out, "--dump", blob]),
        plain(&["import", "--input", data, "--out", out]),
        plain(&["import", "--input", blob, "--out", out]),
        plain(&["import", "--input", weights, "--out", out, "--format", "nuscenes"]),
        plain(&["import", "--input", weights, "--out", out, "--format", "scenarionet"]),
        plain(&["import", "--input", weights, "--out", out, "--format", "womd-json"]),
        plain(&["import", "--input", weights, "--out", out, "--format", "commonroad"]),
        plain(&[
            "import",
            "--input",
            weights,
            "--out",
            out,
            "--format",
            "av2-forecasting",
        ]),
        plain(&["import", "--input", d.join("nowhere").to_str().unwrap(), "--out", out]),
        plain(&["import", "--input", blob, "--out", out, "--stride", "0"]),
        plain(&["import", "--input", blob, "--out", out, "--max-egos", "-1"]),
    ];
    for args in cases {
        let o = eomap().args(&args).output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{args:?} succeeded");
        assert_ne!(o.status.code(), Some(101), "{args:?} panicked: {err}");
        assert!(!err.contains("panicked at"), "{args:?}: {err}");
        assert!(err.trim().len() > 10, "{args:?} said nothing: {err}");
        assert!(!Path::new(out).exists(), "{args:?} wrote {out}");
    }
}

/// `weights/eomap-f32.safetensors` with one tensor replaced: its first
/// value set to `value` (F32), or the whole tensor stored as I32.
fn edited_weights(path: &Path, tensor: &str, value: Option<f32>) {
    let shipped = std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/../weights/eomap-f32.safetensors")).unwrap();
    let st = safetensors::SafeTensors::deserialize(&shipped).unwrap();
    let mut owned: Vec<(String, safetensors::Dtype, Vec<usize>, Vec<u8>)> = st
        .tensors()
        .into_iter()
        .map(|(n, v)| (n, v.dtype(), v.shape().to_vec(), v.data().to_vec()))
        .collect();
    let t = owned.iter_mut().find(|t| t.0 == tensor).unwrap();
    match value {
        Some(v) => t.3[..4].copy_from_slice(&v.to_le_bytes()),
        None => {
            t.1 = safetensors::Dtype::I32;
            for w in t.3.chunks_exact_mut(4) {
                let f = f32::from_le_bytes([w[0], w[1], w[2], w[3]]);
                w.copy_from_slice(&((f * 100.0) as i32).to_le_bytes());
            }
        }
    }
    let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = owned
        .iter()
        .map(|(n, d, s, b)| {
            (
                n.clone(),
                safetensors::tensor::TensorView::new(*d, s.clone(), b).unwrap(),
            )
        })
        .collect();
    std::fs::write(path, safetensors::serialize(views, None).unwrap()).unwrap();
}

/// Non-finite, absurd or wrongly typed floats are refused with the file and
/// the tensor named, before any output exists; an output path that cannot be
/// written fails before the work, naming the culprit.
#[test]
fn bad_floats_and_bad_paths_are_refused_before_any_work() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let data = d.join("data");
    simulate(&data, 3, 2);
    let out = d.join("out.bin");
    let run = |args: Vec<std::ffi::OsString>| {
        let o = eomap().args(&args).output().unwrap();
        assert!(!o.status.success(), "{args:?} succeeded");
        String::from_utf8_lossy(&o.stderr).into_owned()
    };
    for (name, value, says) in [
        ("nan.safetensors", Some(f32::NAN), "NaN"),
        ("inf.safetensors", Some(f32::INFINITY), "inf"),
        ("huge.safetensors", Some(1e30), "1000000000000000000000000000000"),
        ("int.safetensors", None, "I32"),
    ] {
        let weights = d.join(name);
        edited_weights(&weights, "enc2a.weight", value);
        for command in [
            vec!["eval", "--data"],
            vec!["quantize", "--out", out.to_str().unwrap(), "--calib"],
            vec!["margin", "--max-mr", "1", "--out", out.to_str().unwrap(), "--calib"],
        ] {
            let weights_flag = if command[0] == "eval" { "--float" } else { "--weights" };
            let mut args: Vec<std::ffi::OsString> = command.iter().map(Into::into).collect();
            args.push(data.clone().into());
            args.push(weights_flag.into());
            args.push(weights.clone().into());
            let err = run(args);
            assert!(
                err.contains(name) && err.contains("enc2a.weight") && err.contains(says),
                "{err}"
            );
            assert!(!out.exists(), "{command:?} wrote its output");
        }
    }

    // A shard whose agents hold NaN.
    let shard = std::fs::read_dir(&data).unwrap().next().unwrap().unwrap().path();
    let mut parsed = Shard::read(&shard).unwrap();
    parsed.agents[5] = f32::NAN;
    let bad_data = d.join("bad-data");
    std::fs::create_dir(&bad_data).unwrap();
    parsed.write(&bad_data.join("shard-00000.safetensors")).unwrap();
    let err = run(vec![
        "eval".into(),
        "--baselines".into(),
        "--data".into(),
        bad_data.into(),
    ]);
    assert!(err.contains("agents") && err.contains("NaN"), "{err}");

    // Outputs under a regular file: named, and nothing of the work done.
    let afile = d.join("afile");
    std::fs::write(&afile, "x").unwrap();
    let sim_out = d.join("sim");
    let err = run(vec![
        "simulate".into(),
        "--scenes".into(),
        "1".into(),
        "--out".into(),
        sim_out.clone().into(),
        "--scenes-out".into(),
        afile.join("scenes.jsonl").into(),
    ]);
    assert!(err.contains("afile is a file, not a directory"), "{err}");
    assert!(!sim_out.exists(), "shards were written before the bad path was seen");
    let err = run(vec![
        "eval".into(),
        "--baselines".into(),
        "--data".into(),
        data.clone().into(),
        "--json".into(),
        afile.join("m.json").into(),
    ]);
    assert!(err.contains("afile is a file, not a directory"), "{err}");
    assert!(!err.contains("samples,"), "the evaluation ran first: {err}");
}
