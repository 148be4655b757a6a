//! Gate calibration on held-out scenes (the remedy for an over-trusted image branch).
//!
//! Fusion trained on the training scenes learns that the image is right there; on unseen scenes
//! it is not, and naive fusion ended worse than the prior. After training, three scalars are fit
//! on the **validation split** (scenes never trained on):
//! `h₁,₂ ← s_δ · h₁,₂` (shrinks the residual rotation; `s_δ = 0` gives `g_corr = g_prior`) and
//! `h₃ ← s_τ · h₃ + b_τ` (temperature and bias of the τ logit). The grid search picks the
//! lowest mean fused validation error among the settings that are **not worse than the prior in
//! any prior-error bin below [`GOOD_PRIOR_DEG`]**; [`GateCalibration::PRIOR_ONLY`] (`s_δ = 0,
//! s_τ = 0, b_τ = −30`: the prior itself, whatever the logits) ends the grid, so a feasible
//! setting always exists. All three fold exactly into the last
//! correction layer (rows scaled, bias shifted), so the exported blob needs nothing new.
//!
//! "Not worse" is judged with a margin for the scenes that were not seen: a bin's mean
//! difference `D = mean(fused − prior)` must satisfy `D + z·SE ≤ slack`, where `SE` is the
//! standard error of `D` clustered by scene (frames of one panorama are not independent; a new
//! scene is a new draw of the scene effect) and `z` = [`MARGIN_Z`] (one-sided 95 %). A setting
//! that beats the prior on the validation scenes by less than their scene-to-scene spread is
//! refused. (Without the margin, a model whose fit came out 0.02° under the prior in the 0-10°
//! bin on validation was 0.7° over it on the test scenes.) The prior itself has `D = SE = 0`
//! and stays feasible. With fewer than two scenes in a bin there is no spread to measure and the
//! margin is 0.

use crate::data::Frames;
use crate::metrics::{RawOutputs, score};
use gravcal_host::heads_blob::HeadsWeights;
use gravcal_nostd::blob::LayerId;

/// Prior errors below this are "good priors" where fusion must not lose to the prior, degrees.
pub const GOOD_PRIOR_DEG: f64 = 20.0;
/// Slack of that constraint, degrees (float noise of an exact fallback).
pub const SLACK_DEG: f64 = 1e-3;
/// One-sided normal quantile of the scene-clustered margin (95 %).
pub const MARGIN_Z: f64 = 1.645;

/// The three scalars; [`GateCalibration::IDENTITY`] changes nothing.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GateCalibration {
    /// `s_δ`.
    pub delta_scale: f32,
    /// `s_τ`.
    pub tau_scale: f32,
    /// `b_τ`.
    pub tau_bias: f32,
}

impl Default for GateCalibration {
    fn default() -> Self {
        Self::IDENTITY
    }
}

impl GateCalibration {
    /// No change.
    pub const IDENTITY: GateCalibration = GateCalibration {
        delta_scale: 1.0,
        tau_scale: 1.0,
        tau_bias: 0.0,
    };
    /// The prior itself: no correction, the gate shut whatever the logits (`τ = σ(−30)`).
    pub const PRIOR_ONLY: GateCalibration = GateCalibration {
        delta_scale: 0.0,
        tau_scale: 0.0,
        tau_bias: -30.0,
    };

    /// Applied to raw correction-head outputs.
    pub fn apply(&self, h: [f32; 3]) -> [f32; 3] {
        [
            h[0] * self.delta_scale,
            h[1] * self.delta_scale,
            h[2] * self.tau_scale + self.tau_bias,
        ]
    }

    /// `self`, then `next` on its result, as one setting: `next.apply(self.apply(h))` for
    /// every `h` (a re-calibration of weights that already have `self` folded in).
    pub fn then(&self, next: &GateCalibration) -> GateCalibration {
        GateCalibration {
            delta_scale: self.delta_scale * next.delta_scale,
            tau_scale: self.tau_scale * next.tau_scale,
            tau_bias: self.tau_bias * next.tau_scale + next.tau_bias,
        }
    }

