//! The Cortex-M7 firmware under QEMU agrees with the host, bit for bit.
//!
//! Skips (with a message) when `qemu-system-arm` or the thumbv7em target is
//! missing, unless `EOMAP_REQUIRE_QEMU=1` (set by `.ci/run`) makes that a failure.

use assert_cmd::Command;

fn tool_missing() -> Option<String> {
    let qemu = std::process::Command::new("qemu-system-arm").arg("--version").output();
    if qemu.map(|o| !o.status.success()).unwrap_or(true) {
        return Some("qemu-system-arm is not installed".into());
    }
    let targets = std::process::Command::new("rustup")
        .args(["target", "list", "--installed"])
        .output();
    match targets {
        Ok(o)
            if String::from_utf8_lossy(&o.stdout)
                .lines()
                .any(|l| l == "thumbv7em-none-eabihf") =>
        {
            None
        }
        _ => Some("the thumbv7em-none-eabihf target is not installed".into()),
    }
}

#[test]
fn firmware_digests_equal_the_host_and_no_panic_is_reachable() {
    if let Some(why) = tool_missing() {
        if std::env::var("EOMAP_REQUIRE_QEMU").is_ok_and(|v| v == "1") {
            panic!("EOMAP_REQUIRE_QEMU=1 but {why}");
        }
        eprintln!("SKIP firmware test: {why}");
        return;
    }
    let out = Command::cargo_bin("eomap")
        .unwrap()
        .args(["firmware", "--scenes", "3"])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(text.contains("all digests equal"), "{text}");
    assert!(
        text.contains("panic-never link (the build without the verifier): holds"),
        "{text}"
    );
    // The baked blob's signature held at boot, and every forgery was refused by name.
    assert!(
        text.contains("refused: tampered-blob BadSignature, foreign-key WrongKey, short-signature SignatureTruncated (every forgery)"),
        "{text}"
    );
    let verify: u64 = text
        .lines()
        .find_map(|l| l.strip_prefix("signature: verified at boot in "))
        .and_then(|l| l.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no verification count: {text}"));
    assert!(verify > 1_000_000, "{verify} instructions for an Ed25519 verification");
    // Three scene rows (scene, raster, eom, equal, ...), each with equal digests.
    let rows: Vec<Vec<&str>> = text
        .lines()
        .map(|l| l.split_whitespace().collect::<Vec<_>>())
        .filter(|f| f.len() == 7 && matches!(f[3], "yes" | "NO"))
        .collect();
    assert_eq!(rows.len(), 3, "{text}");
    assert!(rows.iter().all(|r| r[3] == "yes"), "{text}");
    // The per-layer table: every layer of the spec, then the whole network.
    for layer in eomap::arch::LAYERS.iter() {
        assert!(
            text.lines().any(|l| l.split_whitespace().nth(1) == Some(layer.name)),
            "no row for {}: {text}",
            layer.name
        );
    }
    assert!(text.lines().any(|l| l.trim_start().starts_with("all ")), "{text}");
    // The DSP multiply-accumulate was checked on the device against the portable one.
    assert!(text.contains("multiply-accumulate on the device: equal"), "{text}");
    // The C firmware (through eomap-ffi) gives the host's digests and refuses bad input from C.
    if text.contains("SKIP C firmware") {
        eprintln!(
            "{}",
            text.lines().find(|l| l.contains("SKIP C firmware")).unwrap_or_default()
        );
        return;
    }
    assert!(
        text.contains("C firmware: 3 scenes, digests equal to the host's: yes; panic-never link: holds")
            && text.contains("forgeries refused: all"),
        "{text}"
    );
    for refusal in [
        "null-blob EOMAP_STATUS_NULL_POINTER",
        "short-blob EOMAP_STATUS_TRUNCATED",
        "foreign-blob EOMAP_STATUS_BAD_MAGIC",
        "misaligned-workspace EOMAP_STATUS_MISALIGNED",
        "short-workspace EOMAP_STATUS_BUFFER_TOO_SMALL",
        "tampered-blob EOMAP_STATUS_BAD_SIGNATURE",
        "foreign-key EOMAP_STATUS_WRONG_KEY",
        "short-signature EOMAP_STATUS_SIGNATURE_TRUNCATED",
        "refused-model EOMAP_STATUS_NOT_INITIALIZED",
    ] {
        assert!(text.contains(refusal), "{refusal}: {text}");
    }
    let c_row: Vec<&str> = text
        .lines()
        .find(|l| l.starts_with("C (ffi)"))
        .map(|l| l.split_whitespace().collect())
        .unwrap_or_default();
    let per_mac: f64 = c_row.get(3).and_then(|v| v.parse().ok()).unwrap_or(f64::NAN);
    assert!(per_mac > 1.0 && per_mac < 1.6, "{text}");
}
