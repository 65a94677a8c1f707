//! eomap on a Cortex-M7: rasterize baked scenes, run the quantized model, print
//! digests, instruction counts and stack use over semihosting.
//!
//! Output, one line per scene, then a summary:
//! `mac-check 433 depths equal` (the DSP column writer and multiply-accumulate against the portable ones)
//! `layer 0 ticks 12345` (one line per layer, first scene only)
//! `scene 3 raster 1a2b3c4d eom 5e6f7a8b ticks 4321000`
//! `stack-peak 2048`
//! With the `verify` feature (the default), first `refuse tampered-blob BadSignature`
//! (and `foreign-key`, `short-signature`), then `verify ticks N`: the baked blob's
//! signature checked against the baked public key before the blob is parsed.
//! Under `qemu-system-arm -icount shift=0` one instruction is 1 ns; SysTick
//! runs on the 25 MHz core clock, so one tick is 40 instructions.

#![no_std]
#![no_main]

use core::sync::atomic::{AtomicU32, Ordering};
use cortex_m::peripheral::syst::SystClkSource;
use cortex_m_rt::{entry, exception};
use cortex_m_semihosting::{debug, hprintln};
use eomap::arch::LAYER_COUNT;
use eomap::ops::mac::{self, Columns, MAX_DEPTH};
use eomap::scene::wire::Scenes;
use eomap::{Eom, Model, Raster, Scene, Weights, Workspace};

/// The blob, 4-byte aligned: the kernel's multiply-accumulate then loads
/// weight pairs with LDRD (13 instructions per 16 MACs instead of 15).
#[repr(C, align(4))]
struct Aligned<const N: usize>([u8; N]);
static BLOB_BYTES: Aligned<{ include_bytes!(concat!(env!("OUT_DIR"), "/blob.bin")).len() }> =
    Aligned(*include_bytes!(concat!(env!("OUT_DIR"), "/blob.bin")));
static BLOB: &[u8] = &BLOB_BYTES.0;
static SCENES: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/scenes.bin"));

/// Firmware RAM this build must fit: its statics (`.bss`) and its stack.
const RAM_BUDGET: usize = 224 * 1024;
/// Stack the firmware may use (measured by painting, checked at the end):
/// the signature check's at boot or inference's, whichever is deeper.
const STACK_BUDGET: usize = 13_000;
// The budget, proven at compile time for the statics: the kernel's planned
// workspace, the scene, the raster and the map, with room for the stack.
const _: () = assert!(
    size_of::<Workspace>() + size_of::<Scene>() + size_of::<Raster>() + size_of::<Eom>() + STACK_BUDGET <= RAM_BUDGET,
    "over the RAM budget"
);

/// The blob's signature and the one public key this firmware trusts.
#[cfg(feature = "verify")]
mod signed {
    pub static SIGNATURE: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/blob.sig"));
    pub static PUBLIC_KEY: &[u8; eomap_verify::PUBLIC_KEY_BYTES] =
        include_bytes!(concat!(env!("OUT_DIR"), "/signing.pub"));
    /// The blob with one byte changed and its CRC fixed up: it parses, so
    /// only the signature can stop it.
    pub static TAMPERED: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/tampered.bin"));
    /// The blob signed by another key.
    pub static FOREIGN_SIGNATURE: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/foreign.sig"));
}

/// SysTick wraps counted by its exception (the 24-bit counter wraps every 16.7 M ticks).
static WRAPS: AtomicU32 = AtomicU32::new(0);
const RELOAD: u32 = 0x00FF_FFFF;
const PAINT: u32 = 0xA5A5_A5A5;

#[exception]
fn SysTick() {
    WRAPS.fetch_add(1, Ordering::Relaxed);
}

fn ticks(syst: &cortex_m::peripheral::SYST) -> u64 {
    loop {
        let before = WRAPS.load(Ordering::Relaxed);
        let current = syst.cvr.read() & RELOAD;
        if WRAPS.load(Ordering::Relaxed) == before {
            return before as u64 * (RELOAD as u64 + 1) + (RELOAD - current) as u64;
        }
    }
}

