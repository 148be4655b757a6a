//! The metrics of the paper's section 5 over per-frame predictions.
//!
//! Every vector in a [`FramePrediction`] is a gravity direction in the output camera frame
//! (X right, Y forward, Z up; see DESIGN.md "Conventions"); it need not be unit length. Errors
//! are angles `atan2(|a×b|, a·b)` in degrees ([`angle_deg`]), summarized by
//! [`ErrorStats`] (mean, median, P90, P95).
//!
//! Methods ([`Method`]): Assume Upright (always [`UPRIGHT_G_CAM`], the gravity of a level
//! camera held upright, `(0, 0, −1)`), the VP estimator, the IMU prior, ours IMU-only (τ = 0,
//! `g_corr`), ours image-only (`g_img`), ours fused, and ours fused with the int8 heads. A
//! method without an answer for a frame (no lines for the VP estimator, a model not run) is
//! counted in `missing`, never dropped silently.
use gravcal_nostd::geometry::angle_rad_f64;
use gravcal_nostd::nalgebra::Vector3;

use crate::stats::{ErrorStats, percentile_sorted};

/// Gravity of a level camera held upright (landscape) in the output frame: what Assume
/// Upright predicts, and the reference of the tilt angle.
pub const UPRIGHT_G_CAM: [f64; 3] = [0.0, 0.0, -1.0];

/// Angle in degrees between two directions, `atan2(|a×b|, a·b)`.
pub fn angle_deg(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    angle_rad_f64(&Vector3::from(*a), &Vector3::from(*b)).to_degrees()
}

/// One evaluated frame. Vectors: gravity directions in the output camera frame.
#[derive(Clone, Debug, PartialEq)]
pub struct FramePrediction {
    /// Frame identifier (unique within the evaluation).
    pub frame_id: String,
    /// Recording session (scene) the frame belongs to.
    pub session: String,
    /// Tilt of the true gravity, degrees: angle between `gt` and [`UPRIGHT_G_CAM`].
    pub tilt_deg: f64,
    /// Error of the IMU prior, degrees: angle between `prior` and `gt`.
    pub prior_err_deg: f64,
    /// Non-gravity ratio `r` of the accelerometer around the frame (‖a‖ deviation / g).
    pub nongravity_ratio: f64,
    /// Gate τ of the fused model (0 = trust the IMU, 1 = trust the image), if it ran.
    pub tau: Option<f64>,
    /// True gravity.
    pub gt: [f64; 3],
    /// IMU prior.
    pub prior: [f64; 3],
    /// Ours, fused.
    pub fused: Option<[f64; 3]>,
    /// Ours, image-only (`g_img`).
    pub img: Option<[f64; 3]>,
    /// Ours, IMU-only: the prior corrected with τ = 0 (`g_corr`).
    pub corr: Option<[f64; 3]>,
    /// Ours, fused, int8 heads.
    pub fused_int8: Option<[f64; 3]>,
    /// The VP estimator.
    pub vp: Option<[f64; 3]>,
    /// Ours, fused, then refined by the prior-guided vertical vanishing point
    /// ([`crate::vp_refinement`]): the refined direction where the refinement answered, the
    /// fused one elsewhere; `None` where the refinement did not run.
    pub fused_vp: Option<[f64; 3]>,
    /// Whether the refinement answered (changed the fused direction) on this frame.
    pub vp_refined: bool,
    /// Under test-time augmentation: the image estimates' spread, degrees
    /// ([`crate::predict::Prediction::img_spread_deg`]).
    pub img_spread_deg: Option<f64>,
}

impl FramePrediction {
    /// A frame with its true gravity and prior; `tilt_deg` and `prior_err_deg` are computed
    /// from them, every method's answer is empty.
    pub fn new(
        frame_id: impl Into<String>,
        session: impl Into<String>,
        gt: [f64; 3],
        prior: [f64; 3],
        nongravity_ratio: f64,
    ) -> Self {
        Self {
            frame_id: frame_id.into(),
            session: session.into(),
            tilt_deg: angle_deg(&gt, &UPRIGHT_G_CAM),
            prior_err_deg: angle_deg(&prior, &gt),
            nongravity_ratio,
            tau: None,
            gt,
            prior,
            fused: None,
            img: None,
            corr: None,
            fused_int8: None,
            vp: None,
            fused_vp: None,
            vp_refined: false,
            img_spread_deg: None,
        }
    }
}

/// The compared methods, in the paper's order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Method {
    /// Always [`UPRIGHT_G_CAM`].
    AssumeUpright,
    /// Vertical vanishing point ([`crate::vp_estimator`]).
    VpEstimator,
    /// The IMU prior.
    ImuPrior,
    /// Ours, τ = 0.
    ImuOnly,
    /// Ours, image only.
    ImageOnly,
    /// Ours, fused.
    Fused,
    /// Ours, fused, int8 heads.
    FusedInt8,
    /// Ours, fused, refined by the prior-guided vertical vanishing point.
    FusedVp,
}

