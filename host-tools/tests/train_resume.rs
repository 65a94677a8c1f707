//! `eomap train` end to end: killed at a random point after its first
//! checkpoint and run again, it ends with exactly the weights of a run that
//! was never interrupted, and its curve has a row per checkpoint.

use assert_cmd::cargo::CommandCargoExt;
use candle_core::Device;
use eomap_tools::float::model::{read_safetensors, save_tensors};
use std::collections::HashMap;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

mod common;

fn train_args(data: &Path, out: &Path) -> Vec<String> {
    [
        "train",
        "--data",
        data.to_str().unwrap(),
        "--val",
        data.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--epochs",
        "3",
        "--batch",
        "2",
        "--max-samples",
        "10",
        "--checkpoint-every",
        "2",
        "--lr",
        "1e-3",
        "--schedule",
        "cosine",
    ]
    .map(String::from)
    .to_vec()
}

/// Runs `eomap train` to the end; returns what it said on stderr.
fn run_to_end(data: &Path, out: &Path) -> String {
    let o = Command::cargo_bin("eomap")
        .unwrap()
        .args(train_args(data, out))
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "{said}");
    said
}

fn tensors(path: &Path) -> HashMap<String, Vec<u8>> {
    let bytes = std::fs::read(path).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    st.tensors()
        .into_iter()
        .map(|(name, view)| (name, view.data().to_vec()))
        .collect()
}

#[test]
fn an_interrupted_run_resumes_to_the_same_weights() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    common::simulate(&data, 5, 2);

    let straight = dir.path().join("straight.safetensors");
    run_to_end(&data, &straight);

    // The same run, killed once its first checkpoint is on disk, then started again.
    let resumed = dir.path().join("resumed.safetensors");
    let ckpt = resumed.with_extension("ckpt.safetensors");
    let mut child = Command::cargo_bin("eomap")
        .unwrap()
        .args(train_args(&data, &resumed))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let start = Instant::now();
    while !ckpt.exists() && start.elapsed() < Duration::from_secs(120) {
        if child.try_wait().unwrap().is_some() {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let finished_alone = child.try_wait().unwrap().is_some();
    child.kill().ok();
    child.wait().unwrap();
    assert!(!finished_alone, "the run ended before it could be interrupted");
    assert!(ckpt.exists(), "no checkpoint was written");
    assert!(!resumed.exists(), "weights were written before the run ended");
    let said = run_to_end(&data, &resumed);
    assert!(said.contains("resuming"), "the second run started afresh: {said}");
    assert!(!ckpt.exists(), "the checkpoint outlived the finished run");
    assert_eq!(tensors(&straight), tensors(&resumed), "resumed weights differ");

    // 5 steps per epoch, a row at steps 2 and 4 of each epoch and one at its end
    // with the validation columns: 9 rows, the same whether interrupted or not.
    let curve = std::fs::read_to_string(resumed.with_extension("curve.csv")).unwrap();
    assert_eq!(
        curve,
        std::fs::read_to_string(straight.with_extension("curve.csv")).unwrap()
    );
    let rows: Vec<Vec<&str>> = curve.lines().skip(1).map(|l| l.split(',').collect()).collect();
    let steps: Vec<&str> = rows.iter().map(|r| r[1]).collect();
    assert_eq!(steps, ["2", "4", "5", "7", "9", "10", "12", "14", "15"]);
    for r in &rows {
        assert_eq!(r.len(), 12, "{r:?}");
        assert!(r[2].parse::<f64>().unwrap().is_finite(), "{r:?}");
        let validated = r[1].parse::<u32>().unwrap() % 5 == 0;
        assert_eq!(!r[7].is_empty(), validated, "validation only at epoch ends: {r:?}");
    }
    assert!(resumed.with_extension("curve.png").exists());
}

/// A checkpoint records the settings a resume must match: resuming with
/// another `--batch` (or learning rate, or loss balance) is an error that names the setting,
/// and the checkpoint is left as it was.
#[test]
fn a_resume_with_other_settings_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    common::simulate(&data, 5, 2);
    let out = dir.path().join("w.safetensors");
    let ckpt = out.with_extension("ckpt.safetensors");
    let mut child = Command::cargo_bin("eomap")
        .unwrap()
        .args(train_args(&data, &out))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let start = Instant::now();
    while !ckpt.exists() && start.elapsed() < Duration::from_secs(120) && child.try_wait().unwrap().is_none() {
        std::thread::sleep(Duration::from_millis(5));
    }
    child.kill().ok();
    child.wait().unwrap();
    assert!(ckpt.exists(), "no checkpoint to resume from");
    let before = std::fs::read(&ckpt).unwrap();
    for (flag, value) in [("--batch", "4"), ("--lr", "0.002")] {
        let mut args = train_args(&data, &out);
        let at = args.iter().position(|a| a == flag).unwrap();
        args[at + 1] = value.to_string();
        let o = Command::cargo_bin("eomap").unwrap().args(&args).output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "resumed with {flag} {value}");
        assert!(err.contains(&format!("{flag} = ")) && err.contains(value), "{err}");
        assert_eq!(std::fs::read(&ckpt).unwrap(), before, "the checkpoint changed");
        assert!(!out.exists());
    }
    let mut args = train_args(&data, &out);
    args.extend(["--beta".to_string(), "10".to_string()]);
    let o = Command::cargo_bin("eomap").unwrap().args(&args).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "resumed with another loss balance");
    assert!(err.contains("loss = ") && err.contains("--beta 10 "), "{err}");
    assert_eq!(std::fs::read(&ckpt).unwrap(), before, "the checkpoint changed");
    let mut grid_args = train_args(&data, &out);
    grid_args.push("--int8-weights".to_string());
    let o = Command::cargo_bin("eomap").unwrap().args(&grid_args).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "resumed float weights with --int8-weights");
    assert!(err.contains("--int8-weights = ") && err.contains("true"), "{err}");
    assert_eq!(std::fs::read(&ckpt).unwrap(), before, "the checkpoint changed");

    // A checkpoint from before the balance, the weights' grid and `--init`
    // were recorded was made with the paper's balance, float weights and a
    // fresh initialisation: another
    // balance is still refused, the paper's resumes.
    let (tensors, mut meta) = read_safetensors(&ckpt, &Device::Cpu).unwrap();
    assert!(meta.remove("setting.loss").is_some());
    assert!(meta.remove("setting.--int8-weights").is_some());
    assert!(meta.remove("setting.--init").is_some());
    let tensors: Vec<(String, candle_core::Tensor)> = tensors.into_iter().collect();
    save_tensors(&ckpt, &tensors, &meta).unwrap();
    let o = Command::cargo_bin("eomap").unwrap().args(&args).output().unwrap();
    assert!(
        !o.status.success(),
        "resumed an old checkpoint with another loss balance"
    );
    let o = Command::cargo_bin("eomap")
        .unwrap()
        .args(train_args(&data, &out))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(err.contains("resuming"), "{err}");
    assert!(out.exists());
}