extern "C" {
    static mut __ebss: u32;
    static mut _stack_start: u32;
}

/// Paints the free RAM between the end of .bss and the current stack pointer.
fn paint_stack() {
    let sp = cortex_m::register::msp::read() as usize;
    let mut p = core::ptr::addr_of_mut!(__ebss) as usize;
    while p + 64 < sp {
        // SAFETY: between the end of .bss and 64 bytes below the live stack
        // pointer nothing is in use: this RAM is only ever reached by the stack.
        unsafe { core::ptr::write_volatile(p as *mut u32, PAINT) };
        p += 4;
    }
}

/// Bytes of stack ever used: from the top of RAM down to the lowest overwritten paint.
fn stack_peak() -> usize {
    let top = core::ptr::addr_of_mut!(_stack_start) as usize;
    let mut p = core::ptr::addr_of_mut!(__ebss) as usize;
    // SAFETY: reads of RAM inside the region painted above.
    while p < top && unsafe { core::ptr::read_volatile(p as *const u32) } == PAINT {
        p += 4;
    }
    top - p
}

#[entry]
fn main() -> ! {
    paint_stack();
    let mut core = cortex_m::Peripherals::take().unwrap_or_else(|| fail("no peripherals"));
    core.SYST.set_clock_source(SystClkSource::Core);
    core.SYST.set_reload(RELOAD);
    core.SYST.clear_current();
    core.SYST.enable_interrupt();
    core.SYST.enable_counter();

    let workspace: &'static mut Workspace =
        cortex_m::singleton!(: Workspace = Workspace::new()).unwrap_or_else(|| fail("workspace taken"));
    let scene: &'static mut Scene =
        cortex_m::singleton!(: Scene = Scene::new(4.6, 1.9)).unwrap_or_else(|| fail("scene taken"));
    let raster: &'static mut Raster =
        cortex_m::singleton!(: Raster = Raster::new()).unwrap_or_else(|| fail("raster taken"));
    let eom: &'static mut Eom = cortex_m::singleton!(: Eom = Eom::free()).unwrap_or_else(|| fail("eom taken"));

    // `black_box`: the blob is a constant of this build, and the optimizer must not
    // specialize inference to it (a real device may load another blob); measured
    // instruction counts then do not move with what else is baked in.
    #[cfg(feature = "verify")]
    let parsed = verified_weights(&core.SYST);
    #[cfg(not(feature = "verify"))]
    let parsed = Weights::parse(core::hint::black_box(BLOB));
    let model = match parsed {
        Ok(w) => Model::new(w),
        Err(e) => fail_with("blob", e),
    };
    let scenes = match Scenes::parse(SCENES) {
        Ok(s) => s,
        Err(e) => fail_with("scenes", e),
    };
    hprintln!("eomap firmware: {} scenes, blob {} bytes", scenes.len(), BLOB.len());
    if mac::check_columns() != MAX_DEPTH + 4 {
        fail("mac-check: the DSP column writer differs from single puts");
    }
    if mac::check_requantize() == 0 {
        fail("mac-check: the DSP requantization differs from the scalar one");
    }
    if mac::check_pair_loops() != Some(mac::PAIR_LOOP_CASES) {
        fail("mac-check: a channel pairs' loop differs from its tiles one by one");
    }
    let checked = check_mac();
    hprintln!("mac-check {} depths equal", checked);
    run_scenes(
        &model,
        &scenes,
        &core.SYST,
        Buffers {
            workspace,
            scene,
            raster,
            eom,
        },
    );
    let stack = stack_peak();
    hprintln!("stack-peak {}", stack);
    if stack > STACK_BUDGET {
        fail("the stack outgrew its budget");
    }
    debug::exit(debug::EXIT_SUCCESS);
    loop {
        cortex_m::asm::wfi();
    }
}

/// What inference works in: the kernel's workspace, the scene, the raster and the map.
struct Buffers<'a> {
    workspace: &'a mut Workspace,
    scene: &'a mut Scene,
    raster: &'a mut Raster,
    eom: &'a mut Eom,
}