    /// Folded into `Corr2` of blob-layout weights.
    pub fn fold(&self, w: &HeadsWeights) -> HeadsWeights {
        let mut w = w.clone();
        let i = LayerId::Corr2 as usize;
        let k = w.dims.corr_hidden;
        for (row, s) in [
            (0, self.delta_scale),
            (1, self.delta_scale),
            (2, self.tau_scale),
        ] {
            w.weights[i][row * k..(row + 1) * k]
                .iter_mut()
                .for_each(|v| *v *= s);
            w.bias[i][row] *= s;
        }
        w.bias[i][2] += self.tau_bias;
        w
    }
}

/// The good-prior constraint in one prior-error bin, for the chosen setting.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct BinMargin {
    /// Bin label, degrees of prior error.
    pub bin: String,
    /// Frames in the bin.
    pub n: usize,
    /// Scenes with frames in the bin.
    pub scenes: usize,
    /// Mean of `fused − prior`, degrees.
    pub mean_diff_deg: f64,
    /// `mean_diff_deg + z·SE` (scene-clustered), degrees; feasible when `≤ SLACK_DEG`.
    pub upper_deg: f64,
}

/// The result of a calibration search.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct CalibrationFit {
    /// Chosen setting.
    pub chosen: GateCalibration,
    /// Mean fused validation error before, degrees.
    pub before_mean_deg: f64,
    /// After.
    pub after_mean_deg: f64,
    /// Whether the uncalibrated model met the good-prior constraint.
    pub identity_feasible: bool,
    /// The good-prior bins of the chosen setting (empty when no search ran).
    pub good_prior_bins: Vec<BinMargin>,
    /// The rule checked leave-one-scene-out on the validation scenes (`None` when no search
    /// ran or there are fewer than 3 scenes).
    pub out_of_scene: Option<OutOfScene>,
}

/// Scene-clustered upper bound of the mean of `diff` over the frames `in_bin`:
/// `(D, D + z·SE, frames, scenes)` ([`gravcal_host::stats::clustered_mean`]; SE 0 with one
/// scene), all zero for an empty bin.
pub fn clustered_upper(
    diff: &[f64],
    in_bin: &[bool],
    scene: &[usize],
    z: f64,
) -> (f64, f64, usize, usize) {
    let idx: Vec<usize> = (0..diff.len()).filter(|&i| in_bin[i]).collect();
    let v: Vec<f64> = idx.iter().map(|&i| diff[i]).collect();
    let g: Vec<usize> = idx.iter().map(|&i| scene[i]).collect();
    match gravcal_host::stats::clustered_mean(&v, &g) {
        Some(c) => (c.mean, c.mean + z * c.se.unwrap_or(0.0), c.n, c.groups),
        None => (0.0, 0.0, 0, 0),
    }
}

/// The good-prior bins of `cal`, and its mean fused error.
fn evaluate(
    frames: &Frames,
    raw: &RawOutputs,
    cal: &GateCalibration,
    scene: &[usize],
    z: f64,
) -> (Vec<BinMargin>, f64) {
    let s = score(frames, raw, cal);
    let diff: Vec<f64> = s.fused.iter().zip(&s.prior).map(|(f, p)| f - p).collect();
    let bins = crate::metrics::PRIOR_ERR_BINS
        .iter()
        .filter(|(_, hi)| *hi <= GOOD_PRIOR_DEG)
        .filter_map(|&(lo, hi)| {
            let in_bin: Vec<bool> = s.prior.iter().map(|&p| p >= lo && p < hi).collect();
            let (d, upper, n, g) = clustered_upper(&diff, &in_bin, scene, z);
            (n > 0).then(|| BinMargin {
                bin: format!("{lo:.0}-{hi:.0}"),
                n,
                scenes: g,
                mean_diff_deg: d,
                upper_deg: upper,
            })
        })
        .collect();
    (bins, crate::metrics::mean(&s.fused))
}