impl Method {
    /// All methods, in table order.
    pub const ALL: [Method; 8] = [
        Method::AssumeUpright,
        Method::VpEstimator,
        Method::ImuPrior,
        Method::ImuOnly,
        Method::ImageOnly,
        Method::Fused,
        Method::FusedInt8,
        Method::FusedVp,
    ];

    /// Key in `metrics.json`.
    pub fn key(self) -> &'static str {
        match self {
            Method::AssumeUpright => "assume_upright",
            Method::VpEstimator => "vp_estimator",
            Method::ImuPrior => "imu_prior",
            Method::ImuOnly => "imu_only",
            Method::ImageOnly => "image_only",
            Method::Fused => "fused",
            Method::FusedInt8 => "fused_int8",
            Method::FusedVp => "fused_vp_refined",
        }
    }

    /// Name in tables and figures.
    pub fn label(self) -> &'static str {
        match self {
            Method::AssumeUpright => "Assume Upright",
            Method::VpEstimator => "VP estimator",
            Method::ImuPrior => "IMU prior",
            Method::ImuOnly => "Ours, IMU-only",
            Method::ImageOnly => "Ours, image-only",
            Method::Fused => "Ours, fused",
            Method::FusedInt8 => "Ours, fused (int8)",
            Method::FusedVp => "Ours, fused + VP refinement",
        }
    }

    /// The method's gravity for `f`, if it has one.
    pub fn predict(self, f: &FramePrediction) -> Option<[f64; 3]> {
        match self {
            Method::AssumeUpright => Some(UPRIGHT_G_CAM),
            Method::VpEstimator => f.vp,
            Method::ImuPrior => Some(f.prior),
            Method::ImuOnly => f.corr,
            Method::ImageOnly => f.img,
            Method::Fused => f.fused,
            Method::FusedInt8 => f.fused_int8,
            Method::FusedVp => f.fused_vp,
        }
    }

    /// The method's error in degrees on `f`, if it has an answer.
    pub fn error_deg(self, f: &FramePrediction) -> Option<f64> {
        self.predict(f).map(|g| angle_deg(&g, &f.gt))
    }
}

/// One value per method, serialized as an object keyed by [`Method::key`].
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct PerMethod<T> {
    pub assume_upright: T,
    pub vp_estimator: T,
    pub imu_prior: T,
    pub imu_only: T,
    pub image_only: T,
    pub fused: T,
    pub fused_int8: T,
    pub fused_vp_refined: T,
}

impl<T> PerMethod<T> {
    /// Builds each entry with `f`.
    pub fn from_fn(mut f: impl FnMut(Method) -> T) -> Self {
        Self {
            assume_upright: f(Method::AssumeUpright),
            vp_estimator: f(Method::VpEstimator),
            imu_prior: f(Method::ImuPrior),
            imu_only: f(Method::ImuOnly),
            image_only: f(Method::ImageOnly),
            fused: f(Method::Fused),
            fused_int8: f(Method::FusedInt8),
            fused_vp_refined: f(Method::FusedVp),
        }
    }

    /// The entry of `m`.
    pub fn get(&self, m: Method) -> &T {
        match m {
            Method::AssumeUpright => &self.assume_upright,
            Method::VpEstimator => &self.vp_estimator,
            Method::ImuPrior => &self.imu_prior,
            Method::ImuOnly => &self.imu_only,
            Method::ImageOnly => &self.image_only,
            Method::Fused => &self.fused,
            Method::FusedInt8 => &self.fused_int8,
            Method::FusedVp => &self.fused_vp_refined,
        }
    }
}

/// Error statistics of one method over a set of frames; the statistics are `None` (JSON null)
/// when the method answered none of them.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct MethodMetrics {
    /// Frames the method answered.
    pub n: usize,
    /// Frames it gave no answer for.
    pub missing: usize,
    /// Mean error, degrees.
    pub mean: Option<f64>,
    /// Median error, degrees.
    pub median: Option<f64>,
    /// 90th percentile, degrees.
    pub p90: Option<f64>,
    /// 95th percentile, degrees.
    pub p95: Option<f64>,
    /// Largest error, degrees.
    pub max: Option<f64>,
}

impl MethodMetrics {
    /// Metrics of `m` over `frames`.
    pub fn of(m: Method, frames: &[&FramePrediction]) -> Self {
        let errors: Vec<f64> = frames.iter().filter_map(|f| m.error_deg(f)).collect();
        let s = ErrorStats::of(&errors);
        let some = |v: f64| (s.n > 0).then_some(v);
        Self {
            n: s.n,
            missing: frames.len() - s.n,
            mean: some(s.mean),
            median: some(s.median),
            p90: some(s.p90),
            p95: some(s.p95),
            max: some(s.max),
        }
    }
}