/// Decodes, rasterizes and predicts every baked scene, printing digests and
/// instruction counts. Not inlined into `main`: the frames of inference are
/// then only on the stack while it runs, not beside the signature check's.
#[inline(never)]
fn run_scenes(model: &Model<'_>, scenes: &Scenes<'_>, syst: &cortex_m::peripheral::SYST, buffers: Buffers<'_>) {
    let Buffers {
        workspace,
        scene,
        raster,
        eom,
    } = buffers;
    for i in 0..scenes.len() {
        if let Err(e) = scenes.decode(i, scene) {
            fail_with("scene decode", e);
        }
        let t0 = ticks(syst);
        let drawn = raster.draw(scene);
        let t1 = ticks(syst);
        if let Err(e) = drawn {
            fail_with("rasterize", e);
        }
        // Per-layer ticks, from the end of the previous layer to the end of this one.
        let mut layer_ticks = [0u64; LAYER_COUNT];
        let mut last = t1;
        let observed = model.predict_observed(raster, workspace, eom, |layer, _| {
            let now = ticks(syst);
            if let Some(t) = layer_ticks.get_mut(layer) {
                *t = now - last;
            }
            last = now;
        });
        if let Err(e) = observed {
            fail_with("predict", e);
        }
        let t2 = ticks(syst);
        if i == 0 {
            for (layer, t) in layer_ticks.iter().enumerate() {
                hprintln!("layer {} ticks {}", layer, t);
            }
        }
        hprintln!(
            "scene {} raster {:08x} eom {:08x} raster-ticks {} ticks {}",
            i,
            raster.digest(),
            eom.digest(),
            t1 - t0,
            t2 - t1
        );
    }
}

/// The blob's weights, parsed only after its signature held for the baked
/// public key; first the negative cases must each be refused, with its own error.
// Not inlined: its frame (the signature check's) is gone before inference starts.
#[cfg(feature = "verify")]
#[inline(never)]
fn verified_weights(syst: &cortex_m::peripheral::SYST) -> Result<Weights<'static>, eomap::Error> {
    use eomap_verify::{Error, VerifiedBlob};
    let short = signed::SIGNATURE
        .get(..signed::SIGNATURE.len().saturating_sub(1))
        .unwrap_or(&[]);
    let cases: [(&str, &[u8], &[u8], Error); 3] = [
        (
            "tampered-blob",
            signed::TAMPERED,
            signed::SIGNATURE,
            Error::BadSignature,
        ),
        ("foreign-key", BLOB, signed::FOREIGN_SIGNATURE, Error::WrongKey),
        ("short-signature", BLOB, short, Error::SignatureTruncated),
    ];
    for (what, blob, signature, want) in cases {
        match VerifiedBlob::verify(core::hint::black_box(blob), signature, signed::PUBLIC_KEY) {
            Err(e) if e == want => hprintln!("refuse {} {:?}", what, e),
            Err(e) => {
                hprintln!("refuse {} {:?}", what, e);
                fail("verify: refused with another error than expected")
            }
            Ok(_) => fail("verify: a tampered or foreign blob was accepted"),
        }
    }
    let t0 = ticks(syst);
    let verified = VerifiedBlob::verify(core::hint::black_box(BLOB), signed::SIGNATURE, signed::PUBLIC_KEY);
    let t1 = ticks(syst);
    match verified {
        Ok(v) => {
            hprintln!("verify ticks {}", t1 - t0);
            v.weights()
        }
        Err(e) => {
            hprintln!("error: verify: {}", e);
            fail("the baked blob's signature does not hold")
        }
    }
}

