//! `eomap firmware`: build the Cortex-M7 firmware with baked scenes, run it
//! under QEMU, run the same scenes through the host build of the kernel, and
//! compare.

use crate::data::sample::ego_scene;
use crate::data::sim::{sample_times, simulate_scene};
use crate::data::world::{read_scenes, WorldScene};
use anyhow::{bail, Context, Result};
use eomap::scene::wire::{self, Scenes};
use eomap::{Eom, Model, Raster, Scene, Weights, Workspace};
use object::{Object, ObjectSection};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::process::Command;

/// QEMU instructions per SysTick tick: `-icount shift=0` is 1 ns per
/// instruction and SysTick counts the 25 MHz core clock.
pub const INSTRUCTIONS_PER_TICK: u64 = 40;

/// What one scene gave on each side.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SceneRun {
    /// CRC-32 of the raster.
    pub raster: u32,
    /// CRC-32 of the EOM.
    pub eom: u32,
    /// SysTick ticks of the rasterizer (device only).
    pub raster_ticks: u64,
    /// SysTick ticks of one inference (device only).
    pub ticks: u64,
}

/// Section sizes and stack use of the firmware.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct Memory {
    /// Code.
    pub text: u64,
    /// Constants, the weights blob and the scenes included.
    pub rodata: u64,
    /// Initialised RAM.
    pub data: u64,
    /// Zeroed RAM (the workspace, raster, EOM, scene).
    pub bss: u64,
    /// Peak stack, measured by painting.
    pub stack_peak: u64,
}

impl Memory {
    /// RAM: initialised and zeroed data and the peak stack.
    pub fn ram(&self) -> u64 {
        self.data + self.bss + self.stack_peak
    }
}

/// What `eomap firmware` measured, as `--json` writes it.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct FirmwareReport {
    /// The blob run, bytes on disk.
    pub blob_bytes: usize,
    /// Multiply-accumulates of one inference over the whole network.
    pub macs: u64,
    /// Scenes baked in and run.
    pub scenes: usize,
    /// Each layer of the first scene's inference.
    pub layers: Vec<LayerCount>,
    /// The Rust firmware.
    pub rust: FirmwareRun,
    /// The C firmware over `eomap-ffi`; `None` when its toolchain is missing.
    pub c: Option<FirmwareRun>,
    /// The kernel's workspace, bytes.
    pub workspace_bytes: usize,
    /// Every digest equal to the host's and every forged blob refused.
    pub all_equal: bool,
}

/// One layer's count on the device.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct LayerCount {
    /// The spec's layer name.
    pub name: String,
    /// QEMU instructions.
    pub instructions: u64,
    /// Multiply-accumulates.
    pub macs: u64,
}

/// One firmware's figures.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct FirmwareRun {
    /// Median QEMU instructions of one inference over the scenes.
    pub median_instructions: u64,
    /// Sections and peak stack.
    pub memory: Memory,
    /// QEMU instructions of the signature check at boot.
    pub verify_instructions: Option<u64>,
}

/// The firmware crate's directory.
pub fn firmware_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/firmware-m7")
}

/// One ego-frame scene of a world scene, from the middle of the ego's drive
/// (else any valid time), that the rasterizer accepts.
fn pick_scene(w: &WorldScene) -> Option<Scene> {
    let times = sample_times(w);
    let candidates: Vec<usize> = if times.is_empty() {
        (20..w.steps()).collect()
    } else {
        times
    };
    candidates
        .iter()
        .skip(candidates.len() / 2)
        .chain(candidates.iter())
        .filter_map(|&t| ego_scene(w, t).map(|(scene, _)| scene))
        .find(|scene| Raster::new().draw(scene).is_ok())
}

/// `n` ego-frame scenes of these world scenes, one per world scene in turn.
pub fn pick_scenes_of(worlds: &[WorldScene], n: usize) -> Result<Vec<Scene>> {
    let worlds = worlds.iter().cycle().take(4 * n.max(1));
    enough(worlds.filter_map(pick_scene).take(n).collect(), n)
}

