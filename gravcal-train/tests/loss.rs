//! The loss: finite gradients at 0° and 180°, and values against hand-computed numbers.

use burn::prelude::*;
use burn::tensor::TensorData;
use gravcal_train::loss::{LAMBDA_DELTA, LAMBDA_IMG, LAMBDA_TAU, loss, tau_star};
use gravcal_train::model::Forward;
use gravcal_train::tensor_geometry::{angle, apply_correction};
use std::f32::consts::PI;

fn t2(v: &[f32], rows: usize, cols: usize, dev: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(v.to_vec(), [rows, cols]), dev)
}

#[test]
fn angle_gradients_are_finite_at_0_and_180_degrees() {
    let dev = Device::flex().autodiff();
    let a = [0.0f32, 0.6, 0.8];
    for (b, want) in [([0.0f32, 0.6, 0.8], 0.0f32), ([0.0, -0.6, -0.8], PI)] {
        let x = t2(&a, 1, 3, &dev).require_grad();
        let y = t2(&b, 1, 3, &dev);
        let ang = angle(x.clone(), y);
        let v = ang.clone().into_scalar::<f32>();
        assert!((v - want).abs() < 1e-5, "{v} vs {want}");
        let grads = ang.sum().backward();
        let g = x
            .grad(&grads)
            .unwrap()
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        assert!(g.iter().all(|v| v.is_finite()), "{g:?}");
    }
    // And at 90° the angle and its gradient are the textbook ones.
    let x = t2(&[1.0, 0.0, 0.0], 1, 3, &dev).require_grad();
    let ang = angle(x.clone(), t2(&[0.0, 1.0, 0.0], 1, 3, &dev));
    assert!((ang.clone().into_scalar::<f32>() - PI / 2.0).abs() < 1e-6);
    let g = x
        .grad(&ang.sum().backward())
        .unwrap()
        .into_data()
        .try_to_vec::<f32>()
        .unwrap();
    // d/dx atan2(|x×b|, x·b) at x = e1, b = e2 is −e2.
    assert!(
        (g[1] + 1.0).abs() < 1e-5 && g[0].abs() < 1e-5 && g[2].abs() < 1e-5,
        "{g:?}"
    );
}

#[test]
fn correction_rotation_matches_nostd() {
    let dev = Device::flex();
    let g = [0.3f32, -0.5, 0.812_403_8];
    let (dx, dy) = (0.3f32, -0.6f32);
    let out = apply_correction(
        t2(&g, 1, 3, &dev),
        t2(&[dx], 1, 1, &dev),
        t2(&[dy], 1, 1, &dev),
    );
    let v = out.into_data().try_to_vec::<f32>().unwrap();
    let want = gravcal_nostd::geometry::apply_correction(
        &gravcal_nostd::nalgebra::Vector3::new(g[0], g[1], g[2]),
        dx,
        dy,
    )
    .unwrap();
    for k in 0..3 {
        assert!((v[k] - want[k]).abs() < 1e-6, "{v:?} vs {want:?}");
    }
}

#[test]
fn loss_matches_hand_computed_values() {
    let dev = Device::flex();
    // Two frames. Frame 0: prior error 25° → τ* = ½; frame 1: 0° → τ* = σ(−5).
    let ts = [tau_star(25.0) as f32, tau_star(0.0) as f32];
    assert!((ts[0] - 0.5).abs() < 1e-7);
    assert!((ts[1] - 1.0 / (1.0 + 5f32.exp())).abs() < 1e-7);
    let gt = t2(&[0.0, 0.0, 1.0, 0.0, 0.0, 1.0], 2, 3, &dev);
    // g_pred: 90° and 0° off; g_img: 0° and 180° off.
    let g_pred = t2(&[1.0, 0.0, 0.0, 0.0, 0.0, 1.0], 2, 3, &dev);
    let g_img = t2(&[0.0, 0.0, 1.0, 0.0, 0.0, -1.0], 2, 3, &dev);
    let tau = t2(&[0.2, 0.9], 2, 1, &dev);
    let dx = t2(&[0.1, 0.3], 2, 1, &dev);
    let dy = t2(&[-0.2, 0.0], 2, 1, &dev);
    let out = Forward {
        delta_x: dx,
        delta_y: dy,
        tau_logit: tau.clone(),
        corr_logits: g_pred.clone(),
        tau: tau.clone(),
        tau_learned: tau,
        img_raw: g_img.clone(),
        g_img,
        g_corr: g_pred.clone(),
        g_pred,
    };
    let l = loss(&out, gt.clone(), t2(&ts, 2, 1, &dev), LAMBDA_IMG);
    // `--lambda-img 3`: only the image term's weight changes.
    let l3 = loss(&out, gt, t2(&ts, 2, 1, &dev), 3.0);
    let s = |t: Tensor<1>| t.into_scalar::<f32>();
    let main = (PI / 2.0 + 0.0) / 2.0;
    let tau_l = ((0.2 - ts[0]).powi(2) + (0.9 - ts[1]).powi(2)) / 2.0;
    let delta = ((1.0 - ts[0]) * (0.01 + 0.04) + (1.0 - ts[1]) * 0.09) / 2.0;
    let img = ((0.5 + ts[0]) * 0.0 + (0.5 + ts[1]) * PI) / 2.0;
    let total = main + LAMBDA_DELTA * delta + LAMBDA_TAU * tau_l + LAMBDA_IMG * img;
    let total3 = main + LAMBDA_DELTA * delta + LAMBDA_TAU * tau_l + 3.0 * img;
    for (got, want, what) in [
        (s(l3.total), total3, "total with lambda_img 3"),
        (s(l3.img), img, "img with lambda_img 3"),
        (s(l.main), main, "main"),
        (s(l.tau), tau_l, "tau"),
        (s(l.delta), delta, "delta"),
        (s(l.img), img, "img"),
        (s(l.total), total, "total"),
    ] {
        assert!((got - want).abs() < 1e-5, "{what}: {got} vs {want}");
    }
}
