//! Stray Scanner exports (the iPhone app the paper recorded with).
//!
//! Layout (as the app writes it):
//! ```text
//! odometry.csv       timestamp, frame, x, y, z, qx, qy, qz, qw   (s, -, m, camera → world rotation)
//! imu.csv            timestamp, a_x, a_y, a_z, alpha_x, alpha_y, alpha_z
//! camera_matrix.csv  3 × 3 intrinsics, comma-separated
//! rgb/               000000.png … (or rgb.mp4, the app's HEVC video, decoded by ffmpeg: see
//!                    [`super::video`]; an rgb/ folder wins when both exist)
//! ```
//! World: ARKit's Y-up. The pose's camera frame is a reader option ([`PoseFrame`]), ARKit's
//! (X right, Y up, Z backward) by default.
//!
//! Accelerometer units: CoreMotion reports g, some exports m/s². The reader looks at the median
//! magnitude: ≈ 1 → g (scaled by 9.80665), ≈ 9.8 → m/s²; anything else is an error. The sign
//! is a reader option too ([`AccelSign`]); the default, specific force, is what this project's
//! writer produces (+9.81 on the up axis at rest).
use std::io::Write;
use std::path::{Path, PathBuf};

use gravcal_nostd::nalgebra::{Matrix3, UnitQuaternion, Vector3};

use super::{
    Format, Frame, PoseFrame, Recording, RecordingError, parse_f64, unit_quaternion, y_up_to_z_up,
};
use crate::imu_csv::{ImuLayout, ImuRow, ImuTable, parse_imu_csv};

/// Sign convention of `imu.csv`'s accelerometer columns.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum AccelSign {
    /// Specific force: +g on the up axis at rest.
    #[default]
    SpecificForce,
    /// Acceleration with gravity, iOS CoreMotion's sign: −g on the up axis at rest.
    Acceleration,
}

/// Reader options.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct StrayOptions {
    /// Camera frame of the pose quaternions.
    pub pose_frame: PoseFrame,
    /// Sign of the accelerometer columns.
    pub accel_sign: AccelSign,
    /// Where `rgb.mp4` is decoded to (`None`: [`super::video::default_cache_dir`]).
    pub video_cache: Option<PathBuf>,
}

const IMU_COLUMNS: [&str; 7] = [
    "timestamp",
    "alpha_x",
    "alpha_y",
    "alpha_z",
    "a_x",
    "a_y",
    "a_z",
];

/// Reads a Stray Scanner export with default options except the pose frame.
pub fn read(root: &Path, pose_frame: PoseFrame) -> Result<Recording, RecordingError> {
    read_with(
        root,
        &StrayOptions {
            pose_frame,
            ..Default::default()
        },
    )
}

/// Reads a Stray Scanner export.
pub fn read_with(root: &Path, opts: &StrayOptions) -> Result<Recording, RecordingError> {
    let odo = root.join("odometry.csv");
    let imu_path = root.join("imu.csv");
    for p in [&odo, &imu_path] {
        if !p.is_file() {
            return Err(RecordingError::Missing {
                path: p.clone(),
                format: Format::Stray,
            });
        }
    }
    let mut frames = read_odometry(&odo, opts.pose_frame)?;
    if frames.is_empty() {
        return Err(RecordingError::NoFrames {
            path: root.to_path_buf(),
        });
    }
    let imu_bytes = std::fs::read(&imu_path).map_err(|e| RecordingError::io(&imu_path, e))?;
    let imu = parse_imu(&imu_bytes, &imu_path, opts.accel_sign)?;
    let rgb = root.join("rgb");
    let video = root.join("rgb.mp4");
    let images = if rgb.is_dir() {
        let mut images: Vec<PathBuf> = std::fs::read_dir(&rgb)
            .map_err(|e| RecordingError::io(&rgb, e))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| {
                p.extension()
                    .is_some_and(|x| x == "png" || x == "jpg" || x == "jpeg")
            })
            .collect();
        images.sort();
        Some((rgb, images))
    } else if video.is_file() {
        let cache = match &opts.video_cache {
            Some(c) => c.clone(),
            None => super::video::default_cache_dir()?,
        };
        let images = super::video::decode_frames(&video, &cache)?;
        Some((video, images))
    } else {
        None
    };
    if let Some((source, images)) = images {
        if images.len() != frames.len() {
            return Err(RecordingError::FrameCountMismatch {
                path: source,
                poses: frames.len(),
                images: images.len(),
            });
        }
        for (f, img) in frames.iter_mut().zip(images) {
            f.image = Some(img);
        }
    }
    let camera = root.join("camera_matrix.csv");
    Ok(Recording {
        name: root
            .file_name()
            .map_or_else(String::new, |n| n.to_string_lossy().into_owned()),
        root: root.to_path_buf(),
        format: Format::Stray,
        frames,
        imu,
        camera_file: camera.is_file().then_some(camera),
        imu_to_cam: None,
    })
}

