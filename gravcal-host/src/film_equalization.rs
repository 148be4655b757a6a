//! Cross-layer equalization of the FiLM output and the correction head's first layer, so that
//! one per-tensor int8 scale fits every channel of `f̃`.
//!
//! The int8 heads quantize each layer's input with one scale (`gravcal_nostd::heads`). For
//! `Corr1` that input is the FiLM-ed feature `f̃ = γ ⊙ f + β`, whose range is set by a few
//! channels (about 51 in the default model, most channels below a tenth of that): those few
//! channels leave the others a handful of int8 steps. Equalization (Nagel et al., "Data-Free
//! Quantization Through Weight Equalization and Bias Correction", ICCV 2019) rescales channel
//! `j` by `1 / c_j` and the weight column that reads it by `c_j`:
//!
//! ```text
//! Corr1(f̃) = W f̃ + b = (W diag(c)) (diag(1/c) f̃) + b,   diag(1/c) f̃ = (γ/c) ⊙ f + β/c
//! ```
//!
//! `γ` and `β` are rows `j` and `C + j` of the PriorMLP's last layer (`Prior2`), so dividing
//! those rows (weights and bias) by `c_j` produces the rescaled `f̃` directly. In exact
//! arithmetic the heads compute the same function; only the int8 rounding changes. `Prior2`'s
//! int8 values do not change at all (its weight scales are per row), `Corr1`'s columns trade
//! input resolution for weight resolution.
//!
//! The factors are `c_j = (r_j / r̃)^α`, with `r_j` the range of channel `j` on calibration
//! frames and `r̃` the median range: `α = 0` is no equalization, `α = 1` gives every channel
//! the median range. [`choose`] picks `α` from [`ALPHAS`] by the int8-vs-f32 angular
//! difference of the fused estimate on the calibration frames (training frames: no validation
//! or test frame takes part).

use crate::heads_blob::{BlobBuildError, HeadsWeights};
use gravcal_nostd::blob::{HeadsBlob, LayerId, MAX_FEATURES, MAX_HIDDEN};
use gravcal_nostd::fusion::estimate;
use gravcal_nostd::geometry::{UnitVec3, angle_deg};
use gravcal_nostd::heads::{self, Features, Scratch};

/// Exponents tried by [`choose`].
pub const ALPHAS: [f32; 6] = [0.0, 0.25, 0.5, 0.625, 0.75, 1.0];

/// Factors are clamped to `[1/MAX_FACTOR, MAX_FACTOR]` (dead channels, range 0, get 1).
pub const MAX_FACTOR: f32 = 64.0;

type Samples = [(UnitVec3, Vec<f32>)];

fn scratch() -> Box<Scratch<MAX_FEATURES, MAX_HIDDEN>> {
    Box::new(Scratch::new())
}

/// Per-channel `max |f̃_j|` over `(prior, features)` samples, through the f32 heads.
pub fn film_ranges(w: &HeadsWeights, samples: &Samples) -> Result<Vec<f32>, BlobBuildError> {
    let bytes = w.to_f32_blob()?;
    let blob = HeadsBlob::parse(&bytes)?;
    let mut s = scratch();
    let mut r = vec![0.0f32; w.dims.features];
    for (g, f) in samples {
        heads::infer_observed(&blob, g, Features::F32(f), &mut s, &mut |id, x| {
            if id == LayerId::Corr1 {
                for (m, v) in r.iter_mut().zip(x) {
                    *m = m.max(v.abs());
                }
            }
        })?;
    }
    Ok(r)
}

/// `c_j = (r_j / median r)^α`, clamped to `[1/MAX_FACTOR, MAX_FACTOR]`; 1 for a channel that
/// never left 0 (and for every channel when all are 0).
pub fn factors(ranges: &[f32], alpha: f32) -> Vec<f32> {
    let mut live: Vec<f32> = ranges.iter().copied().filter(|&r| r > 0.0).collect();
    if live.is_empty() {
        return vec![1.0; ranges.len()];
    }
    live.sort_by(f32::total_cmp);
    let median = live[live.len() / 2];
    ranges
        .iter()
        .map(|&r| {
            if r > 0.0 {
                (r / median).powf(alpha).clamp(1.0 / MAX_FACTOR, MAX_FACTOR)
            } else {
                1.0
            }
        })
        .collect()
}

