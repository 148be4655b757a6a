//! Test-time augmentation over the symmetries of the backbone's square input: the model run on
//! the frame mirrored and/or turned by quarter turns, each answer mapped back, all averaged.
//!
//! Every such transform of the input is an exact change of camera, so it has an exact effect on
//! gravity. The target camera of the remap ([`crate::backbone::remap`]) has its principal point
//! at the image centre and square pixels, so
//! - a horizontal flip of the input is a mirror of the scene: in the output camera frame
//!   (X right, Y forward, Z up) it negates X, `M = diag(−1, 1, 1)`;
//! - a quarter turn of a square input, `I'(u, v) = I(v, S − 1 − u)` (the content turns
//!   clockwise on screen), is the camera rolled about its optical axis:
//!   `T (X, Y, Z) = (Z, Y, −X)`.
//!
//! Element `(k, m)` of the group shows the model `rot^k(mirror^m(frame))` with the prior
//! `T^k M^m g_prior`; its answers are mapped back by `M^m T^−k`. The image estimate `g_img` is
//! the normalized sum over every element. The prior's side — `g_corr`, `τ` and the residual
//! correction angles — is averaged over the un-turned elements only (the frame and its mirror):
//! the correction head was trained on priors as a hand or a drone holds the camera, and on the
//! shipped model's validation frames averaging it over turned priors too made the fused
//! estimate worse (23.99° → 24.65° with `rot4`). `δx` is the mean, `δy` the mean
//! with the mirrored one negated (`M R_x(a) M = R_x(a)`, `M R_y(b) M = R_y(−b)`), and
//! `g_fused = normalize(τ g_img + (1 − τ) g_corr)` by the fusion's rule.
//!
//! The average is exactly equivariant under the group (the transformed frame with the
//! transformed prior gives the transformed answer). It costs one backbone pass per element; the
//! heads, and what runs on a microcontroller, are unchanged.
//!
//! Which to use (measured with the shipped model, README "Test-time augmentation"): `mirror`
//! for the fused estimate (image-only ≈ 1° better, fused unchanged); `rot4` / `d4` only where the
//! image estimate alone is wanted at arbitrary orientations (≈ 5-6° better on random views),
//! not for the fused estimate of hand-held frames, whose gate was calibrated without it.
use crate::model::Model;
use crate::predict::{PredictError, Prediction, angle_deg, predict_features};

/// Which transforms are averaged.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum Tta {
    /// The frame alone (one backbone pass).
    #[default]
    None,
    /// The frame and its horizontal mirror (2 passes).
    Mirror,
    /// The frame turned by 0, 1, 2 and 3 quarter turns (4 passes).
    Rot4,
    /// Both: the 8 symmetries of the square (8 passes).
    D4,
}

/// One transform: `quarter_turns` after an optional mirror.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Symmetry {
    /// Quarter turns, 0-3.
    pub quarter_turns: u8,
    /// Horizontal mirror first.
    pub mirror: bool,
}

impl Tta {
    /// Its transforms, the identity first.
    pub fn elements(self) -> Vec<Symmetry> {
        let (turns, mirrors): (u8, &[bool]) = match self {
            Tta::None => (1, &[false]),
            Tta::Mirror => (1, &[false, true]),
            Tta::Rot4 => (4, &[false]),
            Tta::D4 => (4, &[false, true]),
        };
        (0..turns)
            .flat_map(|k| {
                mirrors.iter().map(move |&m| Symmetry {
                    quarter_turns: k,
                    mirror: m,
                })
            })
            .collect()
    }
}

/// `M g`: a horizontal flip of the frame in the output camera frame.
pub fn mirror_x(g: [f64; 3]) -> [f64; 3] {
    [-g[0], g[1], g[2]]
}

/// `T g`: one quarter turn of the frame ([`turn_planar`]) in the output camera frame.
pub fn turn(g: [f64; 3]) -> [f64; 3] {
    [g[2], g[1], -g[0]]
}

/// `T⁻¹ g`.
pub fn unturn(g: [f64; 3]) -> [f64; 3] {
    [-g[2], g[1], g[0]]
}

