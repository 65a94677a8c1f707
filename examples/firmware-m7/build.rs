//! Bakes the weights blob and the scenes into the binary.
//!
//! `EOMAP_FIRMWARE_DATA` names a directory with `blob.bin` and `scenes.bin`,
//! written by `eomap firmware`; the files are copied to OUT_DIR and included.
//! With the `verify` feature also `blob.sig`, `signing.pub` (the public key
//! the firmware trusts) and the negative cases `tampered.bin` and `foreign.sig`.

use std::path::PathBuf;

fn main() {
    let out = PathBuf::from(std::env::var("OUT_DIR").unwrap());
    std::fs::copy("memory.x", out.join("memory.x")).unwrap();
    println!("cargo:rustc-link-search={}", out.display());
    println!("cargo:rerun-if-changed=memory.x");
    println!("cargo:rerun-if-env-changed=EOMAP_FIRMWARE_DATA");
    let data = std::env::var("EOMAP_FIRMWARE_DATA")
        .expect("set EOMAP_FIRMWARE_DATA to a directory with blob.bin and scenes.bin (the `eomap firmware` command does)");
    let mut names = vec!["blob.bin", "scenes.bin"];
    if std::env::var_os("CARGO_FEATURE_VERIFY").is_some() {
        names.extend(["blob.sig", "signing.pub", "tampered.bin", "foreign.sig"]);
    }
    for name in names {
        let from = PathBuf::from(&data).join(name);
        println!("cargo:rerun-if-changed={}", from.display());
        std::fs::copy(&from, out.join(name)).unwrap_or_else(|e| panic!("cannot copy {}: {e}", from.display()));
    }
}