/// The six 30° tilt bins: `[0, 30)`, …, `[120, 150)`, `[150, 180]`.
pub const TILT_BIN_EDGES_DEG: [f64; 7] = [0.0, 30.0, 60.0, 90.0, 120.0, 150.0, 180.0];
/// Prior-error bins of the gate diagnostics (degrees): `<10, 10-20, 20-30, 30-45, 45-60, ≥60`.
pub const PRIOR_ERROR_BIN_EDGES_DEG: [f64; 5] = [10.0, 20.0, 30.0, 45.0, 60.0];
/// Non-gravity-ratio bins: `<0.05, 0.05-0.10, 0.10-0.20, 0.20-0.50, ≥0.50`.
pub const NONGRAVITY_RATIO_BIN_EDGES: [f64; 4] = [0.05, 0.10, 0.20, 0.50];

/// Index of the tilt bin of `tilt_deg` (in `[0, 180]`; 180 falls in the last bin).
pub fn tilt_bin(tilt_deg: f64) -> usize {
    ((tilt_deg / 30.0).floor().max(0.0) as usize).min(5)
}

/// Index of the bin of `x` among half-open bins `[edgeᵢ₋₁, edgeᵢ)` with open ends: 0 below the
/// first edge, `edges.len()` at or above the last.
pub fn open_bin(x: f64, edges: &[f64]) -> usize {
    edges.iter().take_while(|&&e| x >= e).count()
}

/// One tilt bin.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct TiltBin {
    /// Lower edge, degrees (inclusive).
    pub lo_deg: f64,
    /// Upper edge, degrees (exclusive, inclusive for the last bin).
    pub hi_deg: f64,
    /// Frames in the bin.
    pub count: usize,
    /// Per-method errors in the bin.
    pub methods: PerMethod<MethodMetrics>,
}

/// One bin of a gate diagnostic: the mean τ of its frames.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct GateBin {
    /// Label, e.g. `10-20` or `<0.05`.
    pub label: String,
    /// Lower edge (inclusive); `None` for the open first bin.
    pub lo: Option<f64>,
    /// Upper edge (exclusive); `None` for the open last bin.
    pub hi: Option<f64>,
    /// Frames in the bin.
    pub count: usize,
    /// Frames in the bin with a τ.
    pub n_tau: usize,
    /// Mean τ over those; `None` without any.
    pub mean_tau: Option<f64>,
}

/// Fused against the IMU prior in one prior-error bin: the issue's "never worse than the
/// prior where the prior is good", with the scene-to-scene uncertainty of the difference.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct FusedVsPriorBin {
    /// Label, e.g. `<10` or `10-20` (degrees of prior error).
    pub label: String,
    /// Frames in the bin with a fused answer.
    pub count: usize,
    /// Scenes among them (sessions grouped as the dataset builder groups splits).
    pub scenes: usize,
    /// Mean prior error, degrees.
    pub prior_mean: Option<f64>,
    /// Mean fused error, degrees.
    pub fused_mean: Option<f64>,
    /// Mean of fused − prior error, degrees (negative: better than the prior).
    pub diff_mean: Option<f64>,
    /// Its standard error clustered by scene; `None` with fewer than two scenes.
    pub diff_se: Option<f64>,
}

/// `method` (fused, or fused + VP refinement) vs prior per prior-error bin
/// ([`PRIOR_ERROR_BIN_EDGES_DEG`]), frames with an answer of `method` only.
fn fused_vs_prior_bins(frames: &[FramePrediction], method: Method) -> Vec<FusedVsPriorBin> {
    let mut scene_ids = std::collections::HashMap::<String, usize>::new();
    let e = &PRIOR_ERROR_BIN_EDGES_DEG;
    (0..=e.len())
        .map(|b| {
            let (_, _, label) = open_bin_label(b, e, |v| format!("{v}"));
            let (mut diff, mut prior, mut fused, mut scene) = (vec![], vec![], vec![], vec![]);
            for f in frames.iter().filter(|f| open_bin(f.prior_err_deg, e) == b) {
                let Some(err) = method.error_deg(f) else {
                    continue;
                };
                let n = scene_ids.len();
                scene.push(
                    *scene_ids
                        .entry(crate::recording_sim::session_scene(&f.session))
                        .or_insert(n),
                );
                diff.push(err - f.prior_err_deg);
                prior.push(f.prior_err_deg);
                fused.push(err);
            }
            let c = crate::stats::clustered_mean(&diff, &scene);
            let mean = |v: &[f64]| (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
            FusedVsPriorBin {
                label,
                count: diff.len(),
                scenes: c.map_or(0, |c| c.groups),
                prior_mean: mean(&prior),
                fused_mean: mean(&fused),
                diff_mean: c.map(|c| c.mean),
                diff_se: c.and_then(|c| c.se),
            }
        })
        .collect()
}

/// Angular difference between the int8 and f32 fused outputs.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct Int8VsF32 {
    /// Frames with both outputs.
    pub n: usize,
    /// Mean difference, degrees.
    pub mean: Option<f64>,
    /// 99th percentile, degrees.
    pub p99: Option<f64>,
    /// Largest difference, degrees.
    pub max: Option<f64>,
}

