//! A fine-tuned backbone tail on top of the pinned Lite0: the safetensors file round-trips and
//! refuses broken files with typed errors, and the graph written from checkpoint + tail runs in
//! tract to the same feature as the direct reference forward of the tail on the block-14
//! activation of the pinned graph. Needs the downloaded weights (see `tests/common`).
mod common;

use std::collections::HashMap;

use gravcal_host::backbone::assets::{AssetError, Assets, sha256_bytes};
use gravcal_host::backbone::efficientnet::{Activation, EfficientNetLite};
use gravcal_host::backbone::finetuned_tail::{BackboneTail, TailError};
use gravcal_host::backbone::onnx_writer::{efficientnet_to_onnx, encode};
use gravcal_host::backbone::runtime::{Backbone, RuntimeOptions};
use gravcal_host::backbone::torch_checkpoint::Checkpoint;
use safetensors::{Dtype, tensor::TensorView};

fn lite0() -> Option<EfficientNetLite> {
    let pth = common::weights()?;
    let ckpt = Checkpoint::open(&pth).expect("checkpoint opens");
    Some(EfficientNetLite::lite0_from_checkpoint(&ckpt).expect("Lite0 weights"))
}

/// The pinned tail from block 15 with every weight changed by a seeded ±2 % factor (what a
/// short fine-tuning does), so that a graph ignoring the tail would be caught.
fn perturbed_tail(net: &EfficientNetLite) -> BackboneTail {
    let mut t = BackboneTail::of(net, 15).expect("block 15 exists");
    let mut s = 7u64;
    let mut next = || {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((s >> 40) as f32 / (1u64 << 24) as f32) * 0.04 - 0.02
    };
    for b in &mut t.blocks {
        for c in b
            .expand
            .iter_mut()
            .chain([&mut b.depthwise, &mut b.project])
        {
            c.weight.iter_mut().for_each(|w| *w *= 1.0 + next());
            c.bias.iter_mut().for_each(|w| *w += next());
        }
    }
    t.head.weight.iter_mut().for_each(|w| *w *= 1.0 + next());
    t
}

/// Edits one tensor (name, data, shape) of a rewritten file; `false` drops it.
type Edit = dyn Fn(&str, &mut Vec<f32>, &mut Vec<usize>) -> bool;

