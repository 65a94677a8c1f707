//! `include/eomap.h` is what cbindgen makes of `src/lib.rs`: this test
//! regenerates it and fails if the committed header is stale
//! (`EOMAP_BLESS=1 cargo test -p eomap-ffi --test header` rewrites it).

#[test]
fn the_committed_header_is_current() {
    let crate_dir = env!("CARGO_MANIFEST_DIR");
    let config = cbindgen::Config::from_file(format!("{crate_dir}/cbindgen.toml")).expect("cbindgen.toml");
    let mut generated = Vec::new();
    cbindgen::Builder::new()
        .with_crate(crate_dir)
        .with_config(config)
        .generate()
        .expect("cbindgen reads src/lib.rs")
        .write(&mut generated);
    let path = format!("{crate_dir}/../include/eomap.h");
    if std::env::var_os("EOMAP_BLESS").is_some() {
        std::fs::write(&path, &generated).unwrap();
        return;
    }
    let committed = std::fs::read(&path).unwrap_or_default();
    assert!(
        committed == generated,
        "include/eomap.h is stale: run `EOMAP_BLESS=1 cargo test -p eomap-ffi --test header` and commit it"
    );
}
