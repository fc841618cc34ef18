//! The checked-in C header is what cbindgen makes of the sources now: a change of the ABI
//! that forgot to regenerate it fails here (and so in CI). `TDYN_BLESS=1` rewrites it.

use std::path::Path;

#[test]
fn checked_in_header_matches_the_sources() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"));
    let config = cbindgen::Config::from_file(dir.join("cbindgen.toml")).expect("cbindgen.toml");
    let bindings = cbindgen::Builder::new()
        .with_crate(dir)
        .with_config(config)
        .generate()
        .expect("cbindgen could not read bridge-c/src");
    let mut fresh = Vec::new();
    bindings.write(&mut fresh);
    let fresh = String::from_utf8(fresh).expect("UTF-8 header");
    let path = dir.join("include/tdyn_bridge.h");
    if std::env::var_os("TDYN_BLESS").is_some_and(|v| !v.is_empty()) {
        std::fs::write(&path, &fresh).expect("write include/tdyn_bridge.h");
        return;
    }
    let checked_in = std::fs::read_to_string(&path).unwrap_or_default();
    if checked_in != fresh {
        let line = checked_in
            .lines()
            .zip(fresh.lines())
            .position(|(a, b)| a != b)
            .unwrap_or_else(|| checked_in.lines().count().min(fresh.lines().count()));
        panic!(
            "bridge-c/include/tdyn_bridge.h is stale (first difference at line {}: checked in {:?}, generated {:?}): regenerate it with `TDYN_BLESS=1 cargo test -p tdyn-bridge-c --test header` and commit it",
            line + 1,
            checked_in.lines().nth(line).unwrap_or("<end of file>"),
            fresh.lines().nth(line).unwrap_or("<end of file>")
        );
    }
}
