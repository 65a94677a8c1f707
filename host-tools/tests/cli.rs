//! The `eomap` command end to end on small data.

use assert_cmd::Command;
use common::simulate;
use eomap_tools::metrics::Metrics;
use eomap_tools::shard::{read_dir, Shard};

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
    for name in ["CV", "CA", "CM", "CY", "MR %", "UR0.3", "MSE"] {
        assert!(table.contains(name), "{table}");
    }
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let data = read_dir(&data_dir).unwrap();
    assert_eq!(v["n_samples"], data.len() as u64);
    for key in [
        "mr",
        "mr_drivable",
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
fn upgrade_blob_rewrites_version_1_and_refuses_the_rest() {
    let dir = tempfile::tempdir().unwrap();
    // The bundled blob is already version 2: a clear error, nothing written.
    let bundled = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../weights/eomap-int8.bin");
    let out = dir.path().join("up.bin");
    let o = eomap()
        .args(["upgrade-blob", "--input"])
        .arg(&bundled)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("unsupported blob version 2"), "{err}");
    assert!(!out.exists());
    // Its version-1 form (weights back to [out][in][ky][kx], a byte each) upgrades to it byte for byte.
    let v2 = std::fs::read(&bundled).unwrap();
    let weights = eomap::Weights::parse(&v2).unwrap();
    let layers: Vec<eomap::blob::LayerParams> = weights
        .layers()
        .iter()
        .zip(eomap::arch::LAYERS.iter())
        .map(|(r, l)| {
            let mut sections = r.sections.map(|s| s.to_vec());
            if l.kind == eomap::arch::LayerKind::Conv {
                let (o, i, taps) = (l.out_channels, l.in_channels, l.kernel * l.kernel);
                sections[0] = (0..o * i * taps)
                    .map(|n| {
                        let (co, ci, tap) = (n / (i * taps), n / taps % i, n % taps);
                        let at = 2 * ((co * taps + tap) * i + ci);
                        i16::from_le_bytes([r.sections[0][at], r.sections[0][at + 1]]) as i8 as u8
                    })
                    .collect();
            }
            eomap::blob::LayerParams {
                sections,
                ..eomap::blob::LayerParams::from_record(r)
            }
        })
        .collect();
    let v1_path = dir.path().join("v1.bin");
    std::fs::write(&v1_path, eomap::blob::encode_for(&layers, 1, eomap::arch::ARCH_HASH)).unwrap();
    let o = eomap()
        .args(["upgrade-blob", "--input"])
        .arg(&v1_path)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(std::fs::read(&out).unwrap(), v2);
}