/// The target's multiply-accumulate (SMLAD on this core) against the
/// portable one, at every reduction depth of the spec, on pseudo-random
/// columns and weights over the full int8/int16 range. Returns the depths checked.
// Not inlined: its buffers are gone before inference starts.
#[inline(never)]
fn check_mac() -> usize {
    let mut state = 0x2545_f491u32;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 17;
        state ^= state << 5;
        state
    };
    let (mut w0, mut w1) = ([0u8; 2 * MAX_DEPTH + 1], [0u8; 2 * MAX_DEPTH + 1]);
    // Both channels' rows, 4-aligned (the offset-1 case reads it one byte on).
    let mut rows_buffer = Aligned([0u8; 4 * MAX_DEPTH + 1]);
    let mut columns = Columns::new();
    for depth in 0..=MAX_DEPTH {
        for pixel in 0..2 {
            for k in 0..depth {
                columns.put(pixel, k, (next() % 511) as i16 - 255);
            }
        }
        w0.iter_mut().chain(w1.iter_mut()).for_each(|w| *w = next() as u8);
        // Aligned weights take the LDRD loop, weights one byte off the LDR one.
        for offset in [0, 1] {
            let (a, b) = (w0.get(offset..).unwrap_or(&[]), w1.get(offset..).unwrap_or(&[]));
            let portable = mac::dot_2x2_portable(&columns, depth, a, b);
            if mac::dot_2x2(&columns, depth, a, b) != portable {
                fail("mac-check: the DSP multiply-accumulate differs from the portable one");
            }
            // Both rows adjacent, as in a blob: aligned, the spec's depths take their unrolled tile.
            let rows = rows_buffer.0.get_mut(offset..offset + 4 * depth).unwrap_or(&mut []);
            let weights = a.iter().take(2 * depth).chain(b.iter().take(2 * depth));
            rows.iter_mut().zip(weights).for_each(|(r, &w)| *r = w);
            if mac::dot_2x2_rows(&columns, depth, rows) != portable {
                fail("mac-check: the DSP multiply-accumulate of adjacent rows differs from the portable one");
            }
        }
    }
    // Interior windows read straight from the input, for every shape the device reads so.
    let mut input = AlignedValues([0i16; 1152]);
    for (c, n) in [(8, 64), (8, 32), (16, 32), (16, 16), (32, 16)] {
        if !mac::reads_windows(c, n) {
            fail("mac-check: a spec shape is not read in place");
        }
        input.0.iter_mut().for_each(|v| *v = (next() % 8191) as i16 - 4095);
        rows_buffer.0.iter_mut().for_each(|w| *w = next() as u8);
        let (src, rows) = (
            input.0.get(..(2 * n + 4) * c).unwrap_or(&[]),
            rows_buffer.0.get(..36 * c).unwrap_or(&[]),
        );
        if mac::dot_2x2_window(src, c, n, rows) != mac::dot_2x2_window_portable(src, c, n, rows) {
            fail("mac-check: the DSP multiply-accumulate of an input window differs from the portable one");
        }
    }
    MAX_DEPTH + 1
}

/// Activations, 4-aligned as the arena's are.
#[repr(C, align(4))]
struct AlignedValues<const N: usize>([i16; N]);

fn fail(what: &str) -> ! {
    hprintln!("error: {}", what);
    debug::exit(debug::EXIT_FAILURE);
    loop {
        cortex_m::asm::wfi();
    }
}

fn fail_with(what: &str, e: eomap::Error) -> ! {
    hprintln!("error: {}: {}", what, e);
    debug::exit(debug::EXIT_FAILURE);
    loop {
        cortex_m::asm::wfi();
    }
}

#[cfg(feature = "panic-never")]
#[panic_handler]
fn panic(_: &core::panic::PanicInfo) -> ! {
    extern "C" {
        /// Deliberately undefined: linking fails while any panic is reachable.
        fn eomap_firmware_has_a_reachable_panic() -> !;
    }
    // SAFETY: never linked unless a panic path exists, in which case the link fails.
    unsafe { eomap_firmware_has_a_reachable_panic() }
}

#[cfg(not(feature = "panic-never"))]
#[panic_handler]
fn panic(info: &core::panic::PanicInfo) -> ! {
    hprintln!("panic: {}", info);
    debug::exit(debug::EXIT_FAILURE);
    loop {
        cortex_m::asm::wfi();
    }
}