/// Parses a Stray `imu.csv` (its bytes; `path` names it in errors): decides the accelerometer
/// unit from the data, then reads with the right scale and sign.
pub fn parse_imu(
    bytes: &[u8],
    path: &Path,
    accel_sign: AccelSign,
) -> Result<ImuTable, RecordingError> {
    let probe = parse_imu_csv(
        bytes,
        path,
        &ImuLayout {
            columns: IMU_COLUMNS,
            time_scale: 1.0,
            accel_scale: 1.0,
        },
        &[],
        &[],
    )?;
    let unit = accel_unit(&probe.rows).map_err(|message| RecordingError::Malformed {
        path: path.to_path_buf(),
        line: 0,
        message,
    })?;
    let sign = match accel_sign {
        AccelSign::SpecificForce => 1.0,
        AccelSign::Acceleration => -1.0,
    };
    Ok(parse_imu_csv(
        bytes,
        path,
        &ImuLayout {
            columns: IMU_COLUMNS,
            time_scale: 1.0,
            accel_scale: unit * sign,
        },
        &[],
        &[],
    )?)
}

/// Median specific force a recording may have, in g: from a phone at rest or in the hand (≈ 1)
/// to a racing quadrotor's sustained thrust (≈ 2-3). In g units the median lies in this range,
/// in m/s² in 9.81 times it; the two do not overlap, so the unit is never a guess.
const MEDIAN_SPECIFIC_FORCE_G: std::ops::Range<f64> = 0.5..4.0;

/// The accelerometer's unit, m/s² per file unit, from the median magnitude
/// ([`MEDIAN_SPECIFIC_FORCE_G`]).
fn accel_unit(rows: &[ImuRow]) -> Result<f64, String> {
    let mut mags: Vec<f64> = rows
        .iter()
        .map(|r| Vector3::from(r.accel_m_s2).cast::<f64>().norm())
        .collect();
    if mags.is_empty() {
        return Err("no accelerometer samples".into());
    }
    mags.sort_by(f64::total_cmp);
    let median = mags[mags.len() / 2];
    let g = gravcal_nostd::mahony::STANDARD_GRAVITY as f64;
    let r = MEDIAN_SPECIFIC_FORCE_G;
    if r.contains(&median) {
        Ok(g)
    } else if (r.start * g..r.end * g).contains(&median) {
        Ok(1.0)
    } else {
        Err(format!(
            "median accelerometer magnitude {median:.3} is neither {}-{} (g) nor {:.1}-{:.1} \
             (m/s²): unknown unit",
            r.start,
            r.end,
            r.start * g,
            r.end * g
        ))
    }
}

fn read_odometry(path: &Path, pose_frame: PoseFrame) -> Result<Vec<Frame>, RecordingError> {
    let file = std::fs::File::open(path).map_err(|e| RecordingError::io(path, e))?;
    parse_odometry(file, path, pose_frame)
}

/// Parses a Stray `odometry.csv` from any reader; `path` names it in errors.
pub fn parse_odometry<R: std::io::Read>(
    input: R,
    path: &Path,
    pose_frame: PoseFrame,
) -> Result<Vec<Frame>, RecordingError> {
    let mut rdr = csv::ReaderBuilder::new()
        .has_headers(true)
        .trim(csv::Trim::All)
        .from_reader(input);
    let malformed = |line: u64, message: String| RecordingError::Malformed {
        path: path.to_path_buf(),
        line,
        message,
    };
    let header: Vec<String> = rdr
        .headers()
        .map_err(|e| malformed(1, e.to_string()))?
        .iter()
        .map(|s| s.trim().to_string())
        .collect();
    let col = |name: &str| {
        header.iter().position(|h| h == name).ok_or_else(|| {
            malformed(
                1,
                format!("missing column `{name}` (header: {})", header.join(",")),
            )
        })
    };
    let idx = [
        col("timestamp")?,
        col("frame")?,
        col("qx")?,
        col("qy")?,
        col("qz")?,
        col("qw")?,
    ];
    let world = y_up_to_z_up();
    let cam_fix = pose_frame.from_cv();
    let mut frames: Vec<Frame> = Vec::new();
    for rec in rdr.records() {
        let rec =
            rec.map_err(|e| malformed(e.position().map_or(0, |p| p.line()), e.to_string()))?;
        let line = rec.position().map_or(0, |p| p.line());
        let field =
            |i: usize, name: &str| parse_f64(rec.get(idx[i]), name).map_err(|m| malformed(line, m));
        let t = field(0, "timestamp")?;
        let frame = field(1, "frame")?;
        if frame < 0.0 || frame.fract() != 0.0 {
            return Err(malformed(
                line,
                format!("frame `{frame}` is not a frame number"),
            ));
        }
        let (qx, qy, qz, qw) = (
            field(2, "qx")?,
            field(3, "qy")?,
            field(4, "qz")?,
            field(5, "qw")?,
        );
        let q = unit_quaternion(qw, qx, qy, qz).map_err(|m| malformed(line, m))?;
        if let Some(prev) = frames.last()
            && t <= prev.t_s
        {
            return Err(RecordingError::NonMonotonic {
                path: path.to_path_buf(),
                line,
                t,
                prev: prev.t_s,
            });
        }
        // CV camera → file camera → Y-up world → Z-up world.
        let r_world_cam =
            UnitQuaternion::from_rotation_matrix(&(world * q.to_rotation_matrix() * cam_fix));
        frames.push(Frame {
            index: frame as u64,
            t_s: t,
            r_world_cam,
            image: None,
        });
    }
    Ok(frames)
}