/// `scenes` if it holds `n`, else the error that says how many were found.
fn enough(scenes: Vec<Scene>, n: usize) -> Result<Vec<Scene>> {
    if scenes.len() < n {
        bail!("found only {} usable scenes of {n}", scenes.len());
    }
    Ok(scenes)
}

/// `n` ego-frame scenes: from world scenes (JSON lines) or a fresh simulation, spread over scenes.
pub fn pick_scenes(worlds: Option<&Path>, n: usize, seed: u64) -> Result<Vec<Scene>> {
    match worlds {
        Some(path) => pick_scenes_of(&read_scenes(path)?, n),
        None => {
            let worlds = (0..10 * n as u64 + 10).map(|i| simulate_scene(seed, i));
            enough(worlds.filter_map(|w| pick_scene(&w)).take(n).collect(), n)
        }
    }
}

/// The same scenes through the host build of the kernel.
pub fn host_run(blob: &[u8], scenes_bin: &[u8]) -> Result<Vec<SceneRun>> {
    let model = Model::new(Weights::parse(blob).map_err(|e| anyhow::anyhow!("blob: {e}"))?);
    let scenes = Scenes::parse(scenes_bin).map_err(|e| anyhow::anyhow!("scenes: {e}"))?;
    let mut ws = Box::new(Workspace::new());
    let mut scene = Box::new(Scene::new(4.6, 1.9));
    let mut raster = Raster::new();
    let mut eom = Eom::free();
    (0..scenes.len())
        .map(|i| {
            scenes
                .decode(i, &mut scene)
                .map_err(|e| anyhow::anyhow!("scene {i}: {e}"))?;
            raster.draw(&scene).map_err(|e| anyhow::anyhow!("scene {i}: {e}"))?;
            model
                .predict(&raster, &mut ws, &mut eom)
                .map_err(|e| anyhow::anyhow!("scene {i}: {e}"))?;
            Ok(SceneRun {
                raster: raster.digest(),
                eom: eom.digest(),
                raster_ticks: 0,
                ticks: 0,
            })
        })
        .collect()
}

/// The two builds of the Rust firmware.
pub struct Built {
    /// With the signature check (the `verify` feature): what runs.
    pub elf: PathBuf,
    /// Without it, linked with the panic handler that cannot link while a
    /// panic is reachable (the proof; its ELF is not run).
    pub proof: PathBuf,
    /// The proof link held.
    pub panic_never: bool,
    /// The linker's words when it did not.
    pub notes: String,
}

/// Builds the firmware twice: the panic-never proof without the verifier
/// (ed25519-dalek indexes tables with digits the optimizer cannot bound, so
/// with it a panic path is always reachable), then the firmware that runs,
/// with it.
pub fn build(data_dir: &Path) -> Result<Built> {
    let dir = firmware_dir();
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../target");
    let run = |features: &[&str], target_dir: &Path| -> Result<std::process::Output> {
        Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()))
            .current_dir(&dir)
            .args(["build", "--release", "--quiet"])
            .args(features)
            .env("EOMAP_FIRMWARE_DATA", data_dir)
            .env("CARGO_TARGET_DIR", target_dir)
            .output()
            .context("cannot run cargo to build the firmware")
    };
    let elf_in = |target_dir: &Path| target_dir.join("thumbv7em-none-eabihf/release/eomap-firmware-m7");
    let (proof_dir, run_dir) = (root.join("firmware-proof"), root.join("firmware"));
    let strict = run(&["--no-default-features", "--features", "panic-never"], &proof_dir)?;
    let (panic_never, notes) = if strict.status.success() {
        (true, String::new())
    } else {
        (false, String::from_utf8_lossy(&strict.stderr).to_string())
    };
    let signed = run(&[], &run_dir)?;
    if !signed.status.success() {
        bail!(
            "the firmware does not build:\n{}",
            String::from_utf8_lossy(&signed.stderr)
        );
    }
    Ok(Built {
        elf: elf_in(&run_dir),
        proof: elf_in(&proof_dir),
        panic_never,
        notes,
    })
}