/// `--init` fine-tunes: at a learning rate too small to move anything the
/// result is the init weights, not a fresh initialisation; weights trained
/// with another `--ablate`, or missing, are refused by name.
#[test]
fn fine_tuning_starts_from_the_init_weights() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    common::simulate(&data, 5, 2);
    let run = |extra: &[&str], out: &Path| {
        let mut args: Vec<String> = [
            "train",
            "--data",
            data.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--batch",
            "2",
            "--max-samples",
            "4",
        ]
        .map(String::from)
        .to_vec();
        args.extend(extra.iter().map(|a| a.to_string()));
        Command::cargo_bin("eomap").unwrap().args(&args).output().unwrap()
    };
    let weights = |path: &Path| -> Vec<f32> {
        let (t, _) = read_safetensors(path, &Device::Cpu).unwrap();
        let mut names: Vec<&String> = t.keys().collect();
        names.sort();
        names
            .iter()
            .flat_map(|n| t[*n].flatten_all().unwrap().to_vec1::<f32>().unwrap())
            .collect()
    };
    let max_diff = |a: &[f32], b: &[f32]| a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0f32, f32::max);
    let trained = dir.path().join("trained.safetensors");
    assert!(run(&["--max-steps", "2"], &trained).status.success());
    let tuned = dir.path().join("tuned.safetensors");
    let o = run(
        &["--init", trained.to_str().unwrap(), "--lr", "1e-9", "--max-steps", "1"],
        &tuned,
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let fresh = dir.path().join("fresh.safetensors");
    assert!(run(&["--lr", "1e-9", "--max-steps", "1"], &fresh).status.success());
    let (w, t, f) = (weights(&trained), weights(&tuned), weights(&fresh));
    assert!(
        max_diff(&t, &w) < 1e-5,
        "moved from the init weights by {}",
        max_diff(&t, &w)
    );
    assert!(
        max_diff(&f, &w) > 1e-4,
        "two steps moved the weights by only {}",
        max_diff(&f, &w)
    );
    let (_, meta) = read_safetensors(&tuned, &Device::Cpu).unwrap();
    assert_eq!(meta.get("init").map(String::as_str), trained.to_str());

    let o = run(
        &["--init", trained.to_str().unwrap(), "--ablate", "attention"],
        &dir.path().join("x.safetensors"),
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("--ablate"), "{err}");
    let missing = dir.path().join("none.safetensors");
    let o = run(
        &["--init", missing.to_str().unwrap()],
        &dir.path().join("y.safetensors"),
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("none.safetensors"), "{err}");
}