impl Symmetry {
    /// What the transform does to a vector of the frame: `T^k M^m g`.
    pub fn forward(self, g: [f64; 3]) -> [f64; 3] {
        let mut g = if self.mirror { mirror_x(g) } else { g };
        for _ in 0..self.quarter_turns {
            g = turn(g);
        }
        g
    }

    /// Back to the frame: `M^m T^−k g`.
    pub fn back(self, mut g: [f64; 3]) -> [f64; 3] {
        for _ in 0..self.quarter_turns {
            g = unturn(g);
        }
        if self.mirror { mirror_x(g) } else { g }
    }

    /// The transformed planar (CHW) input of `side × side` per channel.
    pub fn apply(self, input: &[f32], side: usize) -> Vec<f32> {
        let mut out = input.to_vec();
        if self.mirror {
            mirror_planar(&mut out, side);
        }
        for _ in 0..self.quarter_turns {
            out = turn_planar(&out, side);
        }
        out
    }
}

/// Flips every row of a planar (CHW) image of width `width` in place.
pub fn mirror_planar(input: &mut [f32], width: usize) {
    if width == 0 {
        return;
    }
    for row in input.chunks_exact_mut(width) {
        row.reverse();
    }
}

/// One quarter turn of each `side × side` plane: `out(u, v) = in(v, S − 1 − u)` (`u` column,
/// `v` row).
pub fn turn_planar(input: &[f32], side: usize) -> Vec<f32> {
    let plane = side * side;
    let mut out = vec![0.0; input.len()];
    if plane == 0 {
        return out;
    }
    for (src, dst) in input.chunks_exact(plane).zip(out.chunks_exact_mut(plane)) {
        for v in 0..side {
            for u in 0..side {
                dst[v * side + u] = src[(side - 1 - u) * side + v];
            }
        }
    }
    out
}

fn normalize(v: [f64; 3]) -> Option<[f64; 3]> {
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    (n.is_finite() && n > 1e-9).then(|| v.map(|c| c / n))
}

fn mean_dir(vs: &[[f64; 3]]) -> [f64; 3] {
    let s = vs
        .iter()
        .fold([0.0; 3], |a, v| [a[0] + v[0], a[1] + v[1], a[2] + v[2]]);
    // Unit vectors that cancel have no mean direction; keep the first then.
    normalize(s).unwrap_or(vs[0])
}

/// The average of the answers `answers[i]` of the model on element `elements[i]` (as the model
/// gave them, in the transformed frame); `g_prior` is the frame's own prior. `elements[0]` must
/// be the identity. `g_img` is averaged over every element; the prior's side — `g_corr`, `τ`,
/// `δ` — over the un-turned ones only.
pub fn average(g_prior: [f64; 3], elements: &[Symmetry], answers: &[Prediction]) -> Prediction {
    if let [only] = answers {
        // The identity alone: the model's own answer, bit for bit.
        return only.clone();
    }
    let pairs: Vec<(&Symmetry, &Prediction)> = elements.iter().zip(answers).collect();
    let unturned: Vec<(&Symmetry, &Prediction)> = pairs
        .iter()
        .copied()
        .filter(|(e, _)| e.quarter_turns == 0)
        .collect();
    let imgs: Vec<[f64; 3]> = pairs.iter().map(|(e, p)| e.back(p.g_img)).collect();
    let g_img = mean_dir(&imgs);
    let spread = imgs.iter().map(|g| angle_deg(g, &g_img)).sum::<f64>() / imgs.len() as f64;
    let g_corr = mean_dir(
        &unturned
            .iter()
            .map(|(e, p)| e.back(p.g_corr))
            .collect::<Vec<_>>(),
    );
    let n = unturned.len() as f64;
    let tau = unturned.iter().map(|(_, p)| p.tau).sum::<f64>() / n;
    let dx = unturned.iter().map(|(_, p)| p.delta_x_deg).sum::<f64>() / n;
    let dy = unturned
        .iter()
        .map(|(e, p)| {
            if e.mirror {
                -p.delta_y_deg
            } else {
                p.delta_y_deg
            }
        })
        .sum::<f64>()
        / n;
    let prior = normalize(g_prior).unwrap_or(answers[0].g_prior);
    let spread = (elements.len() > 1).then_some(spread);
    fused(prior, g_img, g_corr, tau, [dx, dy], spread)
}

