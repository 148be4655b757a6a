//! Training frames in memory: features, priors, labels and the oracle gate target of a set of
//! dataset rows, batched into tensors; and the per-channel feature standardization.

use crate::error::TrainError;
use crate::loss::tau_star;
use burn::prelude::*;
use burn::tensor::TensorData;
use gravcal_host::dataset::Dataset;

/// Frames as flat arrays (row `i` of each).
#[derive(Clone, Debug, Default)]
pub struct Frames {
    /// Feature width `C`.
    pub c: usize,
    /// `N × C` features.
    pub features: Vec<f32>,
    /// `N × 3` unit priors.
    pub prior: Vec<f32>,
    /// `N × 3` unit ground truths.
    pub gt: Vec<f32>,
    /// `N` oracle gate targets `τ*`.
    pub tau_star: Vec<f32>,
    /// `N` prior errors, degrees (recomputed from the vectors).
    pub prior_err_deg: Vec<f64>,
    /// `N` non-gravity ratios.
    pub nongravity: Vec<f64>,
    /// `N` session names.
    pub session: Vec<String>,
}

/// Unit vector of a dataset triple, or `None` when it has no direction.
fn unit(v: [f64; 3]) -> Option<[f64; 3]> {
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    (n.is_finite() && n > 1e-9).then(|| [v[0] / n, v[1] / n, v[2] / n])
}