/// What [`write`] needs for one frame.
#[derive(Clone, Copy, Debug)]
pub struct FrameOut {
    /// Frame number.
    pub index: u64,
    /// Time, s.
    pub t_s: f64,
    /// Orientation CV camera frame → Z-up world.
    pub r_world_cam: UnitQuaternion<f64>,
    /// Position in the Z-up world, m.
    pub position_m: Vector3<f64>,
}

/// Writes `odometry.csv`, `imu.csv` and `camera_matrix.csv` in the Stray layout (ARKit Y-up
/// world, poses in `pose_frame`, accelerometer as specific force in m/s²). Images are written
/// by the caller into `rgb/`. Each file is written atomically.
pub fn write(
    root: &Path,
    frames: &[FrameOut],
    imu: &[ImuRow],
    intrinsics: &Matrix3<f64>,
    pose_frame: PoseFrame,
) -> std::io::Result<()> {
    std::fs::create_dir_all(root)?;
    let z_to_y = y_up_to_z_up().inverse();
    let cam_fix = pose_frame.from_cv();
    crate::atomic::write_atomic(&root.join("odometry.csv"), |w| {
        writeln!(w, "timestamp, frame, x, y, z, qx, qy, qz, qw")?;
        for f in frames {
            let r = z_to_y * f.r_world_cam.to_rotation_matrix() * cam_fix.inverse();
            let q = UnitQuaternion::from_rotation_matrix(&r);
            let p = z_to_y * f.position_m;
            writeln!(
                w,
                "{:.9}, {}, {:.6}, {:.6}, {:.6}, {:.9}, {:.9}, {:.9}, {:.9}",
                f.t_s, f.index, p.x, p.y, p.z, q.i, q.j, q.k, q.w
            )?;
        }
        Ok::<(), std::io::Error>(())
    })?;
    crate::atomic::write_atomic(&root.join("imu.csv"), |w| {
        writeln!(w, "timestamp, a_x, a_y, a_z, alpha_x, alpha_y, alpha_z")?;
        for r in imu {
            let (a, g) = (r.accel_m_s2, r.gyro_rad_s);
            writeln!(
                w,
                "{:.9}, {}, {}, {}, {}, {}, {}",
                r.t_s, a[0], a[1], a[2], g[0], g[1], g[2]
            )?;
        }
        Ok::<(), std::io::Error>(())
    })?;
    crate::atomic::write_atomic(&root.join("camera_matrix.csv"), |w| {
        for r in 0..3 {
            writeln!(
                w,
                "{},{},{}",
                intrinsics[(r, 0)],
                intrinsics[(r, 1)],
                intrinsics[(r, 2)]
            )?;
        }
        Ok::<(), std::io::Error>(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rows(median: f32) -> Vec<ImuRow> {
        [0.9f32, 1.0, 1.1]
            .iter()
            .enumerate()
            .map(|(i, k)| ImuRow {
                t_s: i as f64,
                gyro_rad_s: [0.0; 3],
                accel_m_s2: [0.0, 0.6 * k * median, -0.8 * k * median],
            })
            .collect()
    }

    #[test]
    fn accelerometer_unit_from_phones_to_racing_quadrotors() {
        let g = gravcal_nostd::mahony::STANDARD_GRAVITY as f64;
        // A phone (≈ 1 g) and a racer's sustained thrust (≈ 2-3 g), in either unit.
        for median_g in [1.0f32, 2.1, 3.5] {
            assert_eq!(accel_unit(&rows(median_g)), Ok(g), "{median_g} g in g");
            let in_m_s2 = median_g * g as f32;
            assert_eq!(accel_unit(&rows(in_m_s2)), Ok(1.0), "{median_g} g in m/s²");
        }
        // Nothing a body in flight or in the hand measures: refused, naming both ranges.
        for bad in [0.1f32, 4.5, 60.0] {
            let e = accel_unit(&rows(bad)).unwrap_err();
            assert!(e.contains("unknown unit") && e.contains("0.5-4 (g)"), "{e}");
        }
        assert!(accel_unit(&[]).is_err());
    }
}
