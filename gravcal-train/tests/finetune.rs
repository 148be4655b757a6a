//! Fine-tuning the backbone tail (block 15 + head conv of the pinned Lite0): the burn twin
//! matches the host's reference forward, copies back exactly, and a short run on cached
//! block activations writes a model folder whose tail and pinned graph the host accepts.
//! Needs the downloaded Lite0 weights ($GRAVCAL_HOME, `.ci/fetch-assets`); skips without them
//! unless `GRAVCAL_REQUIRE_ASSETS=1`.

use burn::prelude::*;
use burn::tensor::TensorData;
use gravcal_host::backbone::efficientnet::{Activation, EfficientNetLite};
use gravcal_host::backbone::finetuned_tail::{BackboneTail, TAIL_FILE};
use gravcal_host::heads_blob::SplitMix64;
use gravcal_train::backbone_tail::{TailModel, finetuned_onnx_bytes, init_neck, pinned_lite0};
use gravcal_train::run::{RunArgs, run};
use gravcal_train::train::TrainConfig;

fn lite0() -> Option<EfficientNetLite> {
    match pinned_lite0() {
        Ok(n) => Some(n),
        Err(e) if std::env::var("GRAVCAL_REQUIRE_ASSETS").is_ok_and(|v| v == "1") => {
            panic!("GRAVCAL_REQUIRE_ASSETS=1 but the Lite0 weights are not available: {e}")
        }
        Err(e) => {
            eprintln!("SKIPPED: Lite0 weights not available ({e}); run .ci/fetch-assets");
            None
        }
    }
}

#[test]
fn burn_tail_matches_the_reference_forward_and_copies_back() {
    let Some(net) = lite0() else { return };
    for (first, neck) in [(15, None), (14, None), (15, Some(6))] {
        let mut tail = BackboneTail::of(&net, first).unwrap();
        if let Some(k) = neck {
            tail.neck = Some(init_neck(&tail, k, 2));
        }
        let c_in = net.blocks[first].expand.as_ref().unwrap().in_ch;
        let (h, w) = (7, 7);
        let mut rng = SplitMix64(first as u64);
        // Post-ReLU-like activations of a realistic scale.
        let chw: Vec<f32> = (0..c_in * h * w)
            .map(|_| rng.uniform(2.0).max(0.0))
            .collect();
        let mut hwc = vec![0.0f32; chw.len()];
        for ch in 0..c_in {
            for p in 0..h * w {
                hwc[p * c_in + ch] = chw[ch * h * w + p];
            }
        }
        let reference = tail.forward_reference(&Activation {
            data: chw,
            c: c_in,
            h,
            w,
        });
        let device = Device::flex();
        let model = TailModel::from_host(&tail, &device).unwrap();
        let x = Tensor::<4>::from_data(TensorData::new(hwc, [1, h, w, c_in]), &device);
        let got: Vec<f32> = model.forward(x).into_data().try_to_vec::<f32>().unwrap();
        assert_eq!(got.len(), neck.map_or(1280, |k| k * 49));
        let max = got
            .iter()
            .zip(&reference)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(max < 1e-4, "tail from block {first}: max difference {max}");
        assert!(reference.iter().any(|v| *v > 0.1), "a non-trivial feature");
        assert_eq!(model.to_host(&tail), tail, "weights copy back exactly");
    }
    // Strided blocks are refused with a message that says which ones work.
    let e = TailModel::from_host(&BackboneTail::of(&net, 11).unwrap(), &Device::flex())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("stride 2") && e.contains("--features-at 11 to 14"),
        "{e}"
    );
}

/// A temporary folder with a small synthetic dataset of block-14 activations in `data/`.
fn block14_dataset() -> (tempfile::TempDir, std::path::PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    gravcal_train::synthetic::make_dataset_shaped(&data, 5, 8, "block_14", &[192, 7, 7], 3)
        .unwrap();
    (dir, data)
}