/// `atan2(|a×b|, a·b)` in degrees.
pub fn angle_deg64(a: [f64; 3], b: [f64; 3]) -> f64 {
    let c = [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ];
    let s = (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt();
    s.atan2(a[0] * b[0] + a[1] * b[1] + a[2] * b[2])
        .to_degrees()
}

impl Frames {
    /// Number of frames.
    pub fn len(&self) -> usize {
        self.tau_star.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The rows `idx` of a dataset. Rows with a zero-length or non-finite vector or feature
    /// are refused with an error naming the frame.
    pub fn from_dataset(ds: &Dataset, idx: &[usize]) -> Result<Self, TrainError> {
        let c = ds.meta.feature_len();
        let mut f = Frames {
            c,
            ..Default::default()
        };
        for &i in idx {
            let r = &ds.rows[i];
            let bad = |m: &str| TrainError::BadDataset {
                path: ds.root.clone(),
                message: format!("frame {}: {m}", r.frame_id),
            };
            let g = unit(r.gt()).ok_or_else(|| bad("ground truth has no direction"))?;
            let p = unit(r.prior()).ok_or_else(|| bad("prior has no direction"))?;
            let feat = ds.feature(i);
            if !feat.iter().all(|v| v.is_finite()) {
                return Err(bad("non-finite feature"));
            }
            let err = angle_deg64(p, g);
            f.features.extend_from_slice(feat);
            f.prior.extend(p.iter().map(|&v| v as f32));
            f.gt.extend(g.iter().map(|&v| v as f32));
            f.tau_star.push(tau_star(err) as f32);
            f.prior_err_deg.push(err);
            f.nongravity.push(r.nongravity_ratio);
            f.session.push(r.session.clone());
        }
        Ok(f)
    }

    /// The labels without the features (`c = 0`).
    pub fn clone_labels(&self) -> Frames {
        Frames {
            c: 0,
            features: Vec::new(),
            prior: self.prior.clone(),
            gt: self.gt.clone(),
            tau_star: self.tau_star.clone(),
            prior_err_deg: self.prior_err_deg.clone(),
            nongravity: self.nongravity.clone(),
            session: self.session.clone(),
        }
    }

    /// Features of frame `i`.
    pub fn feature(&self, i: usize) -> &[f32] {
        &self.features[i * self.c..(i + 1) * self.c]
    }

    /// Prior of frame `i`.
    pub fn prior_of(&self, i: usize) -> [f32; 3] {
        [
            self.prior[3 * i],
            self.prior[3 * i + 1],
            self.prior[3 * i + 2],
        ]
    }

    /// Ground truth of frame `i`.
    pub fn gt_of(&self, i: usize) -> [f32; 3] {
        [self.gt[3 * i], self.gt[3 * i + 1], self.gt[3 * i + 2]]
    }

    /// Number of distinct sessions.
    pub fn sessions(&self) -> usize {
        let mut s: Vec<&String> = self.session.iter().collect();
        s.sort();
        s.dedup();
        s.len()
    }

    /// Distinct scenes, sorted: each session's panorama named as the dataset builder groups
    /// splits (`gravcal_host::panorama::scene_of`; mirrored sessions count as their scene),
    /// with `(mirrored)` appended where mirrored sessions of the scene are among the frames.
    pub fn scenes(&self) -> Vec<String> {
        use gravcal_host::panorama::MIRROR_SUFFIX;
        let mut scenes = std::collections::BTreeMap::<String, bool>::new();
        for s in &self.session {
            let rec = gravcal_host::recording_sim::scene_of(s);
            *scenes
                .entry(gravcal_host::recording_sim::session_scene(s))
                .or_default() |= rec.ends_with(MIRROR_SUFFIX);
        }
        scenes
            .into_iter()
            .map(|(s, m)| if m { format!("{s} (mirrored)") } else { s })
            .collect()
    }

    /// Each frame's scene as an index (in order of first appearance), and the number of
    /// scenes; scenes as [`Frames::scenes`] groups them (a mirrored session is its scene).
    pub fn scene_ids(&self) -> (Vec<usize>, usize) {
        let mut ids = std::collections::HashMap::<String, usize>::new();
        let per_frame = self
            .session
            .iter()
            .map(|s| {
                let n = ids.len();
                *ids.entry(gravcal_host::recording_sim::session_scene(s))
                    .or_insert(n)
            })
            .collect();
        (per_frame, ids.len())
    }

    /// The frames `idx` as tensors on `device`.
    pub fn batch(&self, idx: &[usize], device: &Device) -> Batch {
        let b = idx.len();
        let mut feats = Vec::with_capacity(b * self.c);
        let (mut prior, mut gt, mut ts) = (
            Vec::with_capacity(3 * b),
            Vec::with_capacity(3 * b),
            Vec::with_capacity(b),
        );
        for &i in idx {
            feats.extend_from_slice(self.feature(i));
            prior.extend_from_slice(&self.prior[3 * i..3 * i + 3]);
            gt.extend_from_slice(&self.gt[3 * i..3 * i + 3]);
            ts.push(self.tau_star[i]);
        }
        Batch {
            features: Tensor::from_data(TensorData::new(feats, [b, self.c]), device),
            prior: Tensor::from_data(TensorData::new(prior, [b, 3]), device),
            gt: Tensor::from_data(TensorData::new(gt, [b, 3]), device),
            tau_star: Tensor::from_data(TensorData::new(ts, [b, 1]), device),
        }
    }
}

/// One batch of tensors.
#[derive(Clone, Debug)]
pub struct Batch {
    /// `[B, C]`.
    pub features: Tensor<2>,
    /// `[B, 3]`.
    pub prior: Tensor<2>,
    /// `[B, 3]`.
    pub gt: Tensor<2>,
    /// `[B, 1]`.
    pub tau_star: Tensor<2>,
}

/// Per-channel standardization `z = (f − μ) / σ`, fitted on the training split and folded into
/// the exported weights (see [`crate::export::fold_standardization`]), so the deployed heads
/// read raw features and gravcal-nostd needs nothing new.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Standardization {
    /// `μ` per channel.
    pub mean: Vec<f32>,
    /// `σ` per channel, floored (see [`Standardization::fit`]).
    pub std: Vec<f32>,
}

impl Standardization {
    /// Fits on `frames`. `σ` is floored at 10% of the median channel σ (and at 1e-6), so that
    /// near-constant channels (dead ReLUs) do not get huge folded weights, which would wreck
    /// the int8 weight scales of their rows.
    pub fn fit(frames: &Frames) -> Self {
        let (n, c) = (frames.len().max(1) as f64, frames.c);
        let mut sum = vec![0.0f64; c];
        let mut sq = vec![0.0f64; c];
        for i in 0..frames.len() {
            for (j, &v) in frames.feature(i).iter().enumerate() {
                sum[j] += v as f64;
                sq[j] += v as f64 * v as f64;
            }
        }
        let mean: Vec<f64> = sum.iter().map(|s| s / n).collect();
        let std: Vec<f64> = sq
            .iter()
            .zip(&mean)
            .map(|(s, m)| (s / n - m * m).max(0.0).sqrt())
            .collect();
        let mut sorted = std.clone();
        sorted.sort_by(f64::total_cmp);
        let median = sorted.get(c / 2).copied().unwrap_or(1.0);
        let floor = (0.1 * median).max(1e-6);
        Standardization {
            mean: mean.iter().map(|&m| m as f32).collect(),
            std: std.iter().map(|&s| s.max(floor) as f32).collect(),
        }
    }

    /// Applies in place (nothing to do for an empty split, whose width may be unset).
    pub fn apply(&self, frames: &mut Frames) {
        let c = frames.c;
        if c == 0 || frames.features.is_empty() {
            return;
        }
        for row in frames.features.chunks_exact_mut(c) {
            for ((v, m), s) in row.iter_mut().zip(&self.mean).zip(&self.std) {
                *v = (*v - m) / s;
            }
        }
    }
}
