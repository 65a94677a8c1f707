//! `eomap export-onnx` writes a graph onnxruntime runs to candle's float
//! output (within 1e-4 steps for the map head, the same step for the
//! distributional one), on the shipped weights and simulated samples.
//!
//! Needs Python with onnxruntime and numpy (`scripts/test.sh` installs them);
//! without them the test says SKIP, except under CI (`CI` set), where that
//! is a failure.

use assert_cmd::Command;
use eomap_tools::float::model::{input_tensor, FloatModel, HeadKind};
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

/// Exports `weights`, runs six simulated samples through onnxruntime and
/// candle, and returns both outputs (steps, `[6 · 64 · 64]`).
fn onnx_and_candle(weights: &Path) -> (Vec<f32>, Vec<f32>) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let dir = tempfile::tempdir().unwrap();
    let onnx = dir.path().join("eomap.onnx");
    let o = Command::cargo_bin("eomap")
        .unwrap()
        .args(["export-onnx", "--weights"])
        .arg(weights)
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
    let model = FloatModel::load(weights, &dev).unwrap();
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
    (got, expected)
}

/// The map head's output is continuous: within 1e-4 steps everywhere. The
/// distributional head's is a decision in whole steps: the same step on
/// all but a near tie in a thousand cells (onnxruntime's sigmoid is not
/// candle's to the last bit).
fn assert_agree(weights: &Path, min_distinct: usize) {
    let (got, expected) = onnx_and_candle(weights);
    let head = FloatModel::load(weights, &candle_core::Device::Cpu).unwrap().head;
    let max_diff = got
        .iter()
        .zip(&expected)
        .map(|(a, b)| (a - b).abs())
        .fold(0f32, f32::max);
    let same = got.iter().zip(&expected).filter(|(a, b)| a == b).count() as f64 / got.len() as f64;
    eprintln!(
        "{}: max |onnxruntime - candle| = {max_diff:e} steps, the same on {:.4} % of cells",
        weights.display(),
        100.0 * same
    );
    match head {
        HeadKind::Map => assert!(max_diff <= 1e-4, "max difference {max_diff} steps"),
        HeadKind::Cdf { .. } => {
            assert!(same >= 0.999, "the same step on only {same} of the cells");
            assert!(got.iter().all(|v| v.fract() == 0.0 && (0.0..=30.0).contains(v)));
        }
    }
    // Not a trivial map: the network's output varies across cells.
    let distinct: std::collections::BTreeSet<u32> = got.iter().map(|v| (v * 8.0) as u32).collect();
    assert!(distinct.len() > min_distinct, "{}", distinct.len());
}

#[test]
fn onnxruntime_matches_candle_on_the_shipped_weights_and_the_other_head() {
    if let Some(why) = onnxruntime_missing() {
        if std::env::var_os("CI").is_some() {
            panic!("under CI, but {why}");
        }
        eprintln!("SKIP ONNX test: {why}");
        return;
    }
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let shipped = root.join("weights/eomap-f32.safetensors");
    let head = FloatModel::load(&shipped, &candle_core::Device::Cpu).unwrap().head;
    assert_agree(&shipped, if head == HeadKind::Map { 20 } else { 10 });
    // The other kind of head, on the shipped body (a fresh head: its maps vary less).
    let mut other = FloatModel::load(&shipped, &candle_core::Device::Cpu).unwrap();
    other = match head {
        HeadKind::Map => other.with_cdf_head(5).unwrap(),
        HeadKind::Cdf { .. } => {
            let fresh = FloatModel::new(&candle_core::Device::Cpu, 5, true).unwrap();
            other.params[eomap::arch::HEAD_LAYER] = fresh.params[eomap::arch::HEAD_LAYER].clone();
            other.head = HeadKind::Map;
            other.prior_offsets = None;
            other
        }
    };
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("other.safetensors");
    other.save(&path, &std::collections::HashMap::new()).unwrap();
    assert_agree(&path, 1);
    // A distributional head with the prior offsets toggled: the graph's
    // one-hot of the prior channel and its 1x1 convolution, or their absence.
    if head != HeadKind::Map {
        let mut toggled = FloatModel::load(&shipped, &candle_core::Device::Cpu).unwrap();
        toggled.prior_offsets = match toggled.prior_offsets {
            Some(_) => None,
            None => {
                use rand::{Rng, SeedableRng};
                let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
                let (t, bins) = (eomap::geometry::T, eomap::arch::CDF_BINS);
                let v: Vec<f32> = (0..t * bins).map(|_| rng.random_range(-4.0..4.0)).collect();
                let table = candle_core::Tensor::from_vec(v, (t, bins), &candle_core::Device::Cpu).unwrap();
                Some(candle_core::Var::from_tensor(&table).unwrap())
            }
        };
        let path = dir.path().join("toggled.safetensors");
        toggled.save(&path, &std::collections::HashMap::new()).unwrap();
        assert_agree(&path, 5);
    }
}
