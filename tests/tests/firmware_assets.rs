//! The firmware example embeds assets computed on the host and a shipped model's int8 heads:
//! `firmware-example/assets/` with `models/default/heads_int8.gchd` (the phone stream, the
//! default build) and `firmware-example/assets-mav/` with `models/mav/heads_int8.gchd` (the
//! multirotor stream, `--features mav`). The assets must be exactly what the current
//! gravcal-nostd code computes from the committed rendered features and those heads, or the
//! firmware's bit-exact check would be checking against stale numbers. Regenerate with
//! `cargo run --release -p gravcal-host --bin gravcal-firmware-assets -- [--platform mav]
//! firmware-example/assets[-mav]`.
use gravcal_host::firmware_assets::{Platform, RenderedFeatures, generate};
use std::path::PathBuf;

fn repo_file(rel: &str) -> Vec<u8> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join(rel);
    std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

fn asset(p: Platform, name: &str) -> Vec<u8> {
    repo_file(&format!("{}/{name}", p.asset_dir()))
}

fn blob_rel(p: Platform) -> &'static str {
    match p {
        Platform::Phone => "models/default/heads_int8.gchd",
        Platform::Mav => "models/mav/heads_int8.gchd",
    }
}

fn inputs(p: Platform) -> (RenderedFeatures, Vec<u8>) {
    let rendered = RenderedFeatures::parse(&asset(p, "rendered-features.bin")).expect("parse");
    assert_eq!(rendered.platform, p, "{}", p.asset_dir());
    (rendered, repo_file(blob_rel(p)))
}

#[test]
fn firmware_assets_are_current() {
    for p in Platform::ALL {
        let (rendered, blob) = inputs(p);
        let a = generate(&rendered, &blob).expect("asset generation");
        let regen = format!(
            "regenerate: cargo run --release -p gravcal-host --bin gravcal-firmware-assets -- --platform {} {}",
            p.name(),
            p.asset_dir()
        );
        assert!(
            a.heads_f32 == asset(p, "heads_f32.bin"),
            "{p:?}: heads_f32.bin is stale; {regen}"
        );
        assert!(
            a.frames == asset(p, "frames.bin"),
            "{p:?}: frames.bin is stale; {regen}"
        );
        assert_eq!(
            a.expected_output.as_bytes(),
            asset(p, "expected-output.txt"),
            "{p:?}: expected-output.txt is stale; {regen}"
        );
    }
}

#[test]
fn firmware_assets_are_deterministic() {
    for p in Platform::ALL {
        let (rendered, blob) = inputs(p);
        let (a, b) = (
            generate(&rendered, &blob).unwrap(),
            generate(&rendered, &blob).unwrap(),
        );
        assert!(a.frames == b.frames && a.expected_output == b.expected_output);
    }
}

/// The two streams are what their platforms say: the MAV stream carries the forward camera's
/// rotation and the platform id in its header, flies nose-down and nearly level (tilts of a
/// multirotor in cruise), and its model's gate stays closer than the default's does on the
/// phone stream.
#[test]
fn the_mav_stream_is_a_multirotor_with_a_forward_camera() {
    let f32_at = |b: &[u8], o: usize| f32::from_le_bytes(b[o..o + 4].try_into().unwrap());
    for p in Platform::ALL {
        let frames = asset(p, "frames.bin");
        let r: Vec<f32> = (0..9).map(|i| f32_at(&frames, 32 + 4 * i)).collect();
        assert_eq!(r, p.r_imu_to_cam(), "{p:?}");
        assert_eq!(
            u32::from_le_bytes(frames[72..76].try_into().unwrap()),
            p.id()
        );
    }
    let (mav, _) = inputs(Platform::Mav);
    for f in &mav.frames {
        // Output camera frame: Z up. A level forward camera sees gravity along −Z.
        let tilt = (-f.g_true_cam[2]).acos().to_degrees();
        assert!(tilt < 25.0, "MAV camera tilted {tilt}° from level");
    }
    let tau = |p: Platform| -> f32 {
        let text = String::from_utf8(asset(p, "expected-output.txt")).unwrap();
        let v: Vec<f32> = text
            .lines()
            .map(|l| l.split_whitespace().nth(5).unwrap().parse().unwrap())
            .collect();
        v.iter().sum::<f32>() / v.len() as f32
    };
    assert!(
        tau(Platform::Mav) < tau(Platform::Phone),
        "mean τ: mav {} vs phone {}",
        tau(Platform::Mav),
        tau(Platform::Phone)
    );
}

/// The frames are real: features of a ReLU6 backbone (in [0, 6], mostly sparse, different
/// from frame to frame) on both streams.
#[test]
fn rendered_features_look_like_backbone_features() {
    for p in Platform::ALL {
        let (rendered, _) = inputs(p);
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
        assert!(
            d > 1.0,
            "{p:?}: first and last frames have the same features"
        );
    }
}

/// Broken rendered-features files are refused with a message, not a panic.
#[test]
fn broken_rendered_features_are_refused() {
    let good = asset(Platform::Phone, "rendered-features.bin");
    let mut cases: Vec<(&str, Vec<u8>)> = vec![
        ("empty", vec![]),
        ("truncated", good[..good.len() - 3].to_vec()),
        ("magic", [b"XXXX", &good[4..]].concat()),
    ];
    let mut v = good.clone();
    v[4] = 9;
    cases.push(("version", v));
    let mut nan = good.clone();
    nan[20 + 16..20 + 20].copy_from_slice(&f32::NAN.to_le_bytes());
    cases.push(("NaN feature", nan));
    let mut platform = good.clone();
    platform[16] = 9;
    cases.push(("platform", platform));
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
