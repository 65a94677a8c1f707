//! Tells the kernel whether the target has the Arm DSP extension (SMLAD,
//! SXTB16): `thumbv7em` (Cortex-M4, M7) always has it. Stable Rust does not
//! expose `target_feature = "dsp"` to `cfg`, hence the target name.

fn main() {
    println!("cargo::rustc-check-cfg=cfg(eomap_dsp)");
    println!("cargo::rerun-if-env-changed=TARGET");
    let target = std::env::var("TARGET").unwrap_or_default();
    if target.starts_with("thumbv7em") {
        println!("cargo::rustc-cfg=eomap_dsp");
    }
}