#[test]
fn tail_file_round_trips_and_refuses_broken_files() {
    let Some(net) = lite0() else { return };
    let tail = perturbed_tail(&net);
    assert_eq!(tail.blocks.len(), 1);
    // Block 15 (192 → 1152 → 320) and the head conv (320 → 1280): about 1 M parameters.
    assert_eq!(tail.parameters(), 1_013_696);
    let bytes = tail.to_safetensors().unwrap();
    let path = std::path::Path::new("tail.safetensors");
    let back = BackboneTail::from_safetensors(&bytes, &net, path).unwrap();
    assert_eq!(back, tail);
    // The unchanged tail swapped in gives the pinned network back.
    let same = BackboneTail::of(&net, 15).unwrap();
    assert_eq!(same.apply_to(&net).unwrap(), net);

    let msg = |r: Result<BackboneTail, TailError>| r.unwrap_err().to_string();
    assert!(
        msg(BackboneTail::from_safetensors(
            &bytes[..bytes.len() / 2],
            &net,
            path
        ))
        .contains("tail.safetensors")
    );
    assert!(msg(BackboneTail::from_safetensors(b"", &net, path)).contains("tail.safetensors"));
    assert!(matches!(
        BackboneTail::of(&net, 16),
        Err(TailError::FirstBlock {
            first_block: 16,
            count: 16
        })
    ));

    // Rewrite the file with one change each: no format, a NaN, a missing tensor, a wrong shape.
    let rewrite = |meta: HashMap<String, String>, edit: &Edit| {
        let mut tensors: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
        for c in tail.convs() {
            for (suffix, data, shape) in [
                (
                    "weight",
                    &c.weight,
                    vec![c.out_ch, c.in_ch / c.groups, c.kernel, c.kernel],
                ),
                ("bias", &c.bias, vec![c.out_ch]),
            ] {
                let name = format!("{}.{suffix}", c.name);
                let (mut d, mut s) = (data.clone(), shape);
                if edit(&name, &mut d, &mut s) {
                    tensors.push((name, s, d.iter().flat_map(|v| v.to_le_bytes()).collect()));
                }
            }
        }
        let views: Vec<(&str, TensorView)> = tensors
            .iter()
            .map(|(n, s, b)| {
                (
                    n.as_str(),
                    TensorView::new(Dtype::F32, s.clone(), b).unwrap(),
                )
            })
            .collect();
        safetensors::serialize(views, Some(meta)).unwrap()
    };
    let good_meta = || {
        HashMap::from([
            ("format".to_string(), "gravcal-backbone-tail-1".to_string()),
            ("first_block".to_string(), "15".to_string()),
        ])
    };
    let keep = |_: &str, _: &mut Vec<f32>, _: &mut Vec<usize>| true;
    assert_eq!(
        BackboneTail::from_safetensors(&rewrite(good_meta(), &keep), &net, path).unwrap(),
        tail
    );
    let cases: Vec<(Vec<u8>, &str)> = vec![
        (rewrite(HashMap::new(), &keep), "metadata `format`"),
        (
            rewrite(
                HashMap::from([
                    ("format".to_string(), "gravcal-backbone-tail-1".to_string()),
                    ("first_block".to_string(), "x".to_string()),
                ]),
                &keep,
            ),
            "first_block",
        ),
        (
            rewrite(good_meta(), &|n, d, _| {
                if n == "_conv_head.weight" {
                    d[5] = f32::NAN;
                }
                true
            }),
            "`_conv_head.weight` has non-finite values",
        ),
        (
            rewrite(good_meta(), &|n, _, _| n != "_blocks.15._project_conv.bias"),
            "`_blocks.15._project_conv.bias` is missing",
        ),
        (
            rewrite(good_meta(), &|n, d, s| {
                if n == "_conv_head.bias" {
                    d.pop();
                    s[0] -= 1;
                }
                true
            }),
            "`_conv_head.bias` is F32 [1279], expected F32 [1280]",
        ),
    ];
    for (bytes, want) in cases {
        let e = msg(BackboneTail::from_safetensors(&bytes, &net, path));
        assert!(e.contains(want) && e.contains("tail.safetensors"), "{e}");
    }
}

