//! Helpers the `eomap` command's integration tests share.

use std::path::Path;

/// Runs `eomap simulate --scenes N --seed S --out OUT`, asserting success; returns its stdout.
pub fn simulate(out: &Path, seed: u64, scenes: u64) -> String {
    let o = assert_cmd::Command::cargo_bin("eomap")
        .unwrap()
        .args([
            "simulate",
            "--scenes",
            &scenes.to_string(),
            "--seed",
            &seed.to_string(),
            "--out",
        ])
        .arg(out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8(o.stdout).unwrap()
}