/// A prediction from its parts, `g_fused` by the fusion's rule.
fn fused(
    g_prior: [f64; 3],
    g_img: [f64; 3],
    g_corr: [f64; 3],
    tau: f64,
    delta_deg: [f64; 2],
    img_spread_deg: Option<f64>,
) -> Prediction {
    let blend = [0, 1, 2].map(|i| tau * g_img[i] + (1.0 - tau) * g_corr[i]);
    let g_fused = normalize(blend).unwrap_or(g_corr);
    Prediction {
        g_fused,
        tau,
        g_corr,
        g_img,
        delta_x_deg: delta_deg[0],
        delta_y_deg: delta_deg[1],
        g_prior,
        prior_to_output_deg: angle_deg(&g_prior, &g_fused),
        img_spread_deg,
    }
}

/// Whether `tta` can run on a backbone input of `width × height` (turns need a square).
pub fn check_input(tta: Tta, width: usize, height: usize) -> Result<(), PredictError> {
    if matches!(tta, Tta::Rot4 | Tta::D4) && width != height {
        return Err(PredictError::Camera(format!(
            "test-time augmentation {tta:?} turns the backbone input, which must be square (it \
             is {width}×{height})"
        )));
    }
    Ok(())
}

/// Runs the backbone on one normalized planar input.
pub type FeatureFn<'a> = dyn Fn(&[f32]) -> Result<Vec<f32>, PredictError> + 'a;