/// Latency per frame, milliseconds, of the two stages of the image path (measured by the
/// caller).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct Latency {
    /// The fused undistort-and-resize remap.
    pub remap: Option<f64>,
    /// The backbone and heads.
    pub backbone: Option<f64>,
}

/// Everything `metrics.json` holds.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Metrics {
    /// Frames evaluated.
    pub frames: usize,
    /// Per-method errors over all frames (paper Table 1).
    pub methods: PerMethod<MethodMetrics>,
    /// Per-method errors by tilt (paper Figure 4).
    pub tilt_bins: Vec<TiltBin>,
    /// Mean τ by IMU-prior error.
    pub gate_by_prior_error: Vec<GateBin>,
    /// Mean τ by non-gravity ratio.
    pub gate_by_nongravity_ratio: Vec<GateBin>,
    /// Fused vs prior error by prior error, with the difference's scene-clustered SE.
    pub fused_vs_prior_by_prior_error: Vec<FusedVsPriorBin>,
    /// The same for fused + VP refinement; empty where the refinement did not run.
    pub fused_vp_vs_prior_by_prior_error: Vec<FusedVsPriorBin>,
    /// Frames on which the VP refinement answered (of those it ran on).
    pub vp_refined_frames: usize,
    /// Spearman rank correlation of τ with the prior error; `None` with fewer than two frames
    /// with τ or when either has no spread.
    pub spearman_tau_prior_error: Option<f64>,
    /// Spearman rank correlation of the test-time augmentation spread with the image-only
    /// error; `None` without test-time augmentation.
    pub spearman_img_spread_img_error: Option<f64>,
    /// int8 vs f32 fused output.
    pub int8_vs_f32_deg: Int8VsF32,
    /// Latency, if measured.
    pub latency_ms: Latency,
}

/// Why predictions cannot be scored.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MetricsError {
    /// No frames.
    #[error("no frames to evaluate")]
    Empty,
    /// A vector that is not finite or has no direction.
    #[error("frame {frame_id}: `{field}` is not a finite, non-zero vector")]
    BadVector {
        frame_id: String,
        field: &'static str,
    },
    /// A scalar out of its range.
    #[error("frame {frame_id}: `{field}` = {value} is not valid ({range})")]
    BadScalar {
        frame_id: String,
        field: &'static str,
        value: f64,
        range: &'static str,
    },
}

fn check_frame(f: &FramePrediction) -> Result<(), MetricsError> {
    let vectors = [
        ("gt", Some(f.gt)),
        ("prior", Some(f.prior)),
        ("fused", f.fused),
        ("img", f.img),
        ("corr", f.corr),
        ("fused_int8", f.fused_int8),
        ("vp", f.vp),
        ("fused_vp", f.fused_vp),
    ];
    for (field, v) in vectors {
        if let Some(v) = v {
            let n = Vector3::from(v).norm();
            if !(v.iter().all(|c| c.is_finite()) && n.is_finite() && n > 1e-12) {
                return Err(MetricsError::BadVector {
                    frame_id: f.frame_id.clone(),
                    field,
                });
            }
        }
    }
    let bad = |field, value, range| MetricsError::BadScalar {
        frame_id: f.frame_id.clone(),
        field,
        value,
        range,
    };
    if !(0.0..=180.0).contains(&f.tilt_deg) {
        return Err(bad("tilt_deg", f.tilt_deg, "0 to 180"));
    }
    if !(0.0..=180.0).contains(&f.prior_err_deg) {
        return Err(bad("prior_err_deg", f.prior_err_deg, "0 to 180"));
    }
    if !(f.nongravity_ratio.is_finite() && f.nongravity_ratio >= 0.0) {
        return Err(bad("nongravity_ratio", f.nongravity_ratio, "finite, ≥ 0"));
    }
    if let Some(t) = f.tau
        && !(0.0..=1.0).contains(&t)
    {
        return Err(bad("tau", t, "0 to 1"));
    }
    Ok(())
}

/// Ranks of `v` from 1, ties given the average of the ranks they span.
pub fn average_ranks(v: &[f64]) -> Vec<f64> {
    let mut idx: Vec<usize> = (0..v.len()).collect();
    idx.sort_by(|&a, &b| v[a].total_cmp(&v[b]));
    let mut ranks = vec![0.0; v.len()];
    let mut i = 0;
    while i < idx.len() {
        let mut j = i;
        while j + 1 < idx.len() && v[idx[j + 1]] == v[idx[i]] {
            j += 1;
        }
        // Positions i..=j (0-based) hold ranks i+1..=j+1; their average:
        let r = (i + j) as f64 / 2.0 + 1.0;
        for &k in &idx[i..=j] {
            ranks[k] = r;
        }
        i = j + 1;
    }
    ranks
}