#[test]
fn short_finetune_writes_a_tail_the_host_runs() {
    let Some(net) = lite0() else { return };
    let (dir, data) = block14_dataset();
    for neck in [None, Some(4)] {
        let out = dir.path().join(format!("model-{neck:?}"));
        let args = RunArgs {
            dataset: data.clone(),
            out: out.clone(),
            init: None,
            config: TrainConfig {
                epochs: 2,
                batch: 8,
                lr_heads: 1e-3,
                lr_backbone: 1e-3,
                seed: 4,
                neck_channels: neck,
                lambda_img: gravcal_train::loss::LAMBDA_IMG,
                // The neck case also averages the weights (tail included, `--ema`).
                ema: neck.map(|_| 0.9),
                ..TrainConfig::default()
            },
            calibration_frames: usize::MAX,
            command_line: "test".into(),
            echo: false,
            gate_from: Vec::new(),
            fusion_from: Vec::new(),
        };
        let m = run(&args).unwrap();
        let c = neck.map_or(1280, |k| k * 49);
        assert_eq!(m.backbone.tail.as_deref(), Some(TAIL_FILE));
        assert_eq!(m.backbone.id, "efficientnet-lite0-finetuned");
        assert_eq!(m.backbone.feature_dim, c);
        assert_eq!(m.dims.features, c);

        let bytes = std::fs::read(out.join(TAIL_FILE)).unwrap();
        let tail = BackboneTail::from_safetensors(&bytes, &net, &out.join(TAIL_FILE)).unwrap();
        assert_eq!(tail.first_block, 15);
        assert_eq!(tail.neck.as_ref().map(|n| n.out_ch), neck);
        let pinned = BackboneTail::of(&net, 15).unwrap();
        assert_ne!(tail.blocks, pinned.blocks, "the blocks were trained");
        assert_ne!(tail.head, pinned.head, "the head conv was trained");
        let sha =
            gravcal_host::backbone::assets::sha256_bytes(&finetuned_onnx_bytes(&tail).unwrap());
        assert_eq!(
            m.backbone.sha256, sha,
            "the manifest pins the graph of the written tail"
        );

        // The host reads the tail reference from the manifest.
        let model = gravcal_host::model::Model::load(&out).unwrap();
        assert_eq!(model.feature_dim(), c);
        let (path, pinned_sha) = model.backbone_tail().unwrap().unwrap();
        assert_eq!(path, out.join(TAIL_FILE));
        assert_eq!(pinned_sha, sha);
        // Heads on a fine-tuned tail are not evaluated on other features.
        let e = gravcal_host::evaluate::evaluate(
            &data,
            gravcal_host::dataset::Split::Test,
            &model,
            None,
            false,
            gravcal_host::test_time_augmentation::Tta::None,
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("expects") && e.contains("onnx-path --model"),
            "{e}"
        );

        // Group II adaptation (`--init`) starts from the model's own tail: with the tail's
        // learning rate at 0 it comes out unchanged, while the heads move.
        let adapted = dir.path().join(format!("adapted-{neck:?}"));
        let m2 = run(&RunArgs {
            out: adapted.clone(),
            init: Some(out.clone()),
            config: TrainConfig {
                epochs: 1,
                lr_backbone: 0.0,
                finetune_frames: Some(16),
                neck_channels: None,
                lambda_img: gravcal_train::loss::LAMBDA_IMG,
                ema: None,
                ..args.config.clone()
            },
            ..args.clone()
        })
        .unwrap();
        let bytes = std::fs::read(adapted.join(TAIL_FILE)).unwrap();
        let again = BackboneTail::from_safetensors(&bytes, &net, &adapted.join(TAIL_FILE)).unwrap();
        assert_eq!(again, tail, "the adapted model keeps its tail");
        assert_eq!(m2.backbone.sha256, sha);
        assert_eq!(m2.data.train_frames, 16);
    }
    // A model on a fine-tuned tail cannot be adapted on pooled features.
    let pooled = dir.path().join("pooled");
    gravcal_train::synthetic::make_dataset(&pooled, 5, 8, 1280, 3).unwrap();
    let e = run(&RunArgs {
        dataset: pooled,
        out: dir.path().join("refused"),
        init: Some(dir.path().join("model-None")),
        config: TrainConfig {
            epochs: 1,
            ..TrainConfig::default()
        },
        calibration_frames: usize::MAX,
        command_line: "test".into(),
        echo: false,
        gate_from: Vec::new(),
        fusion_from: Vec::new(),
    })
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("fine-tuned the backbone tail") && e.contains("--features-at"),
        "{e}"
    );
}

