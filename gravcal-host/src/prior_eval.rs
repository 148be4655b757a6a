//! Scoring the IMU prior against a reference: per-sample angle between the filter's up direction
//! (`−g_body`) and the true up direction in the body frame.
//!
//! The reference is found by column name, so one code path scores:
//! - **simulated** streams (`gravcal simulate-imu`): `true_g_x, true_g_y, true_g_z`, the true
//!   gravity direction in the body frame;
//! - **BROAD** trials: `ref_qw, ref_qx, ref_qy, ref_qz`, the motion-capture orientation body → ENU,
//!   so up in the body frame is `Rᵀ e_z`;
//! - **Tyrex** iPhone trials: `ref_up_x, ref_up_y, ref_up_z`, the true up in the phone frame, and
//!   `os_up_x, os_up_y, os_up_z`, the phone OS's own estimate, scored beside ours.
//!
//! Where a `movement` column exists, only rows with `movement = 1` are scored (the datasets'
//! evaluated phase); rows with an empty reference are skipped.

use std::path::Path;

use gravcal_nostd::geometry::angle_rad_f64;
use gravcal_nostd::nalgebra::{Quaternion, UnitQuaternion, Vector3};

use crate::imu_csv::{ImuCsvError, ImuTable, read_header, read_imu_csv};
use crate::prior::PriorRun;
use crate::stats::ErrorStats;

/// The kind of reference a file carries.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reference {
    /// `true_g_*`: gravity direction in the body frame (simulator).
    TrueGravity,
    /// `ref_q*`: orientation body → Z-up world (BROAD).
    Quaternion,
    /// `ref_up_*`: up direction in the body frame (Tyrex).
    UpVector,
}

const TRUE_G: [&str; 3] = ["true_g_x", "true_g_y", "true_g_z"];
const REF_Q: [&str; 4] = ["ref_qw", "ref_qx", "ref_qy", "ref_qz"];
const REF_UP: [&str; 3] = ["ref_up_x", "ref_up_y", "ref_up_z"];
const OS_UP: [&str; 3] = ["os_up_x", "os_up_y", "os_up_z"];
const MOVEMENT: &str = "movement";

impl Reference {
    /// The reference found in a header, if any (first match in the order above).
    pub fn detect(header: &[String]) -> Option<Reference> {
        let has = |cols: &[&str]| cols.iter().all(|c| header.iter().any(|h| h == c));
        if has(&TRUE_G) {
            Some(Self::TrueGravity)
        } else if has(&REF_Q) {
            Some(Self::Quaternion)
        } else if has(&REF_UP) {
            Some(Self::UpVector)
        } else {
            None
        }
    }

    fn columns(self) -> &'static [&'static str] {
        match self {
            Self::TrueGravity => &TRUE_G,
            Self::Quaternion => &REF_Q,
            Self::UpVector => &REF_UP,
        }
    }
}

/// An IMU file read with whatever reference it has.
#[derive(Clone, Debug)]
pub struct ReferencedStream {
    /// The samples and the reference columns.
    pub table: ImuTable,
    /// Which reference, if any.
    pub reference: Option<Reference>,
}

/// Reads an IMU CSV together with its reference columns (if any), `movement` and `os_up_*`.
pub fn read_with_reference(path: &Path) -> Result<ReferencedStream, ImuCsvError> {
    let header = read_header(path)?;
    let reference = Reference::detect(&header);
    let mut optional: Vec<&str> = vec![MOVEMENT];
    optional.extend(OS_UP);
    let required = reference.map_or(&[][..], |r| r.columns());
    let table = read_imu_csv(path, required, &optional)?;
    Ok(ReferencedStream { table, reference })
}

/// Errors of the prior and, where the file has it, of the phone OS's estimate.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct PriorScore {
    /// Our filter, degrees.
    pub ours: ErrorStats,
    /// The OS's estimate on the same rows, degrees (Tyrex only).
    pub os: Option<ErrorStats>,
    /// Rows that had a valid reference in the evaluated phase.
    pub rows_scored: usize,
}

/// Per-sample error of the filter's up direction, degrees, for the scored rows (input index, error).
pub fn per_sample_errors(stream: &ReferencedStream, run: &PriorRun) -> Vec<(usize, f64)> {
    let Some(reference) = stream.reference else {
        return Vec::new();
    };
    let t = &stream.table;
    let movement = t.extra(MOVEMENT);
    let cols: Vec<&[Option<f64>]> = reference
        .columns()
        .iter()
        .filter_map(|c| t.extra(c))
        .collect();
    let mut out = Vec::with_capacity(run.rows.len());
    for r in &run.rows {
        let i = r.index;
        if let Some(m) = movement
            && m[i] != Some(1.0)
        {
            continue;
        }
        let Some(up_ref) = reference_up(reference, &cols, i) else {
            continue;
        };
        let up_est = -Vector3::from(r.g_body).cast::<f64>();
        out.push((i, angle_rad_f64(&up_est, &up_ref).to_degrees()));
    }
    out
}

fn reference_up(reference: Reference, cols: &[&[Option<f64>]], i: usize) -> Option<Vector3<f64>> {
    let vals: Option<Vec<f64>> = cols.iter().map(|c| c[i]).collect();
    let v = vals?;
    let up = match reference {
        Reference::TrueGravity => -Vector3::new(v[0], v[1], v[2]),
        Reference::UpVector => Vector3::new(v[0], v[1], v[2]),
        Reference::Quaternion => {
            let q = Quaternion::new(v[0], v[1], v[2], v[3]);
            if q.norm().is_nan() || q.norm() <= 0.5 {
                return None;
            }
            UnitQuaternion::from_quaternion(q).inverse_transform_vector(&Vector3::z())
        }
    };
    (up.norm() > 0.5).then_some(up)
}

/// Scores a prior run against the stream's reference (and the OS estimate where present).
pub fn score(stream: &ReferencedStream, run: &PriorRun) -> Option<PriorScore> {
    stream.reference?;
    let errs = per_sample_errors(stream, run);
    let ours = ErrorStats::of(&errs.iter().map(|(_, e)| *e).collect::<Vec<_>>());
    let t = &stream.table;
    let os = match (
        t.extra(OS_UP[0]),
        t.extra(OS_UP[1]),
        t.extra(OS_UP[2]),
        stream.reference,
    ) {
        (Some(x), Some(y), Some(z), Some(reference)) => {
            let cols: Vec<&[Option<f64>]> = reference
                .columns()
                .iter()
                .filter_map(|c| t.extra(c))
                .collect();
            let e: Vec<f64> = errs
                .iter()
                .filter_map(|&(i, _)| {
                    let os = Vector3::new(x[i]?, y[i]?, z[i]?);
                    let up = reference_up(reference, &cols, i)?;
                    Some(angle_rad_f64(&os, &up).to_degrees())
                })
                .collect();
            Some(ErrorStats::of(&e))
        }
        _ => None,
    };
    Some(PriorScore {
        ours,
        os,
        rows_scored: errs.len(),
    })
}
