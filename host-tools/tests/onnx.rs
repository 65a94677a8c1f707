//! `eomap export-onnx` writes a graph onnxruntime runs to candle's float
//! output within 1e-4 steps, on the shipped weights and simulated samples.
//!
//! Needs Python with onnxruntime and numpy (`scripts/test.sh` installs them);
//! without them the test says SKIP, except under CI (`CI` set), where that
//! is a failure.

use assert_cmd::Command;
use eomap_tools::float::model::{input_tensor, FloatModel};
use std::path::Path;

mod common;

fn onnxruntime_missing() -> Option<String> {
    let probe = std::process::Command::new("python3")
        .args(["-c", "import onnxruntime, numpy"])
        .output();
    match probe {
        Ok(o) if o.status.success() => None,
        Ok(o) => Some(format!(
            "python3 cannot import onnxruntime and numpy ({})",
            String::from_utf8_lossy(&o.stderr).lines().last().unwrap_or_default()
        )),
        Err(e) => Some(format!("no python3: {e}")),
    }
}

#[test]
fn onnxruntime_matches_candle_on_the_shipped_weights() {
    if let Some(why) = onnxruntime_missing() {
        if std::env::var_os("CI").is_some() {
            panic!("under CI, but {why}");
        }
        eprintln!("SKIP ONNX test: {why}");
        return;
    }
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let weights = root.join("weights/eomap-f32.safetensors");
    let dir = tempfile::tempdir().unwrap();
    let onnx = dir.path().join("eomap.onnx");
    let o = Command::cargo_bin("eomap")
        .unwrap()
        .args(["export-onnx", "--weights"])
        .arg(&weights)
        .arg("--out")
        .arg(&onnx)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));

    // Six samples of a simulated scene, with unseen vehicles among them.
    let data = dir.path().join("data");
    common::simulate(&data, 31, 1);
    let shard = eomap_tools::data::shard::read_dir(&data).unwrap();
    let picks: Vec<usize> = (0..shard.len()).step_by((shard.len() / 6).max(1)).take(6).collect();
    let rasters: Vec<&[i8]> = picks.iter().map(|&i| shard.input(i)).collect();
    let dev = candle_core::Device::Cpu;
    let x = input_tensor(&rasters, &dev).unwrap();
    let model = FloatModel::load(&weights, &dev).unwrap();
    let expected: Vec<f32> = model
        .forward(&x, false)
        .unwrap()
        .steps
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();

    let inputs: Vec<f32> = x.flatten_all().unwrap().to_vec1().unwrap();
    let input_path = dir.path().join("in.f32");
    std::fs::write(
        &input_path,
        inputs.iter().flat_map(|v| v.to_le_bytes()).collect::<Vec<u8>>(),
    )
    .unwrap();
    let output_path = dir.path().join("out.f32");
    let run = std::process::Command::new("python3")
        .arg(root.join("scripts/onnx_check.py"))
        .arg(&onnx)
        .arg(&input_path)
        .arg(picks.len().to_string())
        .arg(&output_path)
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let got: Vec<f32> = std::fs::read(&output_path)
        .unwrap()
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    assert_eq!(got.len(), expected.len());
    let max_diff = got
        .iter()
        .zip(&expected)
        .map(|(a, b)| (a - b).abs())
        .fold(0f32, f32::max);
    eprintln!("{} maps: max |onnxruntime - candle| = {max_diff:e} steps", picks.len());
    assert!(max_diff <= 1e-4, "max difference {max_diff} steps");
    // Not a trivial map: the network's output varies across cells.
    let distinct: std::collections::BTreeSet<u32> = got.iter().map(|v| (v * 8.0) as u32).collect();
    assert!(distinct.len() > 20, "{}", distinct.len());
}