/// Runs the ELF under QEMU and parses its lines.
pub fn run_qemu(elf: &Path) -> Result<DeviceRun> {
    let out = Command::new("qemu-system-arm")
        .args(["-machine", "mps2-an500", "-cpu", "cortex-m7", "-nographic"])
        .args([
            "-semihosting-config",
            "enable=on,target=native",
            "-icount",
            "shift=0",
            "-kernel",
        ])
        .arg(elf)
        .output()
        .context("cannot run qemu-system-arm (install it: apt-get install -y qemu-system-arm)")?;
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    if !out.status.success() {
        bail!(
            "the firmware failed under QEMU:\n{text}{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let mut runs = Vec::new();
    let mut stack = 0;
    let mut layers = vec![0u64; eomap::arch::LAYER_COUNT];
    let mut mac_checked = 0;
    let mut verify_ticks = None;
    for line in text.lines() {
        let f: Vec<&str> = line.split_whitespace().collect();
        match f.as_slice() {
            ["scene", _, "raster", r, "eom", e, "raster-ticks", rt, "ticks", t] => runs.push(SceneRun {
                raster: u32::from_str_radix(r, 16)?,
                eom: u32::from_str_radix(e, 16)?,
                raster_ticks: rt.parse()?,
                ticks: t.parse()?,
            }),
            ["stack-peak", s] => stack = s.parse()?,
            ["layer", l, "ticks", t] => {
                if let Some(slot) = layers.get_mut(l.parse::<usize>()?) {
                    *slot = t.parse()?;
                }
            }
            ["mac-check", n, "depths", "equal"] => mac_checked = n.parse()?,
            ["verify", "ticks", t] => verify_ticks = Some(t.parse()?),
            _ => {}
        }
    }
    let refusals = text
        .lines()
        .filter_map(|l| match l.split_whitespace().collect::<Vec<_>>().as_slice() {
            ["refuse", what, status] => Some((what.to_string(), status.to_string())),
            _ => None,
        })
        .collect();
    Ok(DeviceRun {
        refusals,
        scenes: runs,
        stack_peak: stack,
        layer_ticks: layers,
        mac_checked,
        verify_ticks,
        log: text,
    })
}

/// What the firmware printed under QEMU.
#[derive(Clone, Debug)]
pub struct DeviceRun {
    /// One entry per scene.
    pub scenes: Vec<SceneRun>,
    /// Peak stack in bytes.
    pub stack_peak: u64,
    /// SysTick ticks of each layer of the first scene's inference.
    pub layer_ticks: Vec<u64>,
    /// Reduction depths at which the device's multiply-accumulate equalled the portable one
    /// (0: not reported; the C firmware has no access to the kernel's internals).
    pub mac_checked: usize,
    /// Bad inputs the firmware passed and the status each got (`refuse` lines).
    pub refusals: Vec<(String, String)>,
    /// SysTick ticks of the blob's signature check at start-up.
    pub verify_ticks: Option<u64>,
    /// The whole output.
    pub log: String,
}

impl DeviceRun {
    /// QEMU instructions of each scene's inference.
    fn inference_instructions(&self) -> Vec<u64> {
        self.scenes.iter().map(|d| d.ticks * INSTRUCTIONS_PER_TICK).collect()
    }

    /// The median of [`inference_instructions`](Self::inference_instructions) (0 if no scene ran).
    fn median_instructions(&self) -> u64 {
        let mut sorted = self.inference_instructions();
        sorted.sort_unstable();
        sorted.get(sorted.len() / 2).copied().unwrap_or(0)
    }
}

impl FirmwareRun {
    /// The figures of `run`, a firmware whose sections and stack are `memory`.
    fn of(run: &DeviceRun, memory: Memory) -> Self {
        Self {
            median_instructions: run.median_instructions(),
            verify_instructions: run.verify_ticks.map(|t| t * INSTRUCTIONS_PER_TICK),
            memory,
        }
    }
}

/// The per-layer table of the first scene: instructions, MACs, instructions per MAC.
fn print_layers(layer_ticks: &[u64], head: eomap::arch::HeadKind) -> Vec<LayerCount> {
    let mut counts = Vec::new();
    println!(
        "{:>3} {:<8} {:>12} {:>10} {:>10}",
        "#", "layer", "instr", "MACs", "instr/MAC"
    );
    let mut total = 0;
    for (i, &t) in layer_ticks.iter().enumerate().take(eomap::arch::LAYER_COUNT) {
        let layer = eomap::arch::layer_with_head(i, head);
        let instr = t * INSTRUCTIONS_PER_TICK;
        total += instr;
        let macs = layer.macs();
        let per = if macs > 0 {
            format!("{:.2}", instr as f64 / macs as f64)
        } else {
            "-".into()
        };
        println!("{i:>3} {:<8} {instr:>12} {macs:>10} {per:>10}", layer.name);
        counts.push(LayerCount {
            name: layer.name.to_string(),
            instructions: instr,
            macs: macs as u64,
        });
    }
    println!(
        "    {:<8} {total:>12} {:>10} {:>10.2}",
        "all",
        eomap::arch::macs_with(head),
        total as f64 / eomap::arch::macs_with(head) as f64
    );
    counts
}

/// Section sizes of the ELF.
pub fn sections(elf: &Path) -> Result<Memory> {
    let bytes = std::fs::read(elf).with_context(|| format!("cannot read {}", elf.display()))?;
    let file = object::File::parse(&*bytes)?;
    let size = |name: &str| file.section_by_name(name).map_or(0, |s| s.size());
    Ok(Memory {
        text: size(".text"),
        rodata: size(".rodata"),
        data: size(".data"),
        bss: size(".bss"),
        stack_peak: 0,
    })
}

/// What the firmware's signature check gets: the blob's signature, the
/// public key it trusts, and the cases it must refuse (a copy of the blob
/// with one byte changed and its CRC fixed, so that it parses; the blob
/// signed by a key made for this run and dropped after it).
pub struct SignedInputs {
    /// The signature file of the blob.
    pub signature: Vec<u8>,
    /// The public key the firmware bakes in.
    pub public_key: [u8; 32],
    /// The tampered blob.
    pub tampered: Vec<u8>,
    /// Another key's signature of the blob.
    pub foreign: Vec<u8>,
}

impl SignedInputs {
    /// Reads the signature and the key, checks them on the host as the
    /// device will, and makes the negative cases.
    pub fn new(blob: &[u8], signature: &Path, public_key: &Path) -> Result<Self> {
        let sig = crate::signing::read_signature(signature).with_context(|| {
            format!(
                "the blob needs a signature (`eomap sign --blob B --key K` writes B.sig): {}",
                signature.display()
            )
        })?;
        let key = crate::signing::read_public_key(public_key)?;
        eomap_verify::VerifiedBlob::verify(blob, &sig, &key).map_err(|e| {
            anyhow::anyhow!(
                "{} does not hold for the blob under {}: {e}",
                signature.display(),
                public_key.display()
            )
        })?;
        let mut tampered = blob.to_vec();
        let at = tampered.len() / 2;
        tampered[at] ^= 0x01;
        let body = tampered.len() - 4;
        let crc = eomap::crc::crc32(tampered[..body].iter().copied());
        tampered[body..].copy_from_slice(&crc.to_le_bytes());
        Weights::parse(&tampered).map_err(|e| anyhow::anyhow!("the tampered copy should still parse: {e}"))?;
        let mut other = [0u8; 32];
        getrandom::fill(&mut other).map_err(|e| anyhow::anyhow!("no randomness from the system: {e}"))?;
        let foreign = eomap_verify::sign(blob, &other).to_bytes().to_vec();
        Ok(Self {
            signature: sig,
            public_key: key,
            tampered,
            foreign,
        })
    }

    /// Writes the four files the firmware's build script bakes in.
    pub fn write(&self, dir: &Path) -> Result<()> {
        std::fs::write(dir.join("blob.sig"), &self.signature)?;
        std::fs::write(dir.join("signing.pub"), self.public_key)?;
        std::fs::write(dir.join("tampered.bin"), &self.tampered)?;
        std::fs::write(dir.join("foreign.sig"), &self.foreign)?;
        Ok(())
    }
}

/// The refusals a signed firmware must print, by case and error (the Rust
/// firmware's `Debug` names or the C API's status names).
const SIGNATURE_REFUSALS: [(&str, &str); 3] = [
    ("tampered-blob", "BadSignature"),
    ("foreign-key", "WrongKey"),
    ("short-signature", "SignatureTruncated"),
];

/// Whether a device refused every negative case with its own error.
fn refused_every_forgery(refusals: &[(String, String)]) -> bool {
    let plain = |s: &str| s.trim_start_matches("EOMAP_STATUS_").replace('_', "").to_lowercase();
    SIGNATURE_REFUSALS
        .iter()
        .all(|(what, want)| refusals.iter().any(|(w, got)| w == what && plain(got) == plain(want)))
}

/// Bytes of code and constants the signature check adds: the signed build's
/// flash over the proof build's (which has no verifier), without the baked
/// negative cases (they are tests, not part of the check).
fn verifier_flash(signed: &Memory, plain: &Memory, inputs: &SignedInputs) -> i64 {
    let flash = |m: &Memory| (m.text + m.rodata + m.data) as i64;
    flash(signed) - flash(plain) - (inputs.tampered.len() + inputs.foreign.len()) as i64
}

/// The whole `eomap firmware` run: what it measured, and whether every
/// digest matched and every forged blob was refused.
pub fn firmware(
    worlds: Option<&Path>,
    n: usize,
    blob_path: Option<&Path>,
    seed: u64,
    signature: Option<&Path>,
    public_key: Option<&Path>,
) -> Result<FirmwareReport> {
    let (blob, blob_name) = match blob_path {
        Some(p) => (crate::eval::methods::read_blob(p)?, p.display().to_string()),
        None => crate::eval::methods::default_blob()?,
    };
    let sig_path = match (signature, blob_path) {
        (Some(s), _) => s.to_path_buf(),
        (None, Some(b)) => crate::signing::signature_path(b),
        (None, None) => crate::signing::signature_path(&crate::eval::methods::weights_dir().join("eomap-int8.bin")),
    };
    let pub_path = public_key.map_or_else(|| crate::signing::test_key_paths().1, Path::to_path_buf);
    let signed = SignedInputs::new(&blob, &sig_path, &pub_path)?;
    let head = Weights::parse(&blob)
        .map_err(|e| anyhow::anyhow!("{blob_name}: {e}"))?
        .head();
    let all_macs = eomap::arch::macs_with(head);
    let scenes = pick_scenes(worlds, n, seed)?;
    let scenes_bin = wire::encode(&scenes);
    let data = tempfile::tempdir()?;
    std::fs::write(data.path().join("blob.bin"), &blob)?;
    std::fs::write(data.path().join("scenes.bin"), &scenes_bin)?;
    signed.write(data.path())?;
    println!(
        "building the firmware with {n} scenes and {blob_name}, signed ({}), trusting {} ...",
        sig_path.display(),
        pub_path.display()
    );
    let Built {
        elf,
        proof,
        panic_never,
        notes,
    } = build(data.path())?;
    let run = run_qemu(&elf)?;
    if run.mac_checked == 0 {
        bail!(
            "the firmware did not report its multiply-accumulate check:\n{}",
            run.log
        );
    }
    let (device, stack, log) = (&run.scenes, run.stack_peak, &run.log);
    let host = host_run(&blob, &scenes_bin)?;
    if device.len() != host.len() {
        bail!(
            "the firmware reported {} scenes of {}:\n{log}",
            device.len(),
            host.len()
        );
    }
    let macs = all_macs as f64;
    let layers = print_layers(&run.layer_ticks, head);
    println!(
        "multiply-accumulate on the device: equal to the portable path at all {} reduction depths",
        run.mac_checked
    );
    println!(
        "{:>5} {:>10} {:>10} {:>6} {:>14} {:>10} {:>12}",
        "scene", "raster", "eom", "equal", "instr/infer", "instr/MAC", "raster instr"
    );
    let mut all_equal = true;
    for (i, (d, h)) in device.iter().zip(&host).enumerate() {
        let equal = d.raster == h.raster && d.eom == h.eom;
        all_equal &= equal;
        let instr = d.ticks * INSTRUCTIONS_PER_TICK;
        println!(
            "{:>5} {:>10} {:>10} {:>6} {:>14} {:>10.2} {:>12}",
            i,
            format!("{:08x}", d.raster),
            format!("{:08x}", d.eom),
            if equal { "yes" } else { "NO" },
            instr,
            instr as f64 / macs,
            d.raster_ticks * INSTRUCTIONS_PER_TICK
        );
    }
    let instr = run.inference_instructions();
    let (lo, hi) = (
        instr.iter().min().copied().unwrap_or(0),
        instr.iter().max().copied().unwrap_or(0),
    );
    let median = run.median_instructions();
    println!(
        "inference: median {median} instructions ({:.2} per MAC over {} MACs), spread {:.3}% (min {lo}, max {hi})",
        median as f64 / macs,
        all_macs,
        100.0 * (hi - lo) as f64 / lo.max(1) as f64
    );
    let mut mem = sections(&elf)?;
    mem.stack_peak = stack;
    let ram = mem.ram();
    let rust_refused = refused_every_forgery(&run.refusals);
    let flash = if panic_never {
        verifier_flash(&mem, &sections(&proof)?, &signed).to_string()
    } else {
        "?".into()
    };
    println!(
        "signature: verified at boot in {} instructions (once per boot), {flash} B of flash; refused: {} ({})",
        run.verify_ticks
            .map_or("?".into(), |t| (t * INSTRUCTIONS_PER_TICK).to_string()),
        run.refusals
            .iter()
            .map(|(what, status)| format!("{what} {status}"))
            .collect::<Vec<_>>()
            .join(", "),
        if rust_refused {
            "every forgery"
        } else {
            "NOT every forgery"
        }
    );
    println!(
        "memory: .text {} B, .rodata {} B (blob {} B, scenes {} B), .data {} B, .bss {} B, peak stack {} B; RAM {} B ({:.1} KiB)",
        mem.text,
        mem.rodata,
        blob.len(),
        scenes_bin.len(),
        mem.data,
        mem.bss,
        mem.stack_peak,
        ram,
        ram as f64 / 1024.0
    );
    println!(
        "kernel workspace {} B; panic-never link (the build without the verifier): {}",
        eomap::model::WORKSPACE_BYTES,
        if panic_never {
            "holds (no panic is reachable)"
        } else {
            "fails: a panic path is reachable"
        }
    );
    if !panic_never {
        let first: Vec<&str> = notes.lines().filter(|l| l.contains("referenced by")).take(20).collect();
        println!("{}", first.join("\n"));
    }
    let (c_equal, c_run) = match c_toolchain_missing() {
        Some(why) => {
            println!("SKIP C firmware: {why}");
            if std::env::var("EOMAP_REQUIRE_QEMU").is_ok_and(|v| v == "1") {
                bail!("EOMAP_REQUIRE_QEMU=1 but {why}");
            }
            (true, None)
        }
        None => c_firmware(
            data.path(),
            &blob,
            &scenes_bin,
            &signed,
            &host,
            (median, all_macs),
            &mem,
        )
        .map(|(equal, run)| (equal, Some(run)))?,
    };
    let all_equal = all_equal && c_equal && rust_refused;
    println!(
        "{}",
        if all_equal {
            "all digests equal, every forged blob refused"
        } else {
            "DIGEST MISMATCH or a forged blob accepted"
        }
    );
    Ok(FirmwareReport {
        blob_bytes: blob.len(),
        macs: all_macs as u64,
        scenes: device.len(),
        layers,
        rust: FirmwareRun::of(&run, mem),
        c: c_run,
        workspace_bytes: eomap::model::WORKSPACE_BYTES,
        all_equal,
    })
}

/// Why the C firmware cannot be built here, if it cannot.
fn c_toolchain_missing() -> Option<String> {
    match Command::new("arm-none-eabi-gcc").arg("--version").output() {
        Ok(o) if o.status.success() => None,
        _ => Some(
            "arm-none-eabi-gcc is not installed (apt-get install -y gcc-arm-none-eabi libnewlib-arm-none-eabi)".into(),
        ),
    }
}

/// The C firmware's folder.
pub fn c_firmware_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/firmware-c-m7")
}

/// Bytes as a C array definition, 4-byte aligned (the blob's weights are then read with `LDRD`).
fn c_array(name: &str, bytes: &[u8]) -> String {
    let mut out = format!("const uint8_t {name}[] __attribute__((aligned(4))) = {{\n");
    for chunk in bytes.chunks(24) {
        out.push_str(&chunk.iter().map(|b| format!("{b}")).collect::<Vec<_>>().join(","));
        out.push_str(",\n");
    }
    out.push_str(&format!("}};\nconst size_t {name}_len = sizeof {name};\n"));
    out
}

/// Builds `examples/firmware-c-m7` against the `eomap-ffi` staticlib (built for
/// the Cortex-M7 as the Rust firmware is: fat LTO, one codegen unit) with
/// `arm-none-eabi-gcc`, the blob and scenes baked in as C arrays. Returns the ELF.
/// With `signed`, the library has its `verify` feature and the firmware
/// checks the blob's signature (`-DEOMAP_VERIFY`); without, the link is the
/// panic-never proof of `eomap-ffi`.
pub fn build_c(data_dir: &Path, blob: &[u8], scenes_bin: &[u8], signed: Option<&SignedInputs>) -> Result<PathBuf> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let target_dir = root.join(if signed.is_some() {
        "target/firmware-c-signed"
    } else {
        "target/firmware-c"
    });
    let features: &[&str] = if signed.is_some() {
        &["--features", "verify"]
    } else {
        &[]
    };
    let lib = Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()))
        .current_dir(&root)
        .args([
            "build",
            "--release",
            "--quiet",
            "-p",
            "eomap-ffi",
            "--target",
            "thumbv7em-none-eabihf",
        ])
        .args(features)
        .env("CARGO_TARGET_DIR", &target_dir)
        .env("RUSTFLAGS", "-C target-cpu=cortex-m7")
        .env("CARGO_PROFILE_RELEASE_LTO", "fat")
        .env("CARGO_PROFILE_RELEASE_CODEGEN_UNITS", "1")
        .env("CARGO_PROFILE_RELEASE_OPT_LEVEL", "3")
        .output()
        .context("cannot run cargo to build eomap-ffi")?;
    if !lib.status.success() {
        bail!(
            "eomap-ffi does not build for the Cortex-M7:\n{}",
            String::from_utf8_lossy(&lib.stderr)
        );
    }
    let data_c = data_dir.join(if signed.is_some() { "data-signed.c" } else { "data.c" });
    let mut arrays = format!("{}{}", c_array("eomap_blob", blob), c_array("eomap_scenes", scenes_bin));
    if let Some(s) = signed {
        arrays.push_str(&c_array("eomap_sig", &s.signature));
        arrays.push_str(&c_array("eomap_public_key", &s.public_key));
        arrays.push_str(&c_array("eomap_tampered", &s.tampered));
        arrays.push_str(&c_array("eomap_foreign_sig", &s.foreign));
    }
    std::fs::write(&data_c, format!("#include <stddef.h>\n#include <stdint.h>\n{arrays}"))?;
    let dir = c_firmware_dir();
    let elf = data_dir.join(if signed.is_some() {
        "firmware-c-m7-signed.elf"
    } else {
        "firmware-c-m7.elf"
    });
    let gcc = Command::new("arm-none-eabi-gcc")
        .args(["-mcpu=cortex-m7", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv5-sp-d16"])
        .args(["-O2", "-g", "-std=c11", "-Wall", "-Wextra", "-Werror", "-ffreestanding"])
        .args(["-ffunction-sections", "-fdata-sections", "-nostartfiles"])
        .args(if signed.is_some() { &["-DEOMAP_VERIFY"][..] } else { &[] })
        .arg("-I")
        .arg(root.join("include"))
        .arg("-T")
        .arg(dir.join("link.ld"))
        .arg(dir.join("startup.c"))
        .arg(dir.join("main.c"))
        .arg(&data_c)
        .arg(target_dir.join("thumbv7em-none-eabihf/release/libeomap_ffi.a"))
        .args(["-Wl,--gc-sections", "-Wl,-z,noexecstack", "-lc", "-lgcc", "-o"])
        .arg(&elf)
        .output()
        .context("cannot run arm-none-eabi-gcc")?;
    if !gcc.status.success() {
        let err = String::from_utf8_lossy(&gcc.stderr);
        if err.contains("eomap_ffi_has_a_reachable_panic") {
            bail!("the C firmware does not link: a panic path of eomap-ffi is reachable:\n{err}");
        }
        bail!("the C firmware does not build:\n{err}");
    }
    Ok(elf)
}

/// Builds and runs the C firmware on the same blob and scenes, compares its
/// digests with the host's, and prints its figures beside the Rust
/// firmware's (`rust_median` instructions per inference over the blob's
/// `all_macs`, `rust_mem`).
fn c_firmware(
    data_dir: &Path,
    blob: &[u8],
    scenes_bin: &[u8],
    signed: &SignedInputs,
    host: &[SceneRun],
    (rust_median, all_macs): (u64, usize),
    rust_mem: &Memory,
) -> Result<(bool, FirmwareRun)> {
    println!("building the C firmware (examples/firmware-c-m7, eomap-ffi, arm-none-eabi-gcc) ...");
    // The link without the verifier is the proof; the signed one is what runs.
    let proof = build_c(data_dir, blob, scenes_bin, None)?;
    let elf = build_c(data_dir, blob, scenes_bin, Some(signed))?;
    let run = run_qemu(&elf)?;
    let device = &run.scenes;
    if device.len() != host.len() {
        bail!(
            "the C firmware reported {} scenes of {}:\n{}",
            device.len(),
            host.len(),
            run.log
        );
    }
    let equal = device
        .iter()
        .zip(host)
        .all(|(d, h)| d.raster == h.raster && d.eom == h.eom);
    let median = run.median_instructions();
    let mut mem = sections(&elf)?;
    mem.stack_peak = run.stack_peak;
    let refused = refused_every_forgery(&run.refusals);
    println!(
        "C firmware: signature verified at boot in {} instructions, {} B of flash; forgeries refused: {}",
        run.verify_ticks
            .map_or("?".into(), |t| (t * INSTRUCTIONS_PER_TICK).to_string()),
        verifier_flash(&mem, &sections(&proof)?, signed),
        if refused { "all" } else { "NOT all" }
    );
    println!(
        "C firmware: {} scenes, digests equal to the host's: {}; panic-never link: holds; bad input refused: {}",
        device.len(),
        if equal { "yes" } else { "NO" },
        run.refusals
            .iter()
            .map(|(what, status)| format!("{what} {status}"))
            .collect::<Vec<_>>()
            .join(", ")
    );
    println!(
        "{:<11} {:>12} {:>10} {:>9} {:>9} {:>9} {:>8} {:>9}",
        "firmware", "instr/infer", "instr/MAC", ".text", ".rodata", ".bss", "stack", "RAM"
    );
    for (name, m, mem) in [("Rust", rust_median, rust_mem), ("C (ffi)", median, &mem)] {
        println!(
            "{name:<11} {m:>12} {:>10.2} {:>9} {:>9} {:>9} {:>8} {:>9}",
            m as f64 / all_macs as f64,
            mem.text,
            mem.rodata,
            mem.bss,
            mem.stack_peak,
            mem.ram()
        );
    }
    Ok((equal && refused, FirmwareRun::of(&run, mem)))
}
