//! `eomap frontier` end to end on two small sets: every method gets a
//! curve, operating points are chosen within their budgets on the
//! calibration set, and the table, JSON and picture are written.

use assert_cmd::Command;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Output;

mod common;

/// `eomap frontier FLAGS --calib CALIB --data VAL --out OUT`.
fn frontier(flags: &[&str], calib: &Path, val: &Path, out: &Path) -> Output {
    Command::cargo_bin("eomap")
        .unwrap()
        .arg("frontier")
        .args(flags)
        .arg("--calib")
        .arg(calib)
        .arg("--data")
        .arg(val)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap()
}

/// The `frontier.json` written to `out`.
fn frontier_json(out: &Path) -> Value {
    serde_json::from_slice(&std::fs::read(out.join("frontier.json")).unwrap()).unwrap()
}

/// The curve of `method` in a `frontier.json`.
fn curve(json: &Value, method: &str) -> Value {
    json["curves"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["method"] == method)
        .unwrap_or_else(|| panic!("no {method} curve"))
        .clone()
}

#[test]
fn the_frontier_chooses_on_calibration_and_reads_on_validation() {
    let dir = tempfile::tempdir().unwrap();
    let (calib, val, out) = (dir.path().join("calib"), dir.path().join("val"), dir.path().join("out"));
    common::simulate(&calib, 5, 2);
    common::simulate(&val, 6, 2);
    let weights = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../weights");
    let (float, int8) = (weights.join("eomap-f32.safetensors"), weights.join("eomap-int8.bin"));
    let models = ["--float", float.to_str().unwrap(), "--int8", int8.to_str().unwrap()];
    let o = frontier(&models, &calib, &val, &out);
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{text}\n{}", String::from_utf8_lossy(&o.stderr));
    assert!(text.contains("trivial map"), "{text}");
    let json = frontier_json(&out);
    let curves = json["curves"].as_array().unwrap();
    let names: Vec<&str> = curves.iter().map(|c| c["method"].as_str().unwrap()).collect();
    assert_eq!(names, ["cv", "ca", "cm", "cy", "ci", "float", "int8"]);
    let budgets: Vec<f64> = json["budgets"]
        .as_array()
        .unwrap()
        .iter()
        .map(|b| b.as_f64().unwrap())
        .collect();
    for c in curves {
        for (chosen, budget) in c["at_aggressiveness"].as_array().unwrap().iter().zip(&budgets) {
            if chosen.is_null() {
                continue;
            }
            // Within the budget where it was chosen; what validation says is only read.
            assert!(
                chosen["calib"]["aggressiveness"].as_f64().unwrap() <= *budget,
                "{chosen}"
            );
            assert!(chosen["val"]["mr"].as_f64().is_some());
        }
        // The best case is chosen on validation, so no point validation reads
        // within a budget does better there.
        let best_cases = c["best_case_at_aggressiveness"].as_array().unwrap();
        assert_eq!(best_cases.len(), budgets.len());
        for (best, budget) in best_cases.iter().zip(&budgets) {
            for p in c["points"].as_array().unwrap() {
                let (a, mr) = (
                    p["val"]["aggressiveness"].as_f64().unwrap(),
                    p["val"]["mr"].as_f64().unwrap(),
                );
                if a <= *budget {
                    assert!(best["mr"].as_f64().unwrap() <= mr + 1e-12, "{best} against {p}");
                    assert!(best["aggressiveness"].as_f64().unwrap() <= *budget);
                }
            }
        }
    }
    assert!(text.contains("best case"), "{text}");
    let png = std::fs::read(out.join("frontier.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
}

#[test]
fn the_floor_only_makes_maps_earlier_and_needs_the_distributional_head() {
    let dir = tempfile::tempdir().unwrap();
    let (calib, val, out) = (dir.path().join("calib"), dir.path().join("val"), dir.path().join("out"));
    common::simulate(&calib, 7, 1);
    common::simulate(&val, 8, 1);
    let weights = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../weights");
    let run = |float: PathBuf| frontier(&["--floor", "--float", float.to_str().unwrap()], &calib, &val, &out);
    let o = run(weights.join("eomap-f32.safetensors"));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let json = frontier_json(&out);
    let (plain, floored) = (curve(&json, "float"), curve(&json, "float+cm"));
    let mut compared = 0;
    for p in floored["points"].as_array().unwrap() {
        assert_eq!(p["knob"], "tradeoff_floor");
        let twin = plain["points"]
            .as_array()
            .unwrap()
            .iter()
            .find(|q| q["lambda"] == p["lambda"])
            .unwrap();
        for set in ["calib", "val"] {
            let (a, b) = (&twin[set], &p[set]);
            // Earlier maps: never more misses, never less aggressive.
            assert!(b["mr"].as_f64().unwrap() <= a["mr"].as_f64().unwrap() + 1e-12, "{p}");
            assert!(
                b["aggressiveness"].as_f64().unwrap() >= a["aggressiveness"].as_f64().unwrap() - 1e-12,
                "{p}"
            );
        }
        compared += 1;
    }
    assert!(compared >= 5 * 48, "{compared} floored points");

    // The map head has no trade-off to floor: refused, and nothing is written.
    let out_before = std::fs::read(out.join("frontier.json")).unwrap();
    let o = run(weights.join("map-head/eomap-f32.safetensors"));
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("distributional head"));
    assert_eq!(std::fs::read(out.join("frontier.json")).unwrap(), out_before);
}

#[test]
fn the_oracle_misses_only_unseen_cells_and_ships_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let (calib, val, out) = (dir.path().join("calib"), dir.path().join("val"), dir.path().join("out"));
    common::simulate(&calib, 9, 2);
    common::simulate(&val, 10, 2);
    let o = frontier(&["--oracle"], &calib, &val, &out);
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{text}\n{}", String::from_utf8_lossy(&o.stderr));
    assert!(text.contains("ORACLE") && text.contains("ORACLE+RATE"), "{text}");
    let json = frontier_json(&out);
    for name in ["oracle", "oracle+rate"] {
        oracle_curve_holds(&curve(&json, name));
    }
}