/// The weights with channel `j` of `f̃` divided by `c[j]` (rows `j` and `C + j` of `Prior2`)
/// and column `j` of `Corr1` multiplied by it. Panics if `c.len()` is not `C` (a caller bug).
pub fn equalize(w: &HeadsWeights, c: &[f32]) -> HeadsWeights {
    let d = w.dims;
    assert_eq!(c.len(), d.features, "one factor per feature channel");
    let mut w = w.clone();
    let (p2, c1) = (LayerId::Prior2 as usize, LayerId::Corr1 as usize);
    let hp = d.prior_hidden;
    for (j, &cj) in c.iter().enumerate() {
        for row in [j, d.features + j] {
            w.weights[p2][row * hp..(row + 1) * hp]
                .iter_mut()
                .for_each(|v| *v /= cj);
            w.bias[p2][row] /= cj;
        }
    }
    for row in w.weights[c1].chunks_exact_mut(d.features) {
        for (v, &cj) in row.iter_mut().zip(c) {
            *v *= cj;
        }
    }
    w
}

/// Mean and P99 angular difference (degrees) of the fused estimate and mean `|Δτ|` between two
/// blobs on `samples` (frames where either fails are skipped), and the number compared.
pub fn blob_difference(
    a: &[u8],
    b: &[u8],
    samples: &Samples,
) -> Result<Difference, BlobBuildError> {
    let (ba, bb) = (HeadsBlob::parse(a)?, HeadsBlob::parse(b)?);
    let mut s = scratch();
    let mut d: Vec<f64> = Vec::with_capacity(samples.len());
    let mut dtau = 0.0f64;
    for (g, f) in samples {
        if let (Ok(x), Ok(y)) = (
            estimate(&ba, g, Features::F32(f), &mut s),
            estimate(&bb, g, Features::F32(f), &mut s),
        ) {
            d.push(angle_deg(&x.g_cam, &y.g_cam) as f64);
            dtau += (x.tau - y.tau).abs() as f64;
        }
    }
    d.sort_by(f64::total_cmp);
    Ok(Difference {
        n: d.len(),
        mean_deg: crate::stats::ErrorStats::of(&d).mean,
        p99_deg: crate::stats::percentile_sorted(&d, 99.0),
        mean_abs_dtau: if d.is_empty() {
            0.0
        } else {
            dtau / d.len() as f64
        },
    })
}

/// An int8-vs-f32 comparison.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Difference {
    /// Frames compared.
    pub n: usize,
    /// Mean angular difference, degrees.
    pub mean_deg: f64,
    /// 99th percentile, degrees.
    pub p99_deg: f64,
    /// Mean `|Δτ|`.
    pub mean_abs_dtau: f64,
}

/// One candidate `α` tried by [`choose`].
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Candidate {
    /// The exponent.
    pub alpha: f32,
    /// Largest `|f̃_j| / c_j` on the calibration frames: the `Corr1` input range.
    pub corr1_input_range: f32,
    /// int8 (equalized with this `α`) against the f32 heads on the calibration frames.
    pub int8_vs_f32: Difference,
}

/// What [`choose`] decided.
#[derive(Clone, Debug, PartialEq)]
pub struct Choice {
    /// The equalized weights the int8 blob is to be written from.
    pub weights: HeadsWeights,
    /// Their activation scales (`HeadsWeights::calibrate` on the same frames).
    pub scales: [f32; 6],
    /// The chosen exponent.
    pub alpha: f32,
    /// Every candidate, in [`ALPHAS`] order.
    pub candidates: Vec<Candidate>,
}

