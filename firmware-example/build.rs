//! Puts memory.x where the linker finds it and rebuilds when it or the assets change.
use std::{env, fs, path::PathBuf};

fn main() {
    let out = PathBuf::from(env::var_os("OUT_DIR").unwrap());
    fs::copy("memory.x", out.join("memory.x")).unwrap();
    println!("cargo:rustc-link-search={}", out.display());
    println!("cargo:rerun-if-changed=memory.x");
    println!("cargo:rerun-if-changed=assets");
    println!("cargo:rerun-if-changed=assets-mav");
    println!("cargo:rerun-if-changed=../models/default/heads_int8.gchd");
    println!("cargo:rerun-if-changed=../models/mav/heads_int8.gchd");
    // defmt's linker script (its build script puts defmt.x on the search path) only when the
    // `defmt` feature links defmt; the plain-text build must not ask for it.
    if env::var_os("CARGO_FEATURE_DEFMT").is_some() {
        println!("cargo:rustc-link-arg=-Tdefmt.x");
    }
}
