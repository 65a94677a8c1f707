//! The shipped weights: the bundled blob agrees with the float weights on a
//! small freshly simulated set, metric by metric and cell by cell, as
//! `eomap check` measures it with its defaults (issue #11's bar).

use assert_cmd::Command;
use std::path::{Path, PathBuf};
use std::process::Output;

mod common;

/// `eomap check` of `blob` against `float` on `data`, with `flags` before the paths
/// (none: the check's defaults).
fn check(data: &Path, float: &Path, blob: &Path, flags: &[&str]) -> Output {
    Command::cargo_bin("eomap")
        .unwrap()
        .arg("check")
        .args(flags)
        .arg("--data")
        .arg(data)
        .arg("--float")
        .arg(float)
        .arg("--int8")
        .arg(blob)
        .output()
        .unwrap()
}

#[test]
fn bundled_blob_agrees_with_the_float_weights() {
    let weights = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../weights");
    let (float, int8) = (weights.join("eomap-f32.safetensors"), weights.join("eomap-int8.bin"));
    // The bundled blob is the one the kernel exposes.
    assert_eq!(std::fs::read(&int8).unwrap(), eomap::BUNDLED_BLOB);
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("d");
    common::simulate(&data, 31337, 6);
    // The check's defaults for the blob's head: |dMR| <= 0.05, |dUR| <= 0.5, and for a
    // map head within one code on >= 99 % of decided cells, later by more than one
    // code on <= 0.01 %; for a distributional head (whole steps, a tie margin) later
    // on <= 0.01 %, no cell more than a step later, the same step on >= 98 % (issue #38).
    let head = eomap::Weights::parse(eomap::BUNDLED_BLOB).unwrap().head();
    let tol = eomap_tools::eval::agreement::Tolerances::for_head(head);
    let out = check(&data, &float, &int8, &[]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(text.contains("PASS"), "{text}");
    let bar = format!("within 1 code(s) on >= {}% of decided cells", tol.cells_within.1);
    assert!(text.contains(&bar), "{text}");
    assert!(text.contains("within 0/1/2/4 codes"), "{text}");
    if head == eomap::arch::HeadKind::Distribution {
        assert!(text.contains("at most"), "{text}");
        // Issue #38's step bar, a default for this head and asked for here too.
        let out = check(&data, &float, &int8, &["--max-later-codes", "8"]);
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(out.status.success(), "{text}");
        assert!(text.contains("no cell later by more than 8 code(s)"), "{text}");
        // The shipped blob leans: without its tie margin the same blob fails the bar.
        let weights = eomap::Weights::parse(eomap::BUNDLED_BLOB).unwrap();
        assert_ne!(weights.tie_margin(), Some(eomap::ops::cdf_head::TieMargin::NONE));
        let plain = eomap_tools::quantize::rewrite(eomap::BUNDLED_BLOB, |w| {
            w.with_tie_margin(eomap::ops::cdf_head::TieMargin::NONE)
        })
        .unwrap();
        let plain_path = dir.path().join("no-margin.bin");
        std::fs::write(&plain_path, plain).unwrap();
        let out = check(&data, &float, &plain_path, &[]);
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(!out.status.success() && text.contains("FAIL"), "{text}");
    }
}

/// The bar tells a blob that follows float cell by cell from one that only
/// agrees on the metrics: the same weights with int8 activations
/// (`quantize --activation-bits 8 --head-bits 12`) keep the metrics but fail the check.
/// The weights shipped before the prior offsets (`weights/no-offsets/`):
/// the shipped ones with int8 activations move UR0.5 by 1.8 points on this
/// set (two of its 113 samples), past the metric tolerance too.
#[test]
fn int8_activations_fail_the_cell_level_bar() {
    let weights = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../weights");
    let float = weights.join("no-offsets/eomap-f32.safetensors");
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("d");
    common::simulate(&data, 31338, 3);
    let blob = dir.path().join("int8.bin");
    let quantize = Command::cargo_bin("eomap")
        .unwrap()
        .args([
            "quantize",
            "--activation-bits",
            "8",
            "--head-bits",
            "12",
            "--range-headroom",
            "1",
            "--limit",
            "32",
            "--calib",
        ])
        .arg(&data)
        .arg("--weights")
        .arg(&float)
        .arg("--out")
        .arg(&blob)
        .output()
        .unwrap();
    assert!(
        quantize.status.success(),
        "{}",
        String::from_utf8_lossy(&quantize.stderr)
    );
    let out = check(&data, &float, &blob, &[]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(1), "{text}");
    assert!(text.contains("FAIL"), "{text}");
    // The metric tolerances alone pass it.
    let metrics_only = [
        "--max-later",
        "100",
        "--min-cells-within",
        "0",
        "--max-dmr",
        "0.1",
        "--max-dur",
        "1",
        "--max-later-codes",
        "240",
    ];
    let out = check(&data, &float, &blob, &metrics_only);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}");
}

/// `check` holds the agreement between one model's two forms only: the
/// previous map-head float weights against the shipped blob are refused,
/// naming both, before any sample is predicted.
#[test]
fn check_refuses_a_float_model_and_a_blob_with_different_heads() {
    let weights = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../weights");
    let (float, int8) = (
        weights.join("map-head/eomap-f32.safetensors"),
        weights.join("eomap-int8.bin"),
    );
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("d");
    common::simulate(&data, 31339, 1);
    let out = check(&data, &float, &int8, &[]);
    let err = String::from_utf8_lossy(&out.stderr);
    let bundled = eomap::Weights::parse(eomap::BUNDLED_BLOB).unwrap().head();
    assert_eq!(bundled, eomap::arch::HeadKind::Distribution);
    assert!(!out.status.success());
    assert!(err.contains("different models"), "{err}");
    assert!(err.contains("map head") && err.contains("distributional head"), "{err}");
}
