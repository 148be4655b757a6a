//! Mirror test-time augmentation: the model run on a frame and on its horizontal mirror, the
//! two answers averaged.
//!
//! A horizontal flip of the backbone's input is an exact mirror of the scene for the target
//! camera (its principal point is the image centre, [`crate::backbone::remap`]): in the output
//! camera frame (X right, Y forward, Z up) it negates X, so the gravity of the mirrored frame is
//! `M g` with `M = diag(−1, 1, 1)`. The model was trained on mirrored worlds too, so its answer
//! on the mirrored frame with the mirrored prior, mirrored back, is a second estimate of the
//! same gravity. Averaged:
//! - `g_img` and `g_corr`: normalized sums of the two unit vectors;
//! - `τ`: the mean;
//! - the residual correction: `M R_x(a) M = R_x(a)` and `M R_y(b) M = R_y(−b)`, so `δx` is the
//!   mean of the two and `δy` the mean of the first and the negated second;
//! - `g_fused = normalize(τ g_img + (1 − τ) g_corr)` from the averages, the fusion's rule.
//!
//! The result is exactly mirror-equivariant (the frame mirrored with its prior gives the mirrored
//! answer) and costs a second backbone pass; the heads on a microcontroller are unchanged.
use crate::model::Model;
use crate::predict::{PredictError, Prediction, angle_deg, predict_features};

/// `M g`: the mirror that a horizontal flip of the frame applies to the output camera frame.
pub fn mirror_x(g: [f64; 3]) -> [f64; 3] {
    [-g[0], g[1], g[2]]
}

/// Flips every row of a planar (CHW) image of `width × height` in place; `input.len()` must be
/// a multiple of `width × height` (any number of channels and images).
pub fn mirror_planar(input: &mut [f32], width: usize) {
    if width == 0 {
        return;
    }
    for row in input.chunks_exact_mut(width) {
        row.reverse();
    }
}

fn normalize(v: [f64; 3]) -> Option<[f64; 3]> {
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    (n.is_finite() && n > 1e-9).then(|| v.map(|c| c / n))
}

fn mean_dir(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    // Opposite unit vectors have no mean direction; keep the first then.
    normalize([a[0] + b[0], a[1] + b[1], a[2] + b[2]]).unwrap_or(a)
}

/// The average of `p` (the frame with its prior) and `q` (the mirrored frame with the mirrored
/// prior, as the model answered it, i.e. still mirrored).
pub fn average(p: &Prediction, q: &Prediction) -> Prediction {
    let g_img = mean_dir(p.g_img, mirror_x(q.g_img));
    let g_corr = mean_dir(p.g_corr, mirror_x(q.g_corr));
    let tau = 0.5 * (p.tau + q.tau);
    let blend = [0, 1, 2].map(|i| tau * g_img[i] + (1.0 - tau) * g_corr[i]);
    let g_fused = normalize(blend).unwrap_or(g_corr);
    Prediction {
        g_fused,
        tau,
        g_corr,
        g_img,
        delta_x_deg: 0.5 * (p.delta_x_deg + q.delta_x_deg),
        delta_y_deg: 0.5 * (p.delta_y_deg - q.delta_y_deg),
        g_prior: p.g_prior,
        prior_to_output_deg: angle_deg(&p.g_prior, &g_fused),
    }
}

/// The heads on the features of a frame (`f`) and of its mirror (`f_mirrored`), averaged.
pub fn predict(
    model: &Model,
    f: &[f32],
    f_mirrored: &[f32],
    g_prior: [f64; 3],
    int8: bool,
) -> Result<Prediction, PredictError> {
    let p = predict_features(model, f, g_prior, int8)?;
    let q = predict_features(model, f_mirrored, mirror_x(g_prior), int8)?;
    Ok(average(&p, &q))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pred(g_img: [f64; 3], g_corr: [f64; 3], tau: f64, dx: f64, dy: f64) -> Prediction {
        let g_prior = [0.0, 0.0, -1.0];
        let g_fused =
            normalize([0, 1, 2].map(|i| tau * g_img[i] + (1.0 - tau) * g_corr[i])).unwrap();
        Prediction {
            g_fused,
            tau,
            g_corr,
            g_img,
            delta_x_deg: dx,
            delta_y_deg: dy,
            g_prior,
            prior_to_output_deg: angle_deg(&g_prior, &g_fused),
        }
    }

    #[test]
    fn mirroring_twice_is_the_identity_and_flips_rows() {
        let orig: Vec<f32> = (0..3 * 4 * 5).map(|v| v as f32).collect();
        let mut x = orig.clone();
        mirror_planar(&mut x, 5);
        assert_eq!(&x[..5], &[4.0, 3.0, 2.0, 1.0, 0.0]);
        assert_eq!(&x[55..], &[59.0, 58.0, 57.0, 56.0, 55.0]);
        mirror_planar(&mut x, 5);
        assert_eq!(x, orig);
    }

    #[test]
    fn a_mirror_consistent_answer_is_kept() {
        // A model that answers the mirrored frame exactly mirrored: the average is its answer.
        let g = normalize([0.3, 0.2, -0.9]).unwrap();
        let c = normalize([0.1, -0.1, -1.0]).unwrap();
        let p = pred(g, c, 0.3, 2.0, -1.5);
        let q = pred(mirror_x(g), mirror_x(c), 0.3, 2.0, 1.5);
        let a = average(&p, &q);
        for (x, y) in a.g_fused.iter().zip(p.g_fused) {
            assert!((x - y).abs() < 1e-12);
        }
        assert!((a.delta_y_deg + 1.5).abs() < 1e-12 && (a.delta_x_deg - 2.0).abs() < 1e-12);
    }

    #[test]
    fn the_average_is_mirror_equivariant() {
        // Swapping the roles (the mirrored frame first) gives the mirrored average.
        let p = pred(
            normalize([0.5, 0.1, -0.8]).unwrap(),
            [0.0, 0.0, -1.0],
            0.2,
            1.0,
            3.0,
        );
        let q = pred(
            normalize([-0.2, 0.3, -0.9]).unwrap(),
            [0.0, 0.6, -0.8],
            0.6,
            -2.0,
            0.5,
        );
        let a = average(&p, &q);
        let b = average(&q, &p);
        for (x, y) in mirror_x(a.g_fused).iter().zip(b.g_fused) {
            assert!((x - y).abs() < 1e-12, "{a:?} {b:?}");
        }
        assert!((a.tau - b.tau).abs() < 1e-12);
        assert!((a.delta_y_deg + b.delta_y_deg).abs() < 1e-12);
        // The averaged image estimate lies between the two on the sphere.
        let (e1, e2) = (
            angle_deg(&a.g_img, &p.g_img),
            angle_deg(&a.g_img, &mirror_x(q.g_img)),
        );
        assert!((e1 - e2).abs() < 1e-9, "{e1} {e2}");
    }
}