/// Tries every `α` in [`ALPHAS`] on `samples` (calibration frames from the train split) and
/// keeps the one with the smallest P99 int8-vs-f32 difference (ties: the smaller mean, then
/// the smaller `α`).
pub fn choose(w: &HeadsWeights, samples: &Samples) -> Result<Choice, BlobBuildError> {
    let reference = w.to_f32_blob()?;
    let ranges = film_ranges(w, samples)?;
    let mut best: Option<(Difference, Choice)> = None;
    let mut candidates = Vec::with_capacity(ALPHAS.len());
    for alpha in ALPHAS {
        let c = factors(&ranges, alpha);
        let we = equalize(w, &c);
        let scales = we.calibrate(samples)?;
        let diff = blob_difference(&reference, &we.to_int8_blob(&scales)?, samples)?;
        candidates.push(Candidate {
            alpha,
            corr1_input_range: ranges.iter().zip(&c).fold(0.0f32, |m, (r, c)| m.max(r / c)),
            int8_vs_f32: diff,
        });
        let better = best
            .as_ref()
            .is_none_or(|(b, _)| (diff.p99_deg, diff.mean_deg) < (b.p99_deg, b.mean_deg));
        if better {
            best = Some((
                diff,
                Choice {
                    weights: we,
                    scales,
                    alpha,
                    candidates: Vec::new(),
                },
            ));
        }
    }
    let (_, mut choice) = best.expect("ALPHAS is not empty");
    choice.candidates = candidates;
    Ok(choice)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::heads_blob::{SplitMix64, synthetic_features};
    use gravcal_nostd::blob::Dims;

    fn setup() -> (HeadsWeights, Vec<(UnitVec3, Vec<f32>)>) {
        let dims = Dims {
            features: 64,
            prior_hidden: 8,
            corr_hidden: 16,
            img_hidden: 16,
        };
        let mut w = HeadsWeights::synthetic(dims, 3, 0.3);
        // A few loud FiLM channels, as in trained models: γ of channels 0..4 times 40.
        for j in 0..4 {
            w.weights[1][j * 8..(j + 1) * 8]
                .iter_mut()
                .for_each(|v| *v *= 40.0);
            w.bias[1][j] *= 40.0;
        }
        let mut rng = SplitMix64(4);
        let s = (0..200)
            .map(|_| (rng.unit(), synthetic_features(&mut rng, 64)))
            .collect();
        (w, s)
    }

    #[test]
    fn equalization_keeps_the_f32_function_and_balances_the_ranges() {
        let (w, s) = setup();
        let r = film_ranges(&w, &s).unwrap();
        let c = factors(&r, 1.0);
        let we = equalize(&w, &c);
        let re = film_ranges(&we, &s).unwrap();
        let spread = |r: &[f32]| {
            let live: Vec<f32> = r.iter().copied().filter(|&v| v > 0.0).collect();
            live.iter().fold(0.0f32, |m, &v| m.max(v))
                / live.iter().fold(f32::MAX, |m, &v| m.min(v))
        };
        assert!(spread(&r) > 20.0, "setup has loud channels: {}", spread(&r));
        assert!(spread(&re) < 1.01, "α = 1 equalizes: {}", spread(&re));
        let d = blob_difference(&w.to_f32_blob().unwrap(), &we.to_f32_blob().unwrap(), &s).unwrap();
        assert_eq!(d.n, s.len());
        assert!(d.p99_deg < 1e-3, "same function in f32: {d:?}");
        // α = 0 is the identity.
        assert_eq!(equalize(&w, &factors(&r, 0.0)), w);
    }

    #[test]
    fn choose_is_never_worse_than_no_equalization_and_helps_with_loud_channels() {
        let (w, s) = setup();
        let ch = choose(&w, &s).unwrap();
        assert_eq!(ch.candidates.len(), ALPHAS.len());
        let none = ch.candidates[0];
        assert_eq!(none.alpha, 0.0);
        let best = ch.candidates.iter().find(|c| c.alpha == ch.alpha).unwrap();
        assert!(best.int8_vs_f32.p99_deg <= none.int8_vs_f32.p99_deg);
        assert!(
            best.int8_vs_f32.p99_deg < 0.8 * none.int8_vs_f32.p99_deg,
            "{:?}",
            ch.candidates
        );
        assert!(best.corr1_input_range < none.corr1_input_range);
        // The chosen weights and scales are what was scored.
        let again = blob_difference(
            &w.to_f32_blob().unwrap(),
            &ch.weights.to_int8_blob(&ch.scales).unwrap(),
            &s,
        )
        .unwrap();
        assert_eq!(again, best.int8_vs_f32);
    }

    #[test]
    fn dead_channels_and_all_zero_ranges_get_factor_one() {
        assert_eq!(factors(&[0.0, 0.0], 1.0), vec![1.0, 1.0]);
        let f = factors(&[0.0, 1.0, 4.0, 1e9], 1.0);
        assert_eq!(f[0], 1.0);
        assert_eq!(f[3], MAX_FACTOR);
        assert!((f[1] - 0.25).abs() < 1e-6 && f[2] == 1.0, "{f:?}");
    }
}