/// Spearman rank correlation (Pearson correlation of average ranks). `None` for fewer than
/// two pairs, different lengths, non-finite values, or no spread in either.
pub fn spearman(x: &[f64], y: &[f64]) -> Option<f64> {
    if x.len() != y.len() || x.len() < 2 || x.iter().chain(y).any(|v| !v.is_finite()) {
        return None;
    }
    let (rx, ry) = (average_ranks(x), average_ranks(y));
    let n = x.len() as f64;
    let (mx, my) = (rx.iter().sum::<f64>() / n, ry.iter().sum::<f64>() / n);
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for (a, b) in rx.iter().zip(&ry) {
        sxy += (a - mx) * (b - my);
        sxx += (a - mx) * (a - mx);
        syy += (b - my) * (b - my);
    }
    if sxx <= 0.0 || syy <= 0.0 {
        return None;
    }
    Some((sxy / (sxx * syy).sqrt()).clamp(-1.0, 1.0))
}

/// Edges and label of open bin `b` of `edges` ([`open_bin`]): `<10`, `10-20`, `>60`.
fn open_bin_label(
    b: usize,
    edges: &[f64],
    fmt: impl Fn(f64) -> String,
) -> (Option<f64>, Option<f64>, String) {
    let lo = b.checked_sub(1).map(|i| edges[i]);
    let hi = edges.get(b).copied();
    let label = match (lo, hi) {
        (None, Some(h)) => format!("<{}", fmt(h)),
        (Some(l), None) => format!(">{}", fmt(l)),
        (Some(l), Some(h)) => format!("{}-{}", fmt(l), fmt(h)),
        (None, None) => "all".into(),
    };
    (lo, hi, label)
}

fn gate_bins(
    frames: &[FramePrediction],
    edges: &[f64],
    value: impl Fn(&FramePrediction) -> f64,
    fmt: impl Fn(f64) -> String,
) -> Vec<GateBin> {
    (0..=edges.len())
        .map(|b| {
            let (lo, hi, label) = open_bin_label(b, edges, &fmt);
            let in_bin: Vec<&FramePrediction> = frames
                .iter()
                .filter(|f| open_bin(value(f), edges) == b)
                .collect();
            let taus: Vec<f64> = in_bin.iter().filter_map(|f| f.tau).collect();
            GateBin {
                label,
                lo,
                hi,
                count: in_bin.len(),
                n_tau: taus.len(),
                mean_tau: (!taus.is_empty()).then(|| taus.iter().sum::<f64>() / taus.len() as f64),
            }
        })
        .collect()
}