#[test]
fn finetuned_graph_runs_the_tail_it_was_written_with() {
    let Some(net) = lite0() else { return };
    let Some(pth) = common::weights() else { return };
    // A private cache holding only the checked weights: the graphs are written there.
    let home = tempfile::tempdir().unwrap();
    let assets = Assets {
        home: home.path().to_path_buf(),
    };
    std::fs::create_dir_all(assets.weights_path().parent().unwrap()).unwrap();
    std::fs::copy(&pth, assets.weights_path()).unwrap();

    let tail = perturbed_tail(&net);
    let tail_file = home.path().join("backbone_tail.safetensors");
    std::fs::write(&tail_file, tail.to_safetensors().unwrap()).unwrap();
    let onnx = encode(
        &efficientnet_to_onnx(&tail.apply_to(&net).unwrap(), &tail.export_options()).unwrap(),
    );
    let sha = sha256_bytes(&onnx);

    // A wrong pin is a checksum error, and a later call with the right one succeeds.
    let wrong = "0".repeat(64);
    match assets.ensure_finetuned_backbone(&tail_file, &wrong, &mut |_| {}) {
        Err(AssetError::Checksum {
            expected, found, ..
        }) => {
            assert_eq!(expected, wrong);
            assert_eq!(found, sha);
        }
        other => panic!("expected a checksum error, got {other:?}"),
    }
    let path = assets
        .ensure_finetuned_backbone(&tail_file, &sha, &mut |_| {})
        .unwrap();
    assert_eq!(std::fs::read(&path).unwrap(), onnx);
    // Cached: the second call returns the same file without rewriting it.
    let again = assets
        .ensure_finetuned_backbone(&tail_file, &sha, &mut |_| {})
        .unwrap();
    assert_eq!(again, path);

    let ft = Backbone::load(&path, RuntimeOptions::default()).unwrap();
    assert_eq!(ft.feature_dim(), 1280);
    let block = Backbone::load(
        &assets.ensure_block_backbone(14, &mut |_| {}).unwrap(),
        RuntimeOptions::default(),
    )
    .unwrap();
    assert_eq!(block.feature_shape(), &[192, 7, 7]);
    let input = common::pseudo_random_input(3 * 224 * 224, 3);
    let act = block.run(&input).unwrap().features.remove(0);
    let reference = tail.forward_reference(&Activation {
        data: act,
        c: 192,
        h: 7,
        w: 7,
    });
    let got = ft.run(&input).unwrap().features.remove(0);
    let stock = BackboneTail::of(&net, 15)
        .unwrap()
        .forward_reference(&Activation {
            data: block.run(&input).unwrap().features.remove(0),
            c: 192,
            h: 7,
            w: 7,
        });
    let max_diff = |a: &[f32], b: &[f32]| {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0f32, f32::max)
    };
    assert!(
        max_diff(&got, &reference) < 1e-4,
        "{}",
        max_diff(&got, &reference)
    );
    // And the perturbation is visible: the pinned tail gives another feature.
    assert!(max_diff(&got, &stock) > 1e-2, "{}", max_diff(&got, &stock));

    // With a spatial neck (8 channels): the graph flattens the 8×7×7 map in C, H, W order,
    // as the reference does, and the file round-trips with its neck.
    let mut necked = tail.clone();
    let mut n = necked.empty_neck(8);
    for (i, w) in n.weight.iter_mut().enumerate() {
        *w = ((i * 7919) % 101) as f32 / 101.0 * 0.2 - 0.1;
    }
    n.bias.iter_mut().for_each(|b| *b = 0.05);
    necked.neck = Some(n);
    let bytes = necked.to_safetensors().unwrap();
    assert_eq!(
        BackboneTail::from_safetensors(&bytes, &net, &tail_file).unwrap(),
        necked
    );
    let neck_file = home.path().join("necked.safetensors");
    std::fs::write(&neck_file, &bytes).unwrap();
    let onnx = encode(
        &efficientnet_to_onnx(&necked.apply_to(&net).unwrap(), &necked.export_options()).unwrap(),
    );
    let path = assets
        .ensure_finetuned_backbone(&neck_file, &sha256_bytes(&onnx), &mut |_| {})
        .unwrap();
    let ft = Backbone::load(&path, RuntimeOptions::default()).unwrap();
    assert_eq!(ft.feature_dim(), 8 * 49);
    let got = ft.run(&input).unwrap().features.remove(0);
    let reference = necked.forward_reference(&Activation {
        data: block.run(&input).unwrap().features.remove(0),
        c: 192,
        h: 7,
        w: 7,
    });
    assert_eq!(reference.len(), 8 * 49);
    assert!(reference.iter().any(|v| *v > 0.01));
    let d = max_diff(&got, &reference);
    assert!(d < 1e-4, "{d}");
}

