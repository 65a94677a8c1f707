//! Import of the real Waymo Open Motion Dataset scenario in `../shared/data/womd/`.
//! Skips with a message when the data is absent, unless `EOMAP_REQUIRE_DATA=1` (CI).

use eomap_tools::data::import::womd::{present_steps, read_file};
use eomap_tools::data::sample::make_sample;
use std::path::PathBuf;

const SCENARIO: &str = "womd/motion_data_one_scenario.tfrecord";

fn candidates() -> Vec<PathBuf> {
    eomap_tools::shared_data_candidates(SCENARIO)
}

fn data() -> Option<PathBuf> {
    let tried = candidates();
    if let Some(path) = tried.iter().find(|p| p.exists()) {
        return Some(path.clone());
    }
    let list: Vec<String> = tried.iter().map(|p| p.display().to_string()).collect();
    if std::env::var("EOMAP_REQUIRE_DATA").is_ok_and(|v| v == "1") {
        panic!(
            "EOMAP_REQUIRE_DATA=1 but the scenario is in none of: {}",
            list.join(", ")
        );
    }
    eprintln!("SKIP: the scenario is in none of: {}", list.join(", "));
    None
}

#[test]
fn the_real_scenario_imports_as_41_samples() {
    let Some(path) = data() else { return };
    let scenes = read_file(&path).unwrap();
    assert_eq!(scenes.len(), 1);
    let s = &scenes[0];
    assert_eq!(s.id, "637f20cafde22ff8");
    assert_eq!(s.steps(), 91);
    assert_eq!(s.tracks.len(), 83, "70 vehicles, 10 pedestrians, 3 cyclists");
    assert!(s.lanes.len() > 50 && !s.crosswalks.is_empty());
    let samples: Vec<_> = present_steps(s).filter_map(|t| make_sample(s, t)).collect();
    assert_eq!(present_steps(s), 20..=60);
    assert_eq!(samples.len(), 41);
    let drawn: Vec<usize> = samples.iter().map(|x| x.drawn_agents).collect();
    assert!(drawn.iter().all(|&n| (10..=64).contains(&n)), "{drawn:?}");
    let unseen = samples.iter().filter(|x| x.unseen.contains(&1)).count();
    assert!(unseen >= 30, "{unseen} of 41 samples with unseen vehicles");

    // The ego is heading up: its present box covers more rows than columns, around row 51.
    let ego = samples[0].input.plane(eomap::channel::EGO);
    let cells: Vec<(usize, usize)> = (0..4096).filter(|&i| ego[i] == 127).map(|i| (i / 64, i % 64)).collect();
    let rows = cells.iter().map(|c| c.0).max().unwrap() - cells.iter().map(|c| c.0).min().unwrap() + 1;
    let cols = cells.iter().map(|c| c.1).max().unwrap() - cells.iter().map(|c| c.1).min().unwrap() + 1;
    assert!(rows > cols, "{rows} rows x {cols} columns");
    assert!(cells.iter().any(|c| c.0 == 51));
}

#[test]
fn damaged_files_are_refused_with_a_clear_error() {
    let Some(path) = data() else { return };
    let bytes = std::fs::read(&path).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let write = |name: &str, b: &[u8]| {
        let p = dir.path().join(name);
        std::fs::write(&p, b).unwrap();
        p
    };
    let mut flipped = bytes.clone();
    flipped[bytes.len() / 2] ^= 0x10;
    let err = format!("{:#}", read_file(&write("flipped.tfrecord", &flipped)).unwrap_err());
    assert!(err.contains("record 0") && err.contains("checksum"), "{err}");

    let err = format!(
        "{:#}",
        read_file(&write("short.tfrecord", &bytes[..bytes.len() - 1000])).unwrap_err()
    );
    assert!(err.contains("truncated"), "{err}");

    let err = format!(
        "{:#}",
        read_file(&write("text.tfrecord", b"this is not a TFRecord file at all")).unwrap_err()
    );
    assert!(err.contains("not a valid TFRecord"), "{err}");
}

#[test]
fn on_real_data_the_oracle_is_not_told_an_arrival_rate() {
    let Some(path) = data() else { return };
    let dir = tempfile::tempdir().unwrap();
    let (womd, calib, out) = (
        dir.path().join("womd"),
        dir.path().join("calib"),
        dir.path().join("out"),
    );
    let eomap = || assert_cmd::Command::cargo_bin("eomap").unwrap();
    eomap()
        .arg("import-womd")
        .arg("--input")
        .arg(&path)
        .arg("--out")
        .arg(&womd)
        .assert()
        .success();
    eomap()
        .args(["simulate", "--scenes", "2", "--seed", "9", "--out"])
        .arg(&calib)
        .assert()
        .success();
    let o = eomap()
        .args(["frontier", "--oracle", "--calib"])
        .arg(&calib)
        .arg("--data")
        .arg(&womd)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{text}{}", String::from_utf8_lossy(&o.stderr));
    assert!(text.contains("oracle+rate left out"), "{text}");
    let json: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("frontier.json")).unwrap()).unwrap();
    let names: Vec<&str> = json["curves"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["method"].as_str().unwrap())
        .collect();
    assert!(
        names.contains(&"oracle") && !names.contains(&"oracle+rate"),
        "{names:?}"
    );
}
