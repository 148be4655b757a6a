//! The firmware example embeds assets computed on the host (`firmware-example/assets/`). They
//! must be exactly what the current gravcal-nostd code computes, or the firmware's bit-exact
//! check would be checking against stale numbers. Regenerate with
//! `cargo run -p gravcal-host --bin gravcal-firmware-assets -- firmware-example/assets`.
use gravcal_host::firmware_assets::generate;
use std::path::PathBuf;

fn asset(name: &str) -> Vec<u8> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../firmware-example/assets")
        .join(name);
    std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

#[test]
fn firmware_assets_are_current() {
    let a = generate().expect("asset generation");
    let regen = "regenerate: cargo run -p gravcal-host --bin gravcal-firmware-assets -- firmware-example/assets";
    assert!(
        a.heads_int8 == asset("heads_int8.bin"),
        "heads_int8.bin is stale; {regen}"
    );
    assert!(
        a.heads_f32 == asset("heads_f32.bin"),
        "heads_f32.bin is stale; {regen}"
    );
    assert!(
        a.frames == asset("frames.bin"),
        "frames.bin is stale; {regen}"
    );
    assert_eq!(
        a.expected_output.as_bytes(),
        asset("expected-output.txt"),
        "expected-output.txt is stale; {regen}"
    );
}

#[test]
fn firmware_assets_are_deterministic() {
    let (a, b) = (generate().unwrap(), generate().unwrap());
    assert!(a.heads_int8 == b.heads_int8 && a.frames == b.frames);
}
