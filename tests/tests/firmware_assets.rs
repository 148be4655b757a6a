//! The firmware example embeds assets computed on the host (`firmware-example/assets/`) and the
//! shipped model's int8 heads (`models/default/heads_int8.gchd`). The assets must be exactly
//! what the current gravcal-nostd code computes from the committed rendered features and those
//! heads, or the firmware's bit-exact check would be checking against stale numbers.
//! Regenerate with
//! `cargo run --release -p gravcal-host --bin gravcal-firmware-assets -- firmware-example/assets`.
use gravcal_host::firmware_assets::{RenderedFeatures, generate};
use std::path::PathBuf;

fn repo_file(rel: &str) -> Vec<u8> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join(rel);
    std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

fn asset(name: &str) -> Vec<u8> {
    repo_file(&format!("firmware-example/assets/{name}"))
}

fn inputs() -> (RenderedFeatures, Vec<u8>) {
    let rendered = RenderedFeatures::parse(&asset("rendered-features.bin")).expect("parse");
    (rendered, repo_file("models/default/heads_int8.gchd"))
}

#[test]
fn firmware_assets_are_current() {
    let (rendered, blob) = inputs();
    let a = generate(&rendered, &blob).expect("asset generation");
    let regen = "regenerate: cargo run --release -p gravcal-host --bin gravcal-firmware-assets -- firmware-example/assets";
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
    let (rendered, blob) = inputs();
    let (a, b) = (
        generate(&rendered, &blob).unwrap(),
        generate(&rendered, &blob).unwrap(),
    );
    assert!(a.frames == b.frames && a.expected_output == b.expected_output);
}

/// The frames are real: features of a ReLU6 backbone (in [0, 6], mostly sparse, different
/// from frame to frame) and a true gravity that moves with the simulated hand.
#[test]
fn rendered_features_look_like_backbone_features() {
    let (rendered, _) = inputs();
    assert_eq!(rendered.frames.len(), 12);
    for f in &rendered.frames {
        assert_eq!(f.features.len(), 1280);
        assert!(f.features.iter().all(|v| (0.0..=6.0).contains(v)));
        let active = f.features.iter().filter(|v| **v > 0.05).count();
        assert!((100..1280).contains(&active), "{active} active features");
    }
    let (a, b) = (&rendered.frames[0], &rendered.frames[11]);
    let d: f32 = a
        .features
        .iter()
        .zip(&b.features)
        .map(|(x, y)| (x - y).abs())
        .sum();
    assert!(d > 1.0, "first and last frames have the same features");
}

/// Broken rendered-features files are refused with a message, not a panic.
#[test]
fn broken_rendered_features_are_refused() {
    let good = asset("rendered-features.bin");
    let mut cases: Vec<(&str, Vec<u8>)> = vec![
        ("empty", vec![]),
        ("truncated", good[..good.len() - 3].to_vec()),
        ("magic", [b"XXXX", &good[4..]].concat()),
    ];
    let mut v = good.clone();
    v[4] = 9;
    cases.push(("version", v));
    let mut nan = good.clone();
    nan[16 + 16..16 + 20].copy_from_slice(&f32::NAN.to_le_bytes());
    cases.push(("NaN feature", nan));
    for (what, bytes) in cases {
        let e = RenderedFeatures::parse(&bytes).expect_err(what);
        assert!(
            e.to_string().starts_with("rendered features: "),
            "{what}: {e}"
        );
    }
    // A file for another stream (one frame short) is refused by generate.
    let mut r = RenderedFeatures::parse(&good).unwrap();
    r.frames.pop();
    let e = generate(&r, &repo_file("models/default/heads_int8.gchd")).err();
    assert!(e.is_some_and(|e| e.to_string().contains("expected 12 frames")));
}
