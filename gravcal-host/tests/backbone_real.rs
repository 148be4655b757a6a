//! The real ImageNet backbone: checkpoint → ONNX → tract, against a direct Rust reference and
//! on real photos. Needs downloaded assets (see `tests/common/mod.rs`); skips without them
//! unless `GRAVCAL_REQUIRE_ASSETS=1`.
mod common;

use gravcal_host::backbone::camera::Camera;
use gravcal_host::backbone::efficientnet::EfficientNetLite;
use gravcal_host::backbone::image_input::load_rgb8;
use gravcal_host::backbone::manifest::Manifest;
use gravcal_host::backbone::onnx_writer::{ExportOptions, write_efficientnet_onnx};
use gravcal_host::backbone::remap::{Normalization, RemapTable, TargetSpec};
use gravcal_host::backbone::runtime::{Backbone, RuntimeOptions, top_k};
use gravcal_host::backbone::torch_checkpoint::Checkpoint;

fn lite0() -> Option<EfficientNetLite> {
    let pth = common::weights()?;
    let ckpt = Checkpoint::open(&pth).expect("checkpoint opens");
    assert_eq!(ckpt.entries(), 296, "Lite0 checkpoint entries");
    Some(EfficientNetLite::lite0_from_checkpoint(&ckpt).expect("Lite0 weights"))
}

#[test]
fn checkpoint_folds_into_lite0() {
    let Some(net) = lite0() else { return };
    assert_eq!(net.blocks.len(), 16);
    assert_eq!(net.stem.out_ch, 32);
    assert_eq!(net.feature_dim(), 1280);
    assert_eq!(net.classifier.out_dim, 1000);
    assert!(net.blocks[0].expand.is_none() && net.blocks[1].expand.is_some());
    let params: usize = net.stem.weight.len()
        + net
            .blocks
            .iter()
            .map(|b| {
                b.expand.as_ref().map_or(0, |e| e.weight.len())
                    + b.depthwise.weight.len()
                    + b.project.weight.len()
            })
            .sum::<usize>()
        + net.head.weight.len()
        + net.classifier.weight.len();
    // 4.65M parameters in the checkpoint, of which BatchNorm's affine ones fold away.
    assert!((4_500_000..4_700_000).contains(&params), "{params}");
}

#[test]
fn onnx_features_match_direct_reference() {
    let Some(net) = lite0() else { return };
    let dir = tempfile::tempdir().unwrap();
    let onnx = dir.path().join("lite0-64.onnx");
    // A 64×64 input keeps the direct reference fast; 64 and 16 exercise TF's asymmetric
    // "same" padding for the 3×3 and 5×5 stride-2 convolutions.
    let opts = ExportOptions {
        input_hw: (64, 64),
        block_outputs: vec![3],
        ..ExportOptions::default()
    };
    write_efficientnet_onnx(&net, &opts, &onnx).unwrap();
    let manifest = Manifest {
        input_height: 64,
        input_width: 64,
        ..Manifest::lite0()
    };
    let input = common::pseudo_random_input(3 * 64 * 64, 42);
    let (feat_ref, logits_ref) = net.forward_reference(&input, 64, 64);
    let max_diff = |a: &[f32], b: &[f32]| {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0f32, f32::max)
    };
    let mut first_features: Option<Vec<f32>> = None;
    // The default plan (GravCal's channel-last depthwise op with ReLU6 fused), tract's own
    // depthwise convolution, and the default at batch 2 (a batch axis tract keeps).
    for (label, options) in [
        ("default", RuntimeOptions::default()),
        (
            "tract kernels",
            RuntimeOptions {
                gravcal_kernels: false,
                ..RuntimeOptions::default()
            },
        ),
        (
            "batch 2",
            RuntimeOptions {
                batch: 2,
                ..RuntimeOptions::default()
            },
        ),
        (
            "batch 2, 2 threads",
            RuntimeOptions {
                batch: 2,
                threads: 2,
                ..RuntimeOptions::default()
            },
        ),
    ] {
        let bb = Backbone::load_with_manifest(&onnx, manifest.clone(), options).unwrap();
        assert_eq!(bb.feature_dim(), 1280);
        // All 16 depthwise convolutions, the stem and the 32 1×1 convolutions replaced; the
        // ReLU6 of the first two kinds and of the 16 expansion and the head convolutions
        // folded in, and the 9 residual adds into the projection before them.
        let ours: Vec<String> = bb
            .plan()
            .model()
            .nodes()
            .iter()
            .filter(|n| n.op().name().starts_with("Gravcal"))
            .map(|n| format!("{} {}", n.op().name(), n.op().info().unwrap().join(" ")))
            .collect();
        let count = |pat: &str| ours.iter().filter(|i| i.contains(pat)).count();
        let on = usize::from(options.gravcal_kernels);
        assert_eq!(ours.len(), 49 * on, "{label}: {ours:?}");
        assert_eq!(count("GravcalPointwiseNhwc"), 32 * on, "{label}: {ours:?}");
        assert_eq!(
            count("clamp Some((0.0, 6.0))"),
            33 * on,
            "{label}: {ours:?}"
        );
        assert_eq!(count("residual true"), 9 * on, "{label}: {ours:?}");
        assert_eq!(
            ours.iter()
                .filter(|i| i.starts_with("GravcalStemConv"))
                .count(),
            usize::from(options.gravcal_kernels),
            "{label}: {ours:?}"
        );
        let batch: Vec<f32> = (0..options.batch)
            .flat_map(|_| input.iter().copied())
            .collect();
        let out = bb.run(&batch).unwrap();
        // GravCal's ops compute each output value the same way however the work is split
        // over images and threads.
        if options.gravcal_kernels {
            let first = first_features.get_or_insert_with(|| out.features[0].clone());
            for f in &out.features {
                assert_eq!(f, first, "{label}: features depend on batch or threads");
            }
        }
        for (feat, logits) in out.features.iter().zip(out.logits.as_ref().unwrap()) {
            let df = max_diff(feat, &feat_ref);
            let dl = max_diff(logits, &logits_ref);
            eprintln!("{label}: max |tract - reference|: features {df:e}, logits {dl:e}");
            assert!(df < 1e-4, "{label}: features differ by {df}");
            assert!(dl < 1e-3, "{label}: logits differ by {dl}");
        }
    }
    assert!(
        feat_ref.iter().any(|v| *v > 0.01),
        "features are not all zero"
    );
}