/// What holds of a seen-future oracle's curve, told the arrival rate or not.
fn oracle_curve_holds(oracle: &Value) {
    assert!(oracle["shipped"].is_null(), "the oracle ships nothing");
    let points = oracle["points"].as_array().unwrap();
    assert!(points.len() >= 48, "{} points", points.len());
    let mut unseen_missed = 0.0;
    for set in ["calib", "val"] {
        let rows: Vec<(f64, f64, f64)> = points
            .iter()
            .map(|p| {
                let r = &p[set];
                let f = |k: &str| r[k].as_f64().unwrap();
                (f("mr"), f("mr_unseen"), f("aggressiveness"))
            })
            .collect();
        for (p, &(mr, unseen, _)) in points.iter().zip(&rows) {
            // Told the truth off the unseen mask, it misses only on it, until
            // the trade-off is worth a sure miss: a known step `e` turns free
            // once `λ (C − 1 − e) > 1`, so past `λ = 1/30` at the earliest.
            if p["lambda"].as_f64().unwrap() < 1.0 / 30.0 {
                assert!((mr - unseen).abs() < 1e-9, "{set}: {p}");
            }
            unseen_missed += unseen;
        }
        // A larger trade-off never makes a cell earlier: MR never falls, nor aggressiveness rises.
        for w in rows.windows(2) {
            assert!(w[1].0 >= w[0].0 - 1e-12 && w[1].2 <= w[0].2 + 1e-12, "{set}: {w:?}");
        }
    }
    // The sets have unseen vehicles, so somewhere along the curve the oracle misses them.
    assert!(unseen_missed > 0.0);
}

/// The frontier streams its sets in chunks: each knob's sums over chunks
/// of 7 samples, and the oracle's table counted chunk by chunk, give the
/// curves of the whole sets, and the chunks are the set's samples in order.
#[test]
fn chunked_sums_give_the_curves_of_the_whole_sets() {
    use eomap_tools::data::shard;
    use eomap_tools::eval::frontier::{self, Sums};
    let dir = tempfile::tempdir().unwrap();
    let (calib_dir, val_dir) = (dir.path().join("calib"), dir.path().join("val"));
    common::simulate(&calib_dir, 8, 1);
    common::simulate(&val_dir, 9, 1);
    let (calib, val) = (shard::read_dir(&calib_dir).unwrap(), shard::read_dir(&val_dir).unwrap());
    let chunks = |d: &Path| -> Vec<shard::Shard> { shard::chunks(d, 7).unwrap().map(Result::unwrap).collect() };
    let (calib_chunks, val_chunks) = (chunks(&calib_dir), chunks(&val_dir));
    assert!(val_chunks.len() > 2 && val_chunks.iter().all(|c| (1..=7).contains(&c.len())));
    let ids: Vec<String> = val_chunks.iter().flat_map(|c| c.ids.clone()).collect();
    assert_eq!(ids, val.ids);
    assert_eq!(val_chunks[1].eom(0), val.eom(7));

    let lambdas = [2e-3, 2e-2];
    let mut tables = frontier::OracleTables::default();
    for c in &calib_chunks {
        tables.add(c);
    }
    let decisions = tables.decisions(&lambdas);
    let whole_oracle = frontier::oracle_bases(&calib, &val, &lambdas);
    let whole: Vec<(String, frontier::Base, frontier::Base)> = frontier::rule_bases(&calib)
        .into_iter()
        .zip(frontier::rule_bases(&val))
        .map(|((name, c), (_, v))| (name, c, v))
        .chain([("oracle".to_string(), whole_oracle.plain.0, whole_oracle.plain.1)])
        .collect();
    let bases_of = |chunk: &shard::Shard| -> Vec<frontier::Base> {
        let rules = frontier::rule_bases(chunk).into_iter().map(|(_, b)| b);
        rules.chain([decisions.bases(chunk).0]).collect()
    };
    let shipped = Some(frontier::Knob::Shift {
        steps: 0,
        dilate: false,
    });
    for (m, (name, c, v)) in whole.iter().enumerate() {
        let shipped = shipped.filter(|_| name != "ci" && name != "oracle");
        let expected = frontier::curve(name, (c, &calib), (v, &val), shipped);
        let sum = |set: &[shard::Shard]| {
            let mut sums: Option<Sums> = None;
            for chunk in set {
                let base = bases_of(chunk).swap_remove(m);
                sums.get_or_insert_with(|| Sums::new(&base, shipped)).add(&base, chunk);
            }
            sums.unwrap()
        };
        let streamed = frontier::curve_of_sums(name, &sum(&calib_chunks), &sum(&val_chunks));
        assert_eq!(
            serde_json::to_value(&streamed).unwrap(),
            serde_json::to_value(&expected).unwrap(),
            "{name}"
        );
    }
}