#[test]
fn f16_delta_file_is_half_the_size_and_reads_back_the_rounded_tail() {
    let Some(net) = lite0() else { return };
    let tail = perturbed_tail(&net);
    let path = std::path::Path::new("tail.safetensors");
    let f32_bytes = tail.to_safetensors().unwrap();
    let bytes = tail.to_safetensors_f16_delta(&net).unwrap();
    assert!(
        bytes.len() * 2 < f32_bytes.len() + 4096,
        "{} vs {}",
        bytes.len(),
        f32_bytes.len()
    );
    // The same tail always gives the same bytes (the writer's metadata map iterates in a
    // random order; the file has its keys sorted).
    let mut necked_meta = tail.clone();
    necked_meta.neck = Some(tail.empty_neck(2));
    for t in [&tail, &necked_meta] {
        let first = t.to_safetensors_f16_delta(&net).unwrap();
        for _ in 0..8 {
            assert_eq!(t.to_safetensors_f16_delta(&net).unwrap(), first);
            assert_eq!(t.to_safetensors().unwrap(), t.to_safetensors().unwrap());
        }
        let header = String::from_utf8_lossy(&first[8..400]).to_string();
        let (a, b) = (
            header.find("first_block").unwrap(),
            header.find("format").unwrap(),
        );
        assert!(a < b, "{header}");
        if t.neck.is_some() {
            assert!(b < header.find("neck_channels").unwrap(), "{header}");
        }
    }
    let rounded = tail.rounded_f16_delta(&net).unwrap();
    let back = BackboneTail::from_safetensors(&bytes, &net, path).unwrap();
    assert_eq!(back, rounded, "the reader gives exactly the rounded tail");
    assert_ne!(back, tail, "f16 rounding is visible");
    // Each weight moves by at most half an f16 ulp of its difference to the checkpoint (an
    // absolute 3e-8 where the difference is subnormal in f16, plus the f32 rounding of the
    // sum), far less than the fine-tuning moved it.
    let base = BackboneTail::of(&net, 15).unwrap();
    let (mut worst, mut moved) = (0.0f32, 0.0f32);
    for ((t, r), b) in tail.convs().iter().zip(back.convs()).zip(base.convs()) {
        for ((x, y), z) in t.weight.iter().zip(&r.weight).zip(&b.weight) {
            let d = (x - z).abs();
            assert!(
                (x - y).abs() <= d * 4.9e-4 + x.abs() * 1.2e-7 + 3e-8,
                "{x} {y} {z}"
            );
            worst = worst.max((x - y).abs());
            moved = moved.max(d);
        }
    }
    assert!(worst < moved * 1e-3, "{worst} vs {moved}");
    // Writing the rounded tail again is lossless (the rounding is idempotent).
    assert_eq!(rounded.rounded_f16_delta(&net).unwrap(), rounded);
    // The unchanged checkpoint tail is all zero differences and reads back exactly.
    let zero = base.to_safetensors_f16_delta(&net).unwrap();
    assert_eq!(
        BackboneTail::from_safetensors(&zero, &net, path).unwrap(),
        base
    );
    // A neck (not in the checkpoint) is stored as its difference to zero.
    let mut necked = tail.clone();
    let mut n = necked.empty_neck(4);
    n.weight
        .iter_mut()
        .enumerate()
        .for_each(|(i, w)| *w = (i % 7) as f32 * 0.01);
    necked.neck = Some(n);
    let b = necked.to_safetensors_f16_delta(&net).unwrap();
    assert_eq!(
        BackboneTail::from_safetensors(&b, &net, path).unwrap(),
        necked.rounded_f16_delta(&net).unwrap()
    );
    // A difference beyond f16's range is refused when writing, not stored as infinity.
    let mut huge = tail.clone();
    huge.head.weight[3] = 1e6;
    let e = huge.to_safetensors_f16_delta(&net).unwrap_err().to_string();
    assert!(e.contains("_conv_head") && e.contains("f16"), "{e}");
    // An f16 file whose tensors are F32 (or the other way round) is refused by dtype.
    let mut meta_swapped = f32_bytes.clone();
    let needle = b"gravcal-backbone-tail-1";
    let at = meta_swapped
        .windows(needle.len())
        .position(|w| w == needle)
        .unwrap();
    meta_swapped[at + needle.len() - 1] = b'2';
    let e = BackboneTail::from_safetensors(&meta_swapped, &net, path)
        .unwrap_err()
        .to_string();
    assert!(e.contains("expected F16"), "{e}");
}

#[test]
fn the_shipped_tail_file_is_what_the_writer_writes_for_it() {
    let Some(net) = lite0() else { return };
    let path = gravcal_host::model::default_model_dir().join("backbone_tail.safetensors");
    let shipped = std::fs::read(&path).unwrap();
    let tail = BackboneTail::from_safetensors(&shipped, &net, &path).unwrap();
    // Reading the f16 differences back and writing them again is lossless, and the file is
    // byte for byte what the writer produces (sorted metadata: reruns give the same bytes).
    assert_eq!(tail.rounded_f16_delta(&net).unwrap(), tail);
    assert!(tail.to_safetensors_f16_delta(&net).unwrap() == shipped);
}