fn feasible(bins: &[BinMargin]) -> bool {
    bins.iter().all(|b| b.upper_deg <= SLACK_DEG)
}

/// The settings [`fit`] tries after the identity, in the order it tries them (the first of
/// equal means wins): `s_δ` ∈ {1, ½, 0} × `s_τ` ∈ {1, ½, 2} × `b_τ` ∈ {−8, −7.5, …, 4} ∪ {−30},
/// then [`GateCalibration::PRIOR_ONLY`] (feasible even where the τ logits are so large that
/// `b_τ = −30` does not close the gate).
fn grid() -> impl Iterator<Item = GateCalibration> {
    let biases = (-16..=8).map(|b| b as f32 * 0.5).chain([-30.0f32]);
    [1.0f32, 0.5, 0.0]
        .into_iter()
        .flat_map(move |delta_scale| {
            let biases = biases.clone();
            [1.0f32, 0.5, 2.0].into_iter().flat_map(move |tau_scale| {
                biases.clone().map(move |tau_bias| GateCalibration {
                    delta_scale,
                    tau_scale,
                    tau_bias,
                })
            })
        })
        .chain([GateCalibration::PRIOR_ONLY])
}

/// Grid search on validation frames (see the module docs).
pub fn fit(frames: &Frames, raw: &RawOutputs) -> CalibrationFit {
    fit_with_margin(frames, raw, MARGIN_Z)
}

/// [`fit`] with the margin's normal quantile `z` (0: no margin, the mean alone).
pub fn fit_with_margin(frames: &Frames, raw: &RawOutputs, z: f64) -> CalibrationFit {
    let (scene, _) = frames.scene_ids();
    let identity = evaluate(frames, raw, &GateCalibration::IDENTITY, &scene, z);
    let identity_feasible = feasible(&identity.0);
    let before = identity.1;
    let mut best = (
        if identity_feasible {
            before
        } else {
            f64::INFINITY
        },
        GateCalibration::IDENTITY,
        identity.0,
    );
    for cal in grid() {
        let (bins, m) = evaluate(frames, raw, &cal, &scene, z);
        // The prior itself is feasible by definition (`D = SE = 0` in exact arithmetic; float
        // noise of a few 1e-5° times a very large `z` must not rule it out).
        if (feasible(&bins) || cal == GateCalibration::PRIOR_ONLY) && m < best.0 {
            best = (m, cal, bins);
        }
    }
    CalibrationFit {
        chosen: best.1,
        before_mean_deg: before,
        after_mean_deg: best.0,
        identity_feasible,
        good_prior_bins: best.2,
        out_of_scene: None,
    }
}

/// One prior-error bin of [`OutOfScene`].
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct OutOfSceneBin {
    /// Bin label, degrees of prior error.
    pub bin: String,
    /// Frames.
    pub n: usize,
    /// Mean prior error, degrees.
    pub prior: f64,
    /// Mean fused error, degrees.
    pub fused: f64,
}

/// How the calibration rule does on scenes it was not fitted on: for every validation scene,
/// the setting [`fit`] chooses on the other scenes, scored on that scene; all scenes pooled.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct OutOfScene {
    /// Scenes (folds).
    pub scenes: usize,
    /// Mean fused error over all frames, degrees.
    pub fused_mean_deg: f64,
    /// Mean prior error, degrees.
    pub prior_mean_deg: f64,
    /// Folds whose fit switched the δ correction on (`s_δ > 0`).
    pub folds_with_delta: usize,
    /// Per prior-error bin.
    pub bins: Vec<OutOfSceneBin>,
}