fn top5(bb: &Backbone, name: &str) -> Option<Vec<(usize, f32)>> {
    let path = common::test_image(name)?;
    let frame = load_rgb8(&path).unwrap();
    let cam = Camera::for_photo(frame.width, frame.height).unwrap();
    let table = RemapTable::new(
        &cam,
        &TargetSpec::default(),
        &Normalization::from_manifest(bb.manifest()),
    )
    .unwrap();
    let input = table
        .apply_to_vec(&frame.data, frame.width, frame.height)
        .unwrap();
    let top = top_k(&bb.classify(&input).unwrap(), 5);
    eprintln!("{name}: {top:?}");
    Some(top)
}

#[test]
fn classifies_real_photos() {
    let Some(onnx) = common::backbone() else {
        return;
    };
    let bb = Backbone::load(&onnx, RuntimeOptions::default()).unwrap();
    // ImageNet indices: 282 tiger cat, 967 espresso, 657 missile.
    for (name, expected) in [
        ("chelsea.png", 282),
        ("coffee.png", 967),
        ("rocket.jpg", 657),
    ] {
        let Some(top) = top5(&bb, name) else { return };
        assert!(
            top.iter().any(|(i, _)| *i == expected),
            "{name}: class {expected} not in top 5 {top:?}"
        );
    }
}

#[test]
fn grayscale_photo_is_replicated_to_rgb() {
    let Some(path) = common::test_image("camera.png") else {
        return;
    };
    let f = load_rgb8(&path).unwrap();
    assert!(f.data.chunks_exact(3).all(|p| p[0] == p[1] && p[1] == p[2]));
    assert!(f.data.chunks_exact(3).any(|p| p[0] != f.data[0]));
}

#[test]
fn block_outputs_are_exposed_for_the_trainer() {
    use gravcal_host::backbone::onnx_writer::{OnnxWriteError, efficientnet_to_onnx, encode};
    use tract_onnx::prelude::*;
    let Some(net) = lite0() else { return };
    let opts = ExportOptions {
        input_hw: (64, 64),
        logits: false,
        block_outputs: vec![3, 15],
        ..ExportOptions::default()
    };
    let bytes = encode(&efficientnet_to_onnx(&net, &opts).unwrap());
    let model = tract_onnx::onnx()
        .model_for_read(&mut &bytes[..])
        .unwrap()
        .with_input_fact(0, f32::fact([1, 3, 64, 64]).into())
        .unwrap()
        .into_optimized()
        .unwrap();
    let shapes: Vec<Vec<usize>> = (0..model.output_outlets().unwrap().len())
        .map(|i| {
            model
                .output_fact(i)
                .unwrap()
                .shape
                .as_concrete()
                .unwrap()
                .to_vec()
        })
        .collect();
    assert_eq!(
        shapes,
        vec![vec![1, 1280], vec![1, 40, 8, 8], vec![1, 320, 2, 2]]
    );
    let bad = ExportOptions {
        block_outputs: vec![16],
        ..ExportOptions::default()
    };
    assert!(matches!(
        efficientnet_to_onnx(&net, &bad),
        Err(OnnxWriteError::NoSuchBlock {
            index: 16,
            count: 16
        })
    ));
}