/// The model on a frame's normalized planar input (`side × side`) under `tta`; `features`
/// runs the backbone on one input.
pub fn predict(
    model: &Model,
    input: &[f32],
    side: usize,
    g_prior: [f64; 3],
    int8: &[bool],
    tta: Tta,
    features: &FeatureFn<'_>,
) -> Result<Vec<Prediction>, PredictError> {
    let elements = tta.elements();
    let feats = elements
        .iter()
        .map(|e| {
            if *e == elements[0] {
                features(input)
            } else {
                features(&e.apply(input, side))
            }
        })
        .collect::<Result<Vec<_>, _>>()?;
    int8.iter()
        .map(|&q| {
            let answers = elements
                .iter()
                .zip(&feats)
                .map(|(e, f)| predict_features(model, f, e.forward(g_prior), q))
                .collect::<Result<Vec<_>, _>>()?;
            Ok(average(g_prior, &elements, &answers))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pred(g_img: [f64; 3], g_corr: [f64; 3], tau: f64, dx: f64, dy: f64) -> Prediction {
        fused([0.0, 0.0, -1.0], g_img, g_corr, tau, [dx, dy], None)
    }

    fn sample() -> Prediction {
        pred(
            normalize([0.5, 0.1, -0.8]).unwrap(),
            [0.0, 0.0, -1.0],
            0.2,
            1.0,
            3.0,
        )
    }

    fn close(a: [f64; 3], b: [f64; 3]) -> bool {
        (0..3).all(|i| (a[i] - b[i]).abs() < 1e-12)
    }

    #[test]
    fn image_transforms_are_the_group_of_the_square() {
        let orig: Vec<f32> = (0..3 * 5 * 5).map(|v| v as f32).collect();
        let mut x = orig.clone();
        mirror_planar(&mut x, 5);
        assert_eq!(&x[..5], &[4.0, 3.0, 2.0, 1.0, 0.0]);
        mirror_planar(&mut x, 5);
        assert_eq!(x, orig);
        // A quarter turn: the left column, read bottom to top, becomes the top row.
        let t = turn_planar(&orig, 5);
        assert_eq!(&t[..5], &[20.0, 15.0, 10.0, 5.0, 0.0]);
        let t4 = (0..4).fold(orig.clone(), |a, _| turn_planar(&a, 5));
        assert_eq!(t4, orig);
        assert_eq!(Tta::D4.elements().len(), 8);
        assert_eq!(Tta::Rot4.elements().len(), 4);
        for tta in [Tta::None, Tta::Mirror, Tta::Rot4, Tta::D4] {
            let e = tta.elements();
            assert_eq!(
                e[0],
                Symmetry {
                    quarter_turns: 0,
                    mirror: false
                }
            );
        }
    }

    #[test]
    fn a_quarter_turn_rolls_the_camera() {
        // The top-centre pixel's ray, CV frame (x right, y down, z forward) (0, −1, 1), is
        // (0, 1, 1) in the output frame (X right, Y forward, Z up): up and forward. After a
        // quarter turn that content sits at the right-centre pixel, CV ray (1, 0, 1), output
        // (1, 1, 0): T must map the one to the other.
        assert!(close(turn([0.0, 1.0, 1.0]), [1.0, 1.0, 0.0]));
        let g = [0.3, -0.2, -0.9];
        assert!(close(unturn(turn(g)), g));
        for e in Tta::D4.elements() {
            assert!(close(e.back(e.forward(g)), g), "{e:?}");
        }
    }

    #[test]
    fn turning_pixels_and_vectors_agree() {
        // A bright pixel in the top-centre of a 5×5 image, turned once, is at the right centre,
        // matching the ray mapping of `a_quarter_turn_rolls_the_camera`.
        let mut img = vec![0.0f32; 25];
        img[2] = 1.0;
        let t = turn_planar(&img, 5);
        assert_eq!(t.iter().position(|v| *v == 1.0), Some(2 * 5 + 4));
    }

    #[test]
    fn a_consistent_model_is_kept_and_the_average_is_equivariant() {
        let g = normalize([0.3, 0.2, -0.9]).unwrap();
        let c = normalize([0.1, -0.1, -1.0]).unwrap();
        let prior = [0.0, 0.0, -1.0];
        let elements = Tta::D4.elements();
        // A model whose answers transform exactly with the frame: the average is its answer.
        let answers: Vec<Prediction> = elements
            .iter()
            .map(|e| {
                let dy = if e.mirror { 1.5 } else { -1.5 };
                pred(e.forward(g), e.forward(c), 0.3, 2.0, dy)
            })
            .collect();
        let a = average(prior, &elements, &answers);
        let p = &answers[0];
        assert!(close(a.g_fused, p.g_fused) && close(a.g_img, g) && close(a.g_corr, c));
        assert!(a.img_spread_deg.unwrap() < 1e-6, "{a:?}");
        assert!((a.delta_y_deg + 1.5).abs() < 1e-12 && (a.delta_x_deg - 2.0).abs() < 1e-12);
        // Mirror pair, roles swapped (the mirrored frame first): the mirrored average.
        let m = Tta::Mirror.elements();
        let p = sample();
        let q = pred(
            normalize([-0.2, 0.3, -0.9]).unwrap(),
            [0.0, 0.6, -0.8],
            0.6,
            -2.0,
            0.5,
        );
        let theta = angle_deg(&p.g_img, &mirror_x(q.g_img));
        let a = average(prior, &m, &[p.clone(), q.clone()]);
        let b = average(prior, &m, &[q, p]);
        assert!(close(mirror_x(a.g_fused), b.g_fused), "{a:?} {b:?}");
        assert!((a.tau - b.tau).abs() < 1e-12 && (a.delta_y_deg + b.delta_y_deg).abs() < 1e-12);
        // Two estimates at angle θ: each is θ/2 from their mean.
        assert!(
            (a.img_spread_deg.unwrap() - theta / 2.0).abs() < 1e-9,
            "{a:?}"
        );
    }

    #[test]
    fn no_augmentation_is_the_answer_itself() {
        let p = sample();
        let a = average(
            [0.0, 0.0, -2.0],
            &Tta::None.elements(),
            std::slice::from_ref(&p),
        );
        assert_eq!(a, p);
    }

    #[test]
    fn turns_need_a_square_input() {
        assert!(check_input(Tta::Mirror, 224, 160).is_ok());
        assert!(check_input(Tta::D4, 224, 224).is_ok());
        let e = check_input(Tta::Rot4, 224, 160).unwrap_err().to_string();
        assert!(e.contains("square") && e.contains("224×160"), "{e}");
    }
}
