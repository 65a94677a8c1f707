//! # eomap-tools: the host side of eomap
//!
//! Everything that makes, checks and explains the data and the models of the
//! [`eomap`] kernel, with the kernel's own geometry, rasterizer and
//! inference (never a copy):
//!
//! The modules in layers, bottom to top (`host-tools/tests/layers.rs` holds
//! every `use` to them; `ARCHITECTURE.md` draws them):
//!
//! | module | what |
//! | --- | --- |
//! | [`io`] | outputs checked before the work and written whole, data sets streamed |
//! | [`signing`] | signed weight blobs: key pairs, signatures and their check, with the device's verifier |
//! | [`render`] | PNG pictures of samples and predictions |
//! | [`data::world`], [`data::import`], [`data::sim`] | scenes in world coordinates; recorded traffic (WOMD, ScenarioNet, Argoverse 2, CommonRoad) to them; the traffic simulator with unseen vehicles |
//! | [`data::sample`], [`data::shard`], [`data::dataset`] | world scene → ego-frame raster, ground-truth EOM, unseen mask; the shards; the streaming writer |
//! | [`flags`] | the value parsers the command-line flags share |
//! | [`eval`] | MR, aggressiveness, UR, MSE exactly as `DESIGN.md`; the physics baselines and the lane-inflow rule `ci`; the int8 runner; cell-level agreement; the frontier |
//! | [`float`] | the float U-Net in candle, built from the kernel's spec; training (the losses, Adam, checkpoints); the margin; ONNX export |
//! | [`quantize`] | post-training int8 quantization to the kernel's blob |
//! | [`firmware`] | build, run and compare the Cortex-M7 firmware under QEMU, Rust and C |
//! | [`cli`] | the `eomap` subcommands, one `Args` and `run` each |

pub mod cli;
pub mod data;
pub mod eval;
pub mod firmware;
pub mod flags;
pub mod float;
pub mod io;
pub mod quantize;
pub mod render;
pub mod report;
pub mod signing;

/// Where a file of the project's shared data (`../shared/data/RELATIVE`) may
/// be, in order: under `EOMAP_SHARED_DATA`; beside this checkout; and, for a
/// clone of a local repository (a clean clone in a temporary folder), beside
/// the repository it was cloned from. The first that exists is the one.
pub fn shared_data_candidates(relative: &str) -> Vec<std::path::PathBuf> {
    use std::path::{Path, PathBuf};
    let workspace = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut dirs: Vec<PathBuf> = std::env::var_os("EOMAP_SHARED_DATA")
        .map(PathBuf::from)
        .into_iter()
        .collect();
    dirs.push(workspace.join("../shared/data"));
    let origin = std::process::Command::new("git")
        .args(["remote", "get-url", "origin"])
        .current_dir(&workspace)
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| PathBuf::from(String::from_utf8_lossy(&o.stdout).trim()));
    if let Some(origin) = origin.filter(|p| p.is_dir()) {
        dirs.push(origin.join("../shared/data"));
    }
    dirs.into_iter().map(|d| d.join(relative)).collect()
}

/// A progress bar in the project's style, hidden when not on a terminal.
pub fn progress(len: u64, what: &str) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(len);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{msg:>10} [{bar:40}] {pos}/{len} {per_sec} eta {eta}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    bar.set_message(what.to_string());
    bar
}

/// Keeps freed memory in the process. candle allocates a fresh buffer for
/// every tensor, and glibc returns the large ones to the kernel on free, so a
/// training step spent a fifth of its time in page faults and zeroing.
/// Measured over 40 steps of batch 16: 44.8 → 36 ms per sample per step.
pub fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only changes allocator thresholds; it is called before
    // any other thread exists (callers: first thing in `main`).
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30);
    }
}
