//! Recordings: camera frames with poses and an IMU stream, read from and written to the layouts
//! real tools produce — Stray Scanner exports ([`stray`]) and EuRoC / TUM-VI ASL folders
//! ([`euroc`]).
//!
//! Every reader converts its file conventions into one in-memory form, so labels and priors are
//! computed by one code path ([`crate::labels`], [`crate::sequence_prior`]):
//! - world frame **Z up** (ARKit's Y-up world is rotated: `(x, y, z)_Yup → (x, −z, y)_Zup`);
//! - camera poses as the rotation **CV camera frame → world** (camera X right, Y down, Z forward);
//! - IMU samples as specific force in m/s² and rates in rad/s, body frame of the IMU, on the same
//!   clock as the frames (seconds).
pub mod euroc;
pub mod stray;
pub mod video;

use std::path::PathBuf;

use gravcal_nostd::nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

use crate::imu_csv::ImuTable;

/// Rotation ARKit's Y-up world → a Z-up world (same X; Y-up becomes Z-up).
pub fn y_up_to_z_up() -> Rotation3<f64> {
    Rotation3::from_matrix_unchecked(Matrix3::new(1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0))
}

/// The camera frame a file's pose quaternions are expressed in.
///
/// ARKit documents its camera frame as X right, Y up, Z backward (toward the viewer); the paper
/// writes X right, Y down, Z forward. Stray Scanner stores ARKit's `camera.transform`, so
/// [`PoseFrame::Arkit`] is the default of the Stray reader; choose [`PoseFrame::Cv`] for exports
/// that were already converted.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum PoseFrame {
    /// X right, Y up, Z backward (ARKit, OpenGL).
    #[default]
    Arkit,
    /// X right, Y down, Z forward (OpenCV, EuRoC cameras).
    Cv,
}

impl PoseFrame {
    /// Rotation from the CV camera frame into this frame (its own inverse).
    pub fn from_cv(self) -> Rotation3<f64> {
        match self {
            Self::Cv => Rotation3::identity(),
            Self::Arkit => Rotation3::from_matrix_unchecked(Matrix3::from_diagonal(&Vector3::new(
                1.0, -1.0, -1.0,
            ))),
        }
    }
}

/// Which layout a recording came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub enum Format {
    /// Stray Scanner export.
    Stray,
    /// EuRoC / TUM-VI ASL folder.
    Euroc,
}

/// One camera frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// Frame number as the file names it.
    pub index: u64,
    /// Time, s, on the IMU's clock.
    pub t_s: f64,
    /// Orientation: CV camera frame → Z-up world.
    pub r_world_cam: UnitQuaternion<f64>,
    /// The image, if the recording has one for this frame.
    pub image: Option<PathBuf>,
}

/// A recording in the canonical in-memory form (see the module docs).
#[derive(Clone, Debug)]
pub struct Recording {
    /// Name (the folder name).
    pub name: String,
    /// The folder.
    pub root: PathBuf,
    /// Layout it was read from.
    pub format: Format,
    /// Frames in time order.
    pub frames: Vec<Frame>,
    /// The IMU stream.
    pub imu: ImuTable,
    /// Camera intrinsics file, if present (`camera_matrix.csv` or `cam0/sensor.yaml`).
    pub camera_file: Option<PathBuf>,
    /// A calibrated IMU → camera rotation into the output camera frame (X right, Y forward,
    /// Z up), when the recording carries one (EuRoC / TUM-VI: `cam0`'s `T_BS`, the body frame
    /// being the IMU's). The per-sequence prior fits its own by Procrustes and falls back on
    /// this one only where the fit cannot observe the rotation (a level flight).
    pub imu_to_cam: Option<Rotation3<f64>>,
}

/// Why a recording could not be read. Every variant names the recording's folder or file.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    /// A required file is missing.
    #[error("{path}: missing (expected in a {format:?} recording)")]
    Missing {
        /// The file.
        path: PathBuf,
        /// Layout expected.
        format: Format,
    },
    /// A file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A row or field is malformed.
    #[error("{path}: line {line}: {message}")]
    Malformed {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: u64,
        /// What was wrong.
        message: String,
    },
    /// The IMU file is unusable.
    #[error(transparent)]
    Imu(#[from] crate::imu_csv::ImuCsvError),
    /// Timestamps do not increase.
    #[error("{path}: line {line}: timestamp {t} is not after the previous one ({prev})")]
    NonMonotonic {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: u64,
        /// This timestamp.
        t: f64,
        /// The previous one.
        prev: f64,
    },
    /// The frame list and the images disagree.
    #[error("{path}: {poses} poses but {images} images")]
    FrameCountMismatch {
        /// The image folder.
        path: PathBuf,
        /// Pose rows.
        poses: usize,
        /// Image files.
        images: usize,
    },
    /// `rgb.mp4` could not be decoded.
    #[error(transparent)]
    Video(#[from] video::VideoError),
    /// The recording has no usable frame.
    #[error("{path}: no frames")]
    NoFrames {
        /// The folder.
        path: PathBuf,
    },
}

impl RecordingError {
    pub(crate) fn io(path: &std::path::Path, source: std::io::Error) -> Self {
        Self::Io {
            path: path.to_path_buf(),
            source,
        }
    }
}

/// Reads a recording folder, detecting its layout (`odometry.csv` → Stray, `mav0/` → EuRoC).
pub fn read_recording(
    root: &std::path::Path,
    pose_frame: PoseFrame,
) -> Result<Recording, RecordingError> {
    if root.join("mav0").is_dir() {
        euroc::read(root)
    } else {
        stray::read(root, pose_frame)
    }
}

/// Parses a float field, or explains why not.
pub(crate) fn parse_f64(field: Option<&str>, name: &str) -> Result<f64, String> {
    let s = field
        .ok_or_else(|| format!("missing field `{name}`"))?
        .trim();
    let v: f64 = s
        .parse()
        .map_err(|_| format!("field `{name}` = `{s}` is not a number"))?;
    if v.is_finite() {
        Ok(v)
    } else {
        Err(format!("field `{name}` = `{s}` is not finite"))
    }
}

/// A unit quaternion from (w, x, y, z), or why not.
pub(crate) fn unit_quaternion(
    w: f64,
    x: f64,
    y: f64,
    z: f64,
) -> Result<UnitQuaternion<f64>, String> {
    let q = gravcal_nostd::nalgebra::Quaternion::new(w, x, y, z);
    let n = q.norm();
    if (n - 1.0).abs() > 0.01 {
        return Err(format!(
            "quaternion ({w}, {x}, {y}, {z}) has norm {n:.4}, not 1"
        ));
    }
    Ok(UnitQuaternion::from_quaternion(q))
}
