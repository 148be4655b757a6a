//! The IMU prior of a recording at its frame times (paper section 3.3): Mahony over the whole
//! IMU stream at its own rate, `g_imu` interpolated at each frame time, `R_imu→cam` fitted once
//! per sequence by streaming Procrustes against the labels, then `g_prior = R_imu→cam g_imu`
//! in the output camera frame, with the prior error, the non-gravity ratio and the tilt.
//!
//! Procrustes cannot observe the rotation about gravity when the gravity directions barely
//! move (a level flight: spread under [`gravcal_nostd::procrustes`]'s minimum); a recording that
//! carries a calibrated rotation ([`Recording::imu_to_cam`], EuRoC's `T_BS`) then uses that one
//! ([`ImuCamSource::Calibrated`]); one that does not is refused with the fit's error.
use gravcal_nostd::geometry::angle_rad_f64;
use gravcal_nostd::mahony::MahonySettings;
use gravcal_nostd::nalgebra::Vector3;
use gravcal_nostd::procrustes::{Procrustes, ProcrustesError, ProcrustesFit};

use crate::labels::{gravity_label, tilt_deg};
use crate::prior::{PriorRow, Rejections, run_prior};
use crate::recording::Recording;

/// Largest gap between two accepted filter samples that a frame time may fall into, s.
pub const MAX_INTERPOLATION_GAP_S: f64 = 0.1;

/// One frame's label and prior, vectors in the output camera frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FramePrior {
    /// Frame number.
    pub index: u64,
    /// Time, s.
    pub t_s: f64,
    /// Ground-truth gravity (label).
    pub g_gt: Vector3<f64>,
    /// The prior, rotated into the camera frame.
    pub g_prior: Vector3<f64>,
    /// The filter's gravity in the IMU body frame.
    pub g_imu: Vector3<f64>,
    /// Angle between prior and label, degrees.
    pub prior_err_deg: f64,
    /// `|a|/g − 1` at the frame time.
    pub nongravity_ratio: f64,
    /// Tilt of the label, degrees.
    pub tilt_deg: f64,
}

/// Where a sequence's IMU → camera rotation came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ImuCamSource {
    /// Fitted by Procrustes against the labels (the paper's way, and the default).
    Procrustes,
    /// The recording's calibration, because the fit could not observe the rotation.
    Calibrated,
}

/// A recording's priors.
#[derive(Clone, Debug)]
pub struct SequencePrior {
    /// Frames with a prior, in order.
    pub frames: Vec<FramePrior>,
    /// The IMU → camera rotation, with the residual and spread of the pairs under it.
    pub fit: ProcrustesFit,
    /// Where [`SequencePrior::fit`]'s rotation came from.
    pub imu_to_cam_source: ImuCamSource,
    /// Frames dropped because no filter output brackets their time.
    pub frames_without_imu: usize,
    /// IMU samples the filter rejected.
    pub rejected: Rejections,
}

/// Why a recording has no prior.
#[derive(Debug, thiserror::Error)]
pub enum SequencePriorError {
    /// The IMU stream does not cover the frames.
    #[error(
        "no frame time falls inside the IMU stream ({frames} frames, IMU {imu_start:.3}-{imu_end:.3} s)"
    )]
    NoOverlap {
        /// Frames in the recording.
        frames: usize,
        /// First IMU time, s.
        imu_start: f64,
        /// Last IMU time, s.
        imu_end: f64,
    },
    /// The IMU → camera rotation could not be fitted.
    #[error("IMU→camera rotation: {0}")]
    Procrustes(#[from] ProcrustesError),
}

/// `g_imu` and `r` at `t` by linear interpolation between the bracketing accepted rows.
fn at_time(rows: &[PriorRow], t: f64) -> Option<(Vector3<f64>, f64)> {
    let i = rows.partition_point(|r| r.t_s <= t);
    if i == 0 {
        return None;
    }
    let a = &rows[i - 1];
    let ga = Vector3::from(a.g_body).cast::<f64>();
    if a.t_s == t {
        return Some((ga, a.nongravity_ratio as f64));
    }
    let b = rows.get(i)?;
    if b.t_s - a.t_s > MAX_INTERPOLATION_GAP_S {
        return None;
    }
    let s = (t - a.t_s) / (b.t_s - a.t_s);
    let gb = Vector3::from(b.g_body).cast::<f64>();
    let g = (ga * (1.0 - s) + gb * s).try_normalize(1e-12)?;
    Some((
        g,
        a.nongravity_ratio as f64 * (1.0 - s) + b.nongravity_ratio as f64 * s,
    ))
}

/// Computes labels and priors for every frame of `rec`.
pub fn sequence_prior(
    rec: &Recording,
    settings: MahonySettings,
) -> Result<SequencePrior, SequencePriorError> {
    let run = run_prior(&rec.imu, settings);
    let mut pairs = Vec::with_capacity(rec.frames.len());
    let mut without = 0;
    for f in &rec.frames {
        match at_time(&run.rows, f.t_s) {
            Some((g_imu, r)) => pairs.push((f, gravity_label(&f.r_world_cam), g_imu, r)),
            None => without += 1,
        }
    }
    if pairs.is_empty() {
        let (imu_start, imu_end) = match (rec.imu.rows.first(), rec.imu.rows.last()) {
            (Some(a), Some(b)) => (a.t_s, b.t_s),
            _ => (f64::NAN, f64::NAN),
        };
        return Err(SequencePriorError::NoOverlap {
            frames: rec.frames.len(),
            imu_start,
            imu_end,
        });
    }
    let mut p = Procrustes::new();
    for (_, g_gt, g_imu, _) in &pairs {
        p.add(&g_gt.cast::<f32>(), &g_imu.cast::<f32>())?;
    }
    let (fit, imu_to_cam_source) = match (p.solve(), rec.imu_to_cam) {
        (Ok(fit), _) => (fit, ImuCamSource::Procrustes),
        (Err(ProcrustesError::Degenerate { spread_deg, .. }), Some(r_imu_to_cam)) => {
            let sq: f64 = pairs
                .iter()
                .map(|(_, g_gt, g_imu, _)| angle_rad_f64(&(r_imu_to_cam * g_imu), g_gt).powi(2))
                .sum();
            let fit = ProcrustesFit {
                r_imu_to_cam,
                rms_residual_deg: (sq / pairs.len() as f64).sqrt().to_degrees(),
                spread_deg,
                pairs: pairs.len() as u32,
            };
            (fit, ImuCamSource::Calibrated)
        }
        (Err(e), _) => return Err(e.into()),
    };
    let frames = pairs
        .into_iter()
        .map(|(f, g_gt, g_imu, r)| {
            let g_prior = fit.r_imu_to_cam * g_imu;
            FramePrior {
                index: f.index,
                t_s: f.t_s,
                g_gt,
                g_prior,
                g_imu,
                prior_err_deg: angle_rad_f64(&g_prior, &g_gt).to_degrees(),
                nongravity_ratio: r,
                tilt_deg: tilt_deg(&g_gt),
            }
        })
        .collect();
    Ok(SequencePrior {
        frames,
        fit,
        imu_to_cam_source,
        frames_without_imu: without,
        rejected: run.rejected,
    })
}