#[test]
fn a_tail_dataset_without_a_test_split_trains() {
    // Every scene in train or val (a model meant to be judged on other data): the empty test
    // split has no pooled width, and standardizing it must not fail.
    let Some(_net) = lite0() else { return };
    let (dir, data) = block14_dataset();
    let index = data.join("index.csv");
    let text = std::fs::read_to_string(&index).unwrap();
    assert!(text.contains(",test,"), "the fixture has a test split");
    std::fs::write(&index, text.replace(",test,", ",train,")).unwrap();
    let m = run(&RunArgs {
        dataset: data.clone(),
        out: dir.path().join("model"),
        init: None,
        config: TrainConfig {
            epochs: 1,
            batch: 8,
            lr_heads: 1e-3,
            lr_backbone: 1e-3,
            seed: 4,
            ..TrainConfig::default()
        },
        calibration_frames: usize::MAX,
        command_line: "test".into(),
        echo: false,
        gate_from: Vec::new(),
        fusion_from: Vec::new(),
    })
    .unwrap();
    assert_eq!(m.data.test_frames, 0);
    assert!(m.data.train_frames > 0 && m.data.val_frames > 0);
}

#[test]
fn the_gate_trained_out_of_fold_on_a_tail_keeps_the_tail_and_the_image_head() {
    use gravcal_nostd::blob::LayerId;
    use gravcal_train::out_of_fold::{Fold, FusionLayers, PREDICTIONS_FILE};
    let Some(net) = lite0() else { return };
    let (dir, data) = block14_dataset();
    let base = |out: &str, config: TrainConfig| RunArgs {
        dataset: data.clone(),
        out: dir.path().join(out),
        init: None,
        config,
        calibration_frames: usize::MAX,
        command_line: "test".into(),
        echo: false,
        gate_from: Vec::new(),
        fusion_from: Vec::new(),
    };
    let config = TrainConfig {
        epochs: 1,
        batch: 8,
        lr_heads: 1e-3,
        lr_backbone: 1e-5,
        seed: 4,
        ..TrainConfig::default()
    };
    let mut files = Vec::new();
    for k in 1..=3 {
        let fold = TrainConfig {
            hold_out_fold: Some(Fold { k, n: 3 }),
            ..config.clone()
        };
        run(&base(&format!("fold{k}"), fold)).unwrap();
        files.push(dir.path().join(format!("fold{k}")).join(PREDICTIONS_FILE));
    }
    let final_m = run(&base("final", config.clone())).unwrap();
    let stage = TrainConfig {
        fusion_layers: FusionLayers::Output,
        ..config.clone()
    };
    let m = run(&RunArgs {
        init: Some(dir.path().join("final")),
        fusion_from: files,
        ..base("stage", stage)
    })
    .unwrap();
    // The frozen tail is written as it was loaded, and the manifest pins the same graph.
    let tail = |out: &str| {
        let p = dir.path().join(out).join(TAIL_FILE);
        BackboneTail::from_safetensors(&std::fs::read(&p).unwrap(), &net, &p).unwrap()
    };
    assert_eq!(tail("stage"), tail("final"));
    assert_eq!(m.backbone.sha256, final_m.backbone.sha256);
    let weights = |out: &str| {
        gravcal_train::export::load_model_dir(&dir.path().join(out))
            .unwrap()
            .weights
    };
    let (before, after) = (weights("final"), weights("stage"));
    for l in [
        LayerId::Prior2,
        LayerId::Corr1,
        LayerId::Img1,
        LayerId::Img2,
    ] {
        assert_eq!(
            after.weights[l as usize], before.weights[l as usize],
            "{l:?}"
        );
    }
    assert_ne!(
        after.weights[LayerId::Corr2 as usize],
        before.weights[LayerId::Corr2 as usize]
    );
    // The host runs the result like any fine-tuned model.
    let model = gravcal_host::model::Model::load(&dir.path().join("stage")).unwrap();
    assert_eq!(model.feature_dim(), 1280);
}