/// The frames `idx` (labels and sessions only) and their raw outputs.
fn select(frames: &Frames, raw: &RawOutputs, idx: &[usize]) -> (Frames, RawOutputs) {
    let pick3 = |v: &[f32]| -> Vec<f32> {
        idx.iter()
            .flat_map(|&i| v[3 * i..3 * i + 3].iter().copied())
            .collect()
    };
    let f = Frames {
        c: 0,
        features: Vec::new(),
        prior: pick3(&frames.prior),
        gt: pick3(&frames.gt),
        tau_star: idx.iter().map(|&i| frames.tau_star[i]).collect(),
        prior_err_deg: idx.iter().map(|&i| frames.prior_err_deg[i]).collect(),
        nongravity: idx.iter().map(|&i| frames.nongravity[i]).collect(),
        session: idx.iter().map(|&i| frames.session[i].clone()).collect(),
    };
    let r = RawOutputs {
        corr_logits: idx.iter().map(|&i| raw.corr_logits[i]).collect(),
        img_raw: idx.iter().map(|&i| raw.img_raw[i]).collect(),
        ..Default::default()
    };
    (f, r)
}

/// Leave-one-scene-out check of [`fit_with_margin`] at margin `z` (see [`OutOfScene`]); `None`
/// with fewer than 3 scenes.
pub fn out_of_scene(frames: &Frames, raw: &RawOutputs, z: f64) -> Option<OutOfScene> {
    let (scene, n_scenes) = frames.scene_ids();
    if n_scenes < 3 {
        return None;
    }
    let mut pooled = crate::metrics::Scores::default();
    let mut folds_with_delta = 0;
    for held in 0..n_scenes {
        let (rest, out): (Vec<usize>, Vec<usize>) =
            (0..frames.len()).partition(|&i| scene[i] != held);
        let (fr, rr) = select(frames, raw, &rest);
        let cal = fit_with_margin(&fr, &rr, z).chosen;
        folds_with_delta += usize::from(cal.delta_scale > 0.0);
        let (fo, ro) = select(frames, raw, &out);
        let s = score(&fo, &ro, &cal);
        pooled.fused.extend(s.fused);
        pooled.imu_only.extend(s.imu_only);
        pooled.image_only.extend(s.image_only);
        pooled.prior.extend(s.prior);
        pooled.tau.extend(s.tau);
        pooled.failed += s.failed;
    }
    Some(OutOfScene {
        scenes: n_scenes,
        fused_mean_deg: crate::metrics::mean(&pooled.fused),
        prior_mean_deg: crate::metrics::mean(&pooled.prior),
        folds_with_delta,
        bins: pooled
            .bins()
            .into_iter()
            .map(|b| OutOfSceneBin {
                bin: b.bin,
                n: b.n,
                prior: b.prior,
                fused: b.fused,
            })
            .collect(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Blob-layout weights with C = 2 and hidden widths 1, 2, 1 (Corr2 is 3 × 2).
    fn tiny_weights(weights: [Vec<f32>; 6], bias: [Vec<f32>; 6]) -> HeadsWeights {
        HeadsWeights {
            dims: gravcal_nostd::blob::Dims {
                features: 2,
                prior_hidden: 1,
                corr_hidden: 2,
                img_hidden: 1,
            },
            weights,
            bias,
        }
    }

    #[test]
    fn then_is_applying_one_setting_after_the_other_and_folds_the_same() {
        let a = GateCalibration {
            delta_scale: 0.5,
            tau_scale: 2.0,
            tau_bias: -1.5,
        };
        let b = GateCalibration {
            delta_scale: 0.5,
            tau_scale: 0.5,
            tau_bias: 3.0,
        };
        let h = [0.7f32, -1.3, 2.25];
        assert_eq!(a.then(&b).apply(h), b.apply(a.apply(h)));
        assert_eq!(GateCalibration::IDENTITY.then(&a), a);
        assert_eq!(a.then(&GateCalibration::IDENTITY), a);
        let w = tiny_weights(
            std::array::from_fn(|l| (0..6).map(|k| 0.1 * (k + l) as f32).collect()),
            std::array::from_fn(|l| vec![0.3, -0.2 * l as f32, 0.05]),
        );
        let (once, twice) = (a.then(&b).fold(&w), b.fold(&a.fold(&w)));
        let i = LayerId::Corr2 as usize;
        for (x, y) in once.weights[i].iter().zip(&twice.weights[i]) {
            assert!((x - y).abs() < 1e-6, "{x} {y}");
        }
        for (x, y) in once.bias[i].iter().zip(&twice.bias[i]) {
            assert!((x - y).abs() < 1e-6, "{x} {y}");
        }
    }

    #[test]
    fn clustered_margin_is_zero_for_an_exact_fallback_and_grows_with_scene_spread() {
        let scene = [0, 0, 1, 1, 2, 2];
        let all = [true; 6];
        let (d, u, n, g) = clustered_upper(&[0.0; 6], &all, &scene, MARGIN_Z);
        assert_eq!((d, u, n, g), (0.0, 0.0, 6, 3));
        // Mean -0.1 everywhere: no spread, the bound is the mean.
        let (d, u, _, _) = clustered_upper(&[-0.1; 6], &all, &scene, MARGIN_Z);
        assert!((d + 0.1).abs() < 1e-12 && (u - d).abs() < 1e-12);
        // Same mean, but one scene much worse than the others: refused.
        let diff = [-1.0, -1.0, -1.0, -1.0, 1.7, 1.7];
        let (d, u, _, _) = clustered_upper(&diff, &all, &scene, MARGIN_Z);
        assert!((d + 0.1).abs() < 1e-12, "{d}");
        // SE² = 3/2 · ((-2+0.2)² + (-2+0.2)² + (3.4+0.2)²) / 36 = 0.81.
        assert!((u - (d + MARGIN_Z * 0.9)).abs() < 1e-9, "{u}");
        assert!(u > SLACK_DEG);
    }

    #[test]
    fn clustered_margin_uses_only_the_bin_and_needs_two_scenes() {
        let scene = [0, 0, 1, 1];
        let diff = [-0.5, -0.5, 9.0, 9.0];
        let in_bin = [true, true, false, false];
        let (d, u, n, g) = clustered_upper(&diff, &in_bin, &scene, MARGIN_Z);
        assert_eq!((n, g), (2, 1));
        assert_eq!((d, u), (-0.5, -0.5));
        assert_eq!(
            clustered_upper(&diff, &[false; 4], &scene, MARGIN_Z),
            (0.0, 0.0, 0, 0)
        );
    }

    /// Five scenes of good priors (5-8° off); the image is exact in four and 20° off in the
    /// fifth, beyond the prior. Opening the gate wins on average and loses badly in one scene.
    fn one_bad_scene() -> (Frames, RawOutputs) {
        let mut f = Frames::default();
        let mut r = RawOutputs::default();
        for scene in 0..5 {
            for k in 0..40 {
                let a = (5.0f64 + (k % 4) as f64).to_radians();
                let prior = [a.sin() as f32, 0.0, -(a.cos() as f32)];
                f.prior.extend(prior);
                f.gt.extend([0.0, 0.0, -1.0]);
                f.prior_err_deg.push(a.to_degrees());
                f.tau_star.push(0.0);
                f.nongravity.push(0.0);
                f.session.push(format!("scene{scene}-s{k}"));
                r.corr_logits.push([0.0, 0.0, 0.0]);
                let bad = 20f32.to_radians();
                r.img_raw.push(if scene == 4 {
                    [bad.sin(), 0.0, -bad.cos()]
                } else {
                    [0.0, 0.0, -1.0]
                });
            }
        }
        (f, r)
    }

    #[test]
    fn the_margin_refuses_a_gate_that_only_wins_on_average() {
        let (f, r) = one_bad_scene();
        assert_eq!(f.scene_ids().1, 5);
        let loose = fit_with_margin(&f, &r, 0.0);
        let safe = fit(&f, &r);
        // Without a margin some gate opening passes (mean over scenes below the prior)...
        assert!(loose.chosen.tau_bias > -30.0, "{:?}", loose.chosen);
        assert!(loose.good_prior_bins[0].mean_diff_deg < 0.0);
        // ...with it, the scene-to-scene spread rules every opening out: the prior itself.
        assert!(
            safe.after_mean_deg > loose.after_mean_deg,
            "{safe:?} vs {loose:?}"
        );
        let b = &safe.good_prior_bins[0];
        assert!(b.upper_deg <= SLACK_DEG, "{b:?}");
        assert_eq!((b.n, b.scenes), (200, 5));
        let prior_mean = crate::metrics::mean(&f.prior_err_deg);
        assert!((safe.after_mean_deg - prior_mean).abs() < 0.01, "{safe:?}");
    }

    #[test]
    fn out_of_scene_check_scores_every_frame_once_on_a_fit_without_its_scene() {
        let (f, r) = one_bad_scene();
        let o = out_of_scene(&f, &r, MARGIN_Z).unwrap();
        assert_eq!(o.scenes, 5);
        assert_eq!(o.bins.iter().map(|b| b.n).sum::<usize>(), f.len());
        assert!((o.prior_mean_deg - crate::metrics::mean(&f.prior_err_deg)).abs() < 1e-9);
        // Holding out the bad scene leaves four consistent ones: that fold opens the gate, and
        // the held-out bad scene then pays for it, so pooled it is worse than the prior.
        assert!(o.fused_mean_deg > o.prior_mean_deg, "{o:?}");
        // Fewer than three scenes: no check.
        let two: Vec<usize> = (0..80).collect();
        let (f2, r2) = select(&f, &r, &two);
        assert!(out_of_scene(&f2, &r2, MARGIN_Z).is_none());
    }

    #[test]
    fn margin_zero_is_the_earlier_rule_on_bin_means() {
        let (f, r) = one_bad_scene();
        // The rule before the margin: per good-prior bin, mean fused <= mean prior + slack.
        let mut best = (f64::INFINITY, GateCalibration::IDENTITY);
        for cal in std::iter::once(GateCalibration::IDENTITY).chain(grid()) {
            let s = score(&f, &r, &cal);
            let ok = s
                .bins()
                .iter()
                .zip(crate::metrics::PRIOR_ERR_BINS)
                .filter(|(b, (_, hi))| *hi <= GOOD_PRIOR_DEG && b.n > 0)
                .all(|(b, _)| b.fused <= b.prior + SLACK_DEG);
            let m = crate::metrics::mean(&s.fused);
            if ok && m < best.0 {
                best = (m, cal);
            }
        }
        let z0 = fit_with_margin(&f, &r, 0.0);
        assert_eq!(z0.chosen, best.1);
        assert!((z0.after_mean_deg - best.0).abs() < 1e-12);
    }

    #[test]
    fn saturated_logits_still_get_a_feasible_setting_the_prior_itself() {
        // Every frame's image estimate is 90° off and its τ logit so large that no bias of the
        // grid closes the gate: only the prior itself is not worse than the prior.
        let (mut f, mut r) = one_bad_scene();
        for i in 0..f.len() {
            r.corr_logits[i] = [500.0, -500.0, 1.0e4];
            r.img_raw[i] = [1.0, 0.0, 0.0];
        }
        f.tau_star.iter_mut().for_each(|t| *t = 0.0);
        let fit = fit(&f, &r);
        assert!(!fit.identity_feasible);
        assert_eq!(fit.chosen, GateCalibration::PRIOR_ONLY);
        let prior_mean = crate::metrics::mean(&f.prior_err_deg);
        assert!(fit.after_mean_deg.is_finite());
        assert!((fit.after_mean_deg - prior_mean).abs() < 1e-3, "{fit:?}");
        // Folded into the weights it is exactly that: δ and τ rows zero, the τ bias −30.
        let w = tiny_weights(
            std::array::from_fn(|_| vec![0.7; 6]),
            std::array::from_fn(|_| vec![0.3; 3]),
        );
        let folded = GateCalibration::PRIOR_ONLY.fold(&w);
        let i = LayerId::Corr2 as usize;
        assert!(folded.weights[i].iter().all(|&v| v == 0.0));
        assert_eq!(folded.bias[i], vec![0.0, 0.0, -30.0]);
    }
}
