//! The shipped weights: the bundled int8 blob agrees with the float weights
//! on a small freshly simulated set, as `eomap check` measures it.

use assert_cmd::Command;
use std::path::PathBuf;

mod common;

#[test]
fn bundled_blob_agrees_with_the_float_weights() {
    let weights = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../weights");
    let (float, int8) = (weights.join("eomap-f32.safetensors"), weights.join("eomap-int8.bin"));
    // The bundled blob is the one the kernel exposes.
    assert_eq!(std::fs::read(&int8).unwrap(), eomap::BUNDLED_BLOB);
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("d");
    common::simulate(&data, 31337, 6);
    let out = Command::cargo_bin("eomap")
        .unwrap()
        .args(["check", "--data"])
        .arg(&data)
        .arg("--float")
        .arg(&float)
        .arg("--int8")
        .arg(&int8)
        // The check's defaults: |dMR| <= 0.1, |dUR| <= 1; the cell-level figures are printed.
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(text.contains("PASS"), "{text}");
    assert!(text.contains("within 0/1/2/4 codes"), "{text}");
}