impl Metrics {
    /// All metrics of `frames` (latency left empty). Every frame is validated first.
    pub fn compute(frames: &[FramePrediction]) -> Result<Self, MetricsError> {
        if frames.is_empty() {
            return Err(MetricsError::Empty);
        }
        for f in frames {
            check_frame(f)?;
        }
        let all: Vec<&FramePrediction> = frames.iter().collect();
        let methods = PerMethod::from_fn(|m| MethodMetrics::of(m, &all));
        let tilt_bins = (0..6)
            .map(|b| {
                let in_bin: Vec<&FramePrediction> = frames
                    .iter()
                    .filter(|f| tilt_bin(f.tilt_deg) == b)
                    .collect();
                TiltBin {
                    lo_deg: TILT_BIN_EDGES_DEG[b],
                    hi_deg: TILT_BIN_EDGES_DEG[b + 1],
                    count: in_bin.len(),
                    methods: PerMethod::from_fn(|m| MethodMetrics::of(m, &in_bin)),
                }
            })
            .collect();
        let gate_by_prior_error = gate_bins(
            frames,
            &PRIOR_ERROR_BIN_EDGES_DEG,
            |f| f.prior_err_deg,
            |v| format!("{v}"),
        );
        let gate_by_nongravity_ratio = gate_bins(
            frames,
            &NONGRAVITY_RATIO_BIN_EDGES,
            |f| f.nongravity_ratio,
            |v| format!("{v:.2}"),
        );
        let (taus, prior_errs): (Vec<f64>, Vec<f64>) = frames
            .iter()
            .filter_map(|f| f.tau.map(|t| (t, f.prior_err_deg)))
            .unzip();
        let (spreads, img_errs): (Vec<f64>, Vec<f64>) = frames
            .iter()
            .filter_map(|f| Some((f.img_spread_deg?, angle_deg(&f.img?, &f.gt))))
            .unzip();
        let mut diffs: Vec<f64> = frames
            .iter()
            .filter_map(|f| Some(angle_deg(&f.fused_int8?, &f.fused?)))
            .collect();
        diffs.sort_by(f64::total_cmp);
        let some = |v: f64| (!diffs.is_empty()).then_some(v);
        let int8_vs_f32_deg = Int8VsF32 {
            n: diffs.len(),
            mean: some(diffs.iter().sum::<f64>() / diffs.len().max(1) as f64),
            p99: some(percentile_sorted(&diffs, 99.0)),
            max: diffs.last().copied(),
        };
        Ok(Self {
            frames: frames.len(),
            methods,
            tilt_bins,
            gate_by_prior_error,
            gate_by_nongravity_ratio,
            fused_vs_prior_by_prior_error: fused_vs_prior_bins(frames, Method::Fused),
            fused_vp_vs_prior_by_prior_error: if frames.iter().any(|f| f.fused_vp.is_some()) {
                fused_vs_prior_bins(frames, Method::FusedVp)
            } else {
                Vec::new()
            },
            vp_refined_frames: frames.iter().filter(|f| f.vp_refined).count(),
            spearman_tau_prior_error: spearman(&taus, &prior_errs),
            spearman_img_spread_img_error: spearman(&spreads, &img_errs),
            int8_vs_f32_deg,
            latency_ms: Latency::default(),
        })
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A direction at `deg` from [`UPRIGHT_G_CAM`], in the X-Z plane: angles between two of
    /// them are exact differences.
    pub(crate) fn at(deg: f64) -> [f64; 3] {
        let (s, c) = deg.to_radians().sin_cos();
        [s, 0.0, -c]
    }

    /// Five frames with hand-picked errors (degrees):
    ///
    /// | frame | tilt | prior | τ | r | fused | img | corr | int8−f32 | vp |
    /// |---|---|---|---|---|---|---|---|---|---|
    /// | a | 10 | 5 | 0.1 | 0.01 | 2 | 4 | 3 | 0.5 | 1 |
    /// | b | 40 | 15 | 0.3 | 0.07 | 4 | 6 | 5 | 0.2 | — |
    /// | c | 100 | 25 | 0.05 | 0.15 | 6 | 8 | 9 | — | 10 |
    /// | d | 170 | 50 | 0.9 | 0.6 | 1 | 2 | 30 | 1.0 | — |
    /// | e | 0 | 70 | — | 0.3 | — | — | — | — | — |
    pub(crate) fn tiny_set() -> Vec<FramePrediction> {
        type Row = (&'static str, f64, f64, Option<f64>, f64, Option<[f64; 5]>);
        let rows: [Row; 5] = [
            (
                "a",
                10.0,
                5.0,
                Some(0.1),
                0.01,
                Some([2.0, 4.0, 3.0, 0.5, 1.0]),
            ),
            (
                "b",
                40.0,
                15.0,
                Some(0.3),
                0.07,
                Some([4.0, 6.0, 5.0, 0.2, f64::NAN]),
            ),
            (
                "c",
                100.0,
                25.0,
                Some(0.05),
                0.15,
                Some([6.0, 8.0, 9.0, f64::NAN, 10.0]),
            ),
            (
                "d",
                170.0,
                50.0,
                Some(0.9),
                0.6,
                Some([1.0, 2.0, 30.0, 1.0, f64::NAN]),
            ),
            ("e", 0.0, 70.0, None, 0.3, None),
        ];
        rows.iter()
            .map(|&(id, tilt, prior, tau, r, errs)| {
                let mut f = FramePrediction::new(
                    id,
                    if id < "c" { "s1" } else { "s2" },
                    at(tilt),
                    at(tilt + prior),
                    r,
                );
                f.tau = tau;
                if let Some([fused, img, corr, int8, vp]) = errs {
                    f.fused = Some(at(tilt + fused));
                    f.img = Some(at(tilt - img));
                    f.corr = Some(at(tilt + corr));
                    f.fused_int8 = (!int8.is_nan()).then(|| at(tilt + fused + int8));
                    f.vp = (!vp.is_nan()).then(|| at(tilt - vp));
                }
                f
            })
            .collect()
    }

    fn close(a: Option<f64>, b: f64) -> bool {
        a.is_some_and(|a| (a - b).abs() < 1e-9)
    }

    #[test]
    fn fused_vs_prior_bins_group_frames_by_scene() {
        // Below 10°: scene p (two sessions, one mirrored) 2° better than the prior on three
        // frames, scene q 1° worse on two; one frame of q without a fused answer.
        let rows = [
            ("p_1k-s1", 5.0, Some(3.0)),
            ("p_1k-s1", 6.0, Some(4.0)),
            ("p_1k~mirror-s2", 5.0, Some(3.0)),
            ("q-s3", 5.0, Some(6.0)),
            ("q-s3", 7.0, Some(8.0)),
            ("q-s3", 8.0, None),
            ("q-s4", 15.0, Some(12.0)),
        ];
        let frames: Vec<FramePrediction> = rows
            .iter()
            .enumerate()
            .map(|(i, &(session, prior, fused))| {
                let mut f =
                    FramePrediction::new(format!("{i}"), session, at(40.0), at(40.0 + prior), 0.0);
                f.fused = fused.map(|e| at(40.0 + e));
                f
            })
            .collect();
        let m = Metrics::compute(&frames).unwrap();
        let b = &m.fused_vs_prior_by_prior_error;
        assert_eq!(b.len(), 6);
        assert_eq!(
            (b[0].label.as_str(), b[0].count, b[0].scenes),
            ("<10", 5, 2)
        );
        assert!(close(b[0].prior_mean, 28.0 / 5.0));
        assert!(close(b[0].fused_mean, 24.0 / 5.0));
        // Differences -2, -2, -2 | +1, +1: mean -0.8; scene sums -6 and 2 deviate by ∓3.6
        // from n_s · mean, SE² = 2/1 · 2 · 3.6² / 25.
        assert!(close(b[0].diff_mean, -0.8));
        assert!(close(
            b[0].diff_se,
            (2.0f64 * 2.0 * 3.6 * 3.6 / 25.0).sqrt()
        ));
        // One scene: no SE.
        assert_eq!(
            (b[1].label.as_str(), b[1].count, b[1].scenes),
            ("10-20", 1, 1)
        );
        assert!(close(b[1].diff_mean, -3.0) && b[1].diff_se.is_none());
        assert_eq!((b[5].label.as_str(), b[5].count), (">60", 0));
        assert!(b[5].diff_mean.is_none() && b[5].fused_mean.is_none());
    }

    #[test]
    fn assume_upright_is_the_upright_label() {
        // Level camera looking along world +Y (see `labels` tests): its label is UPRIGHT_G_CAM.
        use gravcal_nostd::nalgebra::{Matrix3, UnitQuaternion};
        let m = Matrix3::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, -1.0, 0.0);
        let g = crate::labels::gravity_label(&UnitQuaternion::from_matrix(&m));
        assert!(angle_deg(&[g.x, g.y, g.z], &UPRIGHT_G_CAM) < 1e-9);
        assert!(crate::labels::tilt_deg(&Vector3::from(UPRIGHT_G_CAM)) < 1e-12);
    }

    #[test]
    fn table_metrics_match_hand_computed_values() {
        let frames = tiny_set();
        assert!((frames[2].tilt_deg - 100.0).abs() < 1e-9);
        assert!((frames[3].prior_err_deg - 50.0).abs() < 1e-9);
        let m = Metrics::compute(&frames).unwrap();
        assert_eq!(m.frames, 5);
        // Assume Upright: errors = tilts 0, 10, 40, 100, 170.
        let up = &m.methods.assume_upright;
        assert_eq!((up.n, up.missing), (5, 0));
        assert!(close(up.mean, 64.0) && close(up.median, 40.0));
        assert!(close(up.p90, 142.0) && close(up.p95, 156.0) && close(up.max, 170.0));
        let prior = &m.methods.imu_prior;
        assert!(close(prior.mean, 33.0) && close(prior.median, 25.0));
        let fused = &m.methods.fused;
        assert_eq!((fused.n, fused.missing), (4, 1));
        assert!(close(fused.mean, 3.25) && close(fused.median, 3.0));
        assert!(close(m.methods.image_only.mean, 5.0));
        assert!(close(m.methods.imu_only.mean, 11.75));
        let vp = &m.methods.vp_estimator;
        assert_eq!((vp.n, vp.missing), (2, 3));
        assert!(close(vp.mean, 5.5) && close(vp.median, 5.5));
        // int8 fused errors 2.5, 4.2, 2.0 (frames a, b, d).
        let q = &m.methods.fused_int8;
        assert_eq!((q.n, q.missing), (3, 2));
        assert!(close(q.mean, 8.7 / 3.0));
        // int8 vs f32: 0.5, 0.2, 1.0.
        assert_eq!(m.int8_vs_f32_deg.n, 3);
        assert!(close(m.int8_vs_f32_deg.mean, 1.7 / 3.0));
        assert!(close(m.int8_vs_f32_deg.p99, 0.99));
        // τ ranks 2, 3, 1, 4 against prior-error ranks 1, 2, 3, 4: ρ = 1 − 6·6/(4·15) = 0.4.
        assert!(close(m.spearman_tau_prior_error, 0.4));
    }

    #[test]
    fn tilt_and_gate_bins() {
        let m = Metrics::compute(&tiny_set()).unwrap();
        let counts: Vec<usize> = m.tilt_bins.iter().map(|b| b.count).collect();
        assert_eq!(counts, [2, 1, 0, 1, 0, 1]);
        let b0 = &m.tilt_bins[0];
        assert_eq!((b0.lo_deg, b0.hi_deg), (0.0, 30.0));
        // Frames a (fused 2) and e (no fused).
        assert_eq!((b0.methods.fused.n, b0.methods.fused.missing), (1, 1));
        assert!(close(b0.methods.assume_upright.mean, 5.0));
        assert_eq!(m.tilt_bins[2].methods.fused.mean, None);
        assert!(close(m.tilt_bins[5].methods.image_only.mean, 2.0));

        let g = &m.gate_by_prior_error;
        let labels: Vec<&str> = g.iter().map(|b| b.label.as_str()).collect();
        assert_eq!(labels, ["<10", "10-20", "20-30", "30-45", "45-60", ">60"]);
        let counts: Vec<(usize, usize)> = g.iter().map(|b| (b.count, b.n_tau)).collect();
        assert_eq!(counts, [(1, 1), (1, 1), (1, 1), (0, 0), (1, 1), (1, 0)]);
        assert!(close(g[2].mean_tau, 0.05) && close(g[4].mean_tau, 0.9));
        assert_eq!((g[3].mean_tau, g[5].mean_tau), (None, None));
        assert_eq!(
            (g[0].lo, g[0].hi, g[5].lo, g[5].hi),
            (None, Some(10.0), Some(60.0), None)
        );

        let r = &m.gate_by_nongravity_ratio;
        let labels: Vec<&str> = r.iter().map(|b| b.label.as_str()).collect();
        assert_eq!(
            labels,
            ["<0.05", "0.05-0.10", "0.10-0.20", "0.20-0.50", ">0.50"]
        );
        let counts: Vec<(usize, usize)> = r.iter().map(|b| (b.count, b.n_tau)).collect();
        assert_eq!(counts, [(1, 1), (1, 1), (1, 1), (1, 0), (1, 1)]);
        assert!(close(r[1].mean_tau, 0.3));
    }

    #[test]
    fn bin_boundaries() {
        let tilt: Vec<usize> = [0.0, 29.999, 30.0, 59.9, 60.0, 149.9, 150.0, 180.0]
            .iter()
            .map(|&t| tilt_bin(t))
            .collect();
        assert_eq!(tilt, [0, 0, 1, 1, 2, 4, 5, 5]);
        let e = &PRIOR_ERROR_BIN_EDGES_DEG;
        let prior: Vec<usize> = [0.0, 9.99, 10.0, 20.0, 30.0, 44.9, 45.0, 60.0, 179.0]
            .iter()
            .map(|&x| open_bin(x, e))
            .collect();
        assert_eq!(prior, [0, 0, 1, 2, 3, 3, 4, 5, 5]);
        let e = &NONGRAVITY_RATIO_BIN_EDGES;
        let r: Vec<usize> = [0.0, 0.049, 0.05, 0.1, 0.2, 0.5, 3.0]
            .iter()
            .map(|&x| open_bin(x, e))
            .collect();
        assert_eq!(r, [0, 0, 1, 2, 3, 4, 4]);
    }

    #[test]
    fn spearman_with_ties() {
        // Ranks x: 1, 2.5, 2.5, 4, 5; y: 2, 1, 4.5, 4.5, 3. Σdxdy = 3.75, Σdx² = Σdy² = 9.5.
        let x = [1.0, 2.0, 2.0, 3.0, 5.0];
        let y = [2.0, 1.0, 4.0, 4.0, 3.0];
        assert_eq!(average_ranks(&x), [1.0, 2.5, 2.5, 4.0, 5.0]);
        assert!(close(spearman(&x, &y), 3.75 / 9.5));
        assert!(close(spearman(&[1.0, 2.0, 3.0], &[3.0, 2.0, 1.0]), -1.0));
        assert_eq!(spearman(&[1.0, 1.0], &[1.0, 2.0]), None);
        assert_eq!(spearman(&[1.0], &[1.0]), None);
        assert_eq!(spearman(&[1.0, f64::NAN], &[1.0, 2.0]), None);
    }

    #[test]
    fn bad_frames_are_typed_errors() {
        assert_eq!(Metrics::compute(&[]), Err(MetricsError::Empty));
        let mut f = tiny_set();
        f[1].fused = Some([0.0, 0.0, 0.0]);
        assert!(matches!(
            Metrics::compute(&f),
            Err(MetricsError::BadVector { field: "fused", .. })
        ));
        let mut f = tiny_set();
        f[0].gt = [f64::NAN, 0.0, 1.0];
        assert!(Metrics::compute(&f).is_err());
        let mut f = tiny_set();
        f[0].tau = Some(1.5);
        assert!(matches!(
            Metrics::compute(&f),
            Err(MetricsError::BadScalar { field: "tau", .. })
        ));
        let mut f = tiny_set();
        f[0].nongravity_ratio = f64::INFINITY;
        assert!(Metrics::compute(&f).is_err());
    }
}
