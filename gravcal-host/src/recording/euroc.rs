//! EuRoC / TUM-VI recordings in the ASL layout.
//!
//! ```text
//! mav0/imu0/data.csv      #timestamp [ns], w_RS_S_x..z [rad s^-1], a_RS_S_x..z [m s^-2]
//! mav0/cam0/data.csv      #timestamp [ns], filename
//! mav0/cam0/data/*.png
//! mav0/cam0/sensor.yaml   T_BS (camera → body), intrinsics, distortion
//! mav0/state_groundtruth_estimate0/data.csv   (EuRoC)  or  mav0/mocap0/data.csv (TUM-VI):
//!                         #timestamp [ns], p_RS_R_x..z [m], q_RS_w, q_RS_x..z  (body → world)
//! ```
//! World Z up; the body frame is the IMU's (`imu0` has `T_BS` = identity in both datasets); the
//! camera frame is the CV one (X right, Y down, Z forward). Ground truth is interpolated (slerp)
//! at each camera timestamp; frames outside the ground-truth span are dropped and counted in
//! the recording's notes (EuRoC's ground truth starts after the cameras).
use std::io::Write;
use std::path::Path;

use gravcal_nostd::nalgebra::{Matrix3, Matrix4, Rotation3, UnitQuaternion, Vector3};

use super::{Format, Frame, Recording, RecordingError, parse_f64, unit_quaternion};
use crate::imu_csv::{ImuLayout, ImuRow, normalize_column, read_imu_csv_with};

const IMU_COLUMNS: [&str; 7] = [
    "timestamp",
    "w_RS_S_x",
    "w_RS_S_y",
    "w_RS_S_z",
    "a_RS_S_x",
    "a_RS_S_y",
    "a_RS_S_z",
];

/// How `imu0/data.csv` is read: EuRoC's columns, nanoseconds, m/s².
pub const IMU_LAYOUT: ImuLayout = ImuLayout {
    columns: IMU_COLUMNS,
    time_scale: 1e-9,
    accel_scale: 1.0,
};

/// A ground-truth pose sample: time (s) and body → world orientation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoseSample {
    /// Time, s.
    pub t_s: f64,
    /// Orientation body → world.
    pub r_world_body: UnitQuaternion<f64>,
    /// Position, m.
    pub position_m: Vector3<f64>,
}

/// Reads an ASL folder (the folder that contains `mav0/`).
pub fn read(root: &Path) -> Result<Recording, RecordingError> {
    let mav = root.join("mav0");
    let imu_path = mav.join("imu0/data.csv");
    let cam_csv = mav.join("cam0/data.csv");
    let cam_yaml = mav.join("cam0/sensor.yaml");
    for p in [&imu_path, &cam_csv, &cam_yaml] {
        if !p.is_file() {
            return Err(RecordingError::Missing {
                path: p.clone(),
                format: Format::Euroc,
            });
        }
    }
    let gt_path = ["state_groundtruth_estimate0/data.csv", "mocap0/data.csv"]
        .iter()
        .map(|p| mav.join(p))
        .find(|p| p.is_file())
        .ok_or_else(|| RecordingError::Missing {
            path: mav.join("state_groundtruth_estimate0/data.csv (or mocap0/data.csv)"),
            format: Format::Euroc,
        })?;
    let imu = read_imu_csv_with(&imu_path, &IMU_LAYOUT, &[], &[])?;
    let yaml = std::fs::read_to_string(&cam_yaml).map_err(|e| RecordingError::io(&cam_yaml, e))?;
    let r_body_cam = t_bs_rotation(&yaml).map_err(|message| RecordingError::Malformed {
        path: cam_yaml.clone(),
        line: 0,
        message,
    })?;
    let gt = read_poses(&gt_path)?;
    let images = read_camera_list(&cam_csv)?;
    let mut frames = Vec::with_capacity(images.len());
    for (k, (t, name)) in images.iter().enumerate() {
        if let Some(r_wb) = interpolate(&gt, *t) {
            let r_world_cam = r_wb * r_body_cam;
            let img = mav.join("cam0/data").join(name);
            frames.push(Frame {
                index: k as u64,
                t_s: *t,
                r_world_cam,
                image: img.is_file().then_some(img),
            });
        }
    }
    if frames.is_empty() {
        return Err(RecordingError::NoFrames {
            path: root.to_path_buf(),
        });
    }
    Ok(Recording {
        name: root
            .file_name()
            .map_or_else(String::new, |n| n.to_string_lossy().into_owned()),
        root: root.to_path_buf(),
        format: Format::Euroc,
        frames,
        imu,
        camera_file: Some(cam_yaml),
        imu_to_cam: Some(crate::labels::CV_TO_OUTPUT * r_body_cam.inverse().to_rotation_matrix()),
    })
}

/// The rotation part of `T_BS` (sensor → body) in a `sensor.yaml`.
pub fn t_bs_rotation(yaml: &str) -> Result<UnitQuaternion<f64>, String> {
    let start = yaml.find("T_BS").ok_or("no `T_BS` entry")?;
    let rest = &yaml[start..];
    let data = rest.find("data").ok_or("`T_BS` has no `data`")?;
    let open = rest[data..].find('[').ok_or("`T_BS.data` is not a list")? + data;
    let close = rest[open..]
        .find(']')
        .ok_or("`T_BS.data` list is not closed")?
        + open;
    let vals: Result<Vec<f64>, _> = rest[open + 1..close]
        .split(',')
        .map(|s| s.trim().parse::<f64>())
        .collect();
    let vals = vals.map_err(|e| format!("`T_BS.data`: {e}"))?;
    if vals.len() != 16 || vals.iter().any(|v| !v.is_finite()) {
        return Err(format!(
            "`T_BS.data` has {} finite numbers, expected 16",
            vals.len()
        ));
    }
    let m = Matrix4::from_row_slice(&vals);
    let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
    if (r.transpose() * r - Matrix3::identity()).abs().max() > 1e-3 || r.determinant() < 0.0 {
        return Err("`T_BS` rotation is not a proper rotation".into());
    }
    // Closed form, renormalized: nalgebra's iterative `from_matrix` starts at the identity and
    // stays there for a rotation of exactly 180° (a camera mounted upside down).
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    Ok(UnitQuaternion::new_normalize(q.into_inner()))
}

fn read_camera_list(path: &Path) -> Result<Vec<(f64, String)>, RecordingError> {
    parse_camera_list(open(path)?, path)
}

/// Parses `cam0/data.csv` (timestamp in ns, file name) from any reader; `path` names it in
/// errors. Returns times in seconds with the file names.
pub fn parse_camera_list<R: std::io::Read>(
    input: R,
    path: &Path,
) -> Result<Vec<(f64, String)>, RecordingError> {
    let mut rdr = csv_reader(input);
    let malformed = |line: u64, message: String| RecordingError::Malformed {
        path: path.to_path_buf(),
        line,
        message,
    };
    let mut out: Vec<(f64, String)> = Vec::new();
    for rec in rdr.records() {
        let rec =
            rec.map_err(|e| malformed(e.position().map_or(0, |p| p.line()), e.to_string()))?;
        let line = rec.position().map_or(0, |p| p.line());
        let t = parse_f64(rec.get(0), "timestamp").map_err(|m| malformed(line, m))? * 1e-9;
        let name = rec
            .get(1)
            .map(str::trim)
            .filter(|s| !s.is_empty())
            .ok_or_else(|| malformed(line, "missing field `filename`".into()))?;
        if name.contains("..") || name.starts_with('/') {
            return Err(malformed(
                line,
                format!("filename `{name}` leaves the recording folder"),
            ));
        }
        if let Some((prev, _)) = out.last()
            && t <= *prev
        {
            return Err(RecordingError::NonMonotonic {
                path: path.to_path_buf(),
                line,
                t,
                prev: *prev,
            });
        }
        out.push((t, name.to_string()));
    }
    Ok(out)
}

/// Reads a ground-truth pose file (`state_groundtruth_estimate0` or `mocap0`).
pub fn read_poses(path: &Path) -> Result<Vec<PoseSample>, RecordingError> {
    parse_poses(open(path)?, path)
}

/// [`read_poses`] on any reader; `path` names the file in errors.
pub fn parse_poses<R: std::io::Read>(
    input: R,
    path: &Path,
) -> Result<Vec<PoseSample>, RecordingError> {
    let mut rdr = csv_reader(input);
    let malformed = |line: u64, message: String| RecordingError::Malformed {
        path: path.to_path_buf(),
        line,
        message,
    };
    let header: Vec<String> = rdr
        .headers()
        .map_err(|e| malformed(1, e.to_string()))?
        .iter()
        .map(normalize_column)
        .collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| h == name)
            .ok_or_else(|| malformed(1, format!("missing column `{name}`")))
    };
    let idx = [
        col("timestamp")?,
        col("p_RS_R_x")?,
        col("p_RS_R_y")?,
        col("p_RS_R_z")?,
        col("q_RS_w")?,
        col("q_RS_x")?,
        col("q_RS_y")?,
        col("q_RS_z")?,
    ];
    let mut out: Vec<PoseSample> = Vec::new();
    for rec in rdr.records() {
        let rec =
            rec.map_err(|e| malformed(e.position().map_or(0, |p| p.line()), e.to_string()))?;
        let line = rec.position().map_or(0, |p| p.line());
        let mut v = [0f64; 8];
        for (k, (slot, &i)) in v.iter_mut().zip(&idx).enumerate() {
            *slot = parse_f64(
                rec.get(i),
                ["timestamp", "p_x", "p_y", "p_z", "q_w", "q_x", "q_y", "q_z"][k],
            )
            .map_err(|m| malformed(line, m))?;
        }
        let t = v[0] * 1e-9;
        if let Some(prev) = out.last()
            && t <= prev.t_s
        {
            return Err(RecordingError::NonMonotonic {
                path: path.to_path_buf(),
                line,
                t,
                prev: prev.t_s,
            });
        }
        let q = unit_quaternion(v[4], v[5], v[6], v[7]).map_err(|m| malformed(line, m))?;
        out.push(PoseSample {
            t_s: t,
            r_world_body: q,
            position_m: Vector3::new(v[1], v[2], v[3]),
        });
    }
    Ok(out)
}

/// Slerp of the pose at `t`, or `None` outside the samples' span (or across a gap > 0.1 s).
pub fn interpolate(poses: &[PoseSample], t: f64) -> Option<UnitQuaternion<f64>> {
    let i = poses.partition_point(|p| p.t_s <= t);
    if i == 0 {
        return None;
    }
    let a = &poses[i - 1];
    if a.t_s == t {
        return Some(a.r_world_body);
    }
    let b = poses.get(i)?;
    if b.t_s - a.t_s > 0.1 {
        return None;
    }
    let s = (t - a.t_s) / (b.t_s - a.t_s);
    let q = a
        .r_world_body
        .try_slerp(&b.r_world_body, s, 1e-12)
        .unwrap_or(a.r_world_body);
    // nalgebra's slerp of two nearly equal rotations (angle ~1e-4 rad) comes out up to ~1e-9
    // off unit length (its angle comes from acos of a dot product near 1); renormalize so
    // what leaves here is unit to rounding, like every other rotation of the crate.
    Some(UnitQuaternion::new_normalize(q.into_inner()))
}

fn open(path: &Path) -> Result<std::fs::File, RecordingError> {
    std::fs::File::open(path).map_err(|e| RecordingError::io(path, e))
}

fn csv_reader<R: std::io::Read>(input: R) -> csv::Reader<R> {
    csv::ReaderBuilder::new()
        .has_headers(true)
        .trim(csv::Trim::All)
        .from_reader(input)
}

/// Camera description written into `cam0/sensor.yaml`.
#[derive(Clone, Debug)]
pub struct CameraYaml {
    /// Camera → body rotation (T_BS), translation zero.
    pub r_body_cam: Rotation3<f64>,
    /// fu, fv, cu, cv.
    pub intrinsics: [f64; 4],
    /// `radial-tangential` or `equidistant`.
    pub distortion_model: &'static str,
    /// k1, k2, p1, p2 (radtan) or k1..k4 (equidistant).
    pub distortion: [f64; 4],
    /// width, height.
    pub resolution: [u32; 2],
    /// Frame rate, Hz.
    pub rate_hz: f64,
}

fn ns(t_s: f64) -> i64 {
    (t_s * 1e9).round() as i64
}

/// Writes an ASL folder: IMU, camera list (file names `<ns>.png`; the caller writes the images
/// into `mav0/cam0/data/`), `cam0/sensor.yaml` and ground truth of the body. Files are written
/// atomically.
pub fn write(
    root: &Path,
    imu: &[ImuRow],
    frame_times_s: &[f64],
    camera: &CameraYaml,
    ground_truth: &[PoseSample],
) -> std::io::Result<()> {
    let mav = root.join("mav0");
    for d in ["imu0", "cam0/data", "state_groundtruth_estimate0"] {
        std::fs::create_dir_all(mav.join(d))?;
    }
    crate::atomic::write_atomic(&mav.join("imu0/data.csv"), |w| {
        writeln!(
            w,
            "#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]"
        )?;
        for r in imu {
            let (g, a) = (r.gyro_rad_s, r.accel_m_s2);
            writeln!(
                w,
                "{},{},{},{},{},{},{}",
                ns(r.t_s),
                g[0],
                g[1],
                g[2],
                a[0],
                a[1],
                a[2]
            )?;
        }
        Ok::<(), std::io::Error>(())
    })?;
    crate::atomic::write_atomic(&mav.join("imu0/sensor.yaml"), |w| {
        writeln!(
            w,
            "sensor_type: imu\nT_BS:\n  cols: 4\n  rows: 4\n  data: [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]"
        )
    })?;
    crate::atomic::write_atomic(&mav.join("cam0/data.csv"), |w| {
        writeln!(w, "#timestamp [ns],filename")?;
        for t in frame_times_s {
            writeln!(w, "{},{}.png", ns(*t), ns(*t))?;
        }
        Ok::<(), std::io::Error>(())
    })?;
    crate::atomic::write_atomic(&mav.join("cam0/sensor.yaml"), |w| {
        let r = camera.r_body_cam.matrix();
        let mut data = Vec::with_capacity(16);
        for i in 0..3 {
            for j in 0..3 {
                data.push(format!("{:.12}", r[(i, j)]));
            }
            data.push("0.0".to_string());
        }
        data.extend(["0.0", "0.0", "0.0", "1.0"].map(String::from));
        let [fu, fv, cu, cv] = camera.intrinsics;
        let d = camera.distortion;
        writeln!(
            w,
            "sensor_type: camera\ncomment: written by gravcal\nT_BS:\n  cols: 4\n  rows: 4\n  data: [{}]",
            data.join(", ")
        )?;
        writeln!(
            w,
            "rate_hz: {}\nresolution: [{}, {}]\ncamera_model: pinhole",
            camera.rate_hz, camera.resolution[0], camera.resolution[1]
        )?;
        writeln!(
            w,
            "intrinsics: [{fu}, {fv}, {cu}, {cv}]\ndistortion_model: {}\ndistortion_coefficients: [{}, {}, {}, {}]",
            camera.distortion_model, d[0], d[1], d[2], d[3]
        )
    })?;
    crate::atomic::write_atomic(&mav.join("state_groundtruth_estimate0/data.csv"), |w| {
        writeln!(
            w,
            "#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z []"
        )?;
        for p in ground_truth {
            let q = p.r_world_body;
            let x = p.position_m;
            writeln!(
                w,
                "{},{},{},{},{:.12},{:.12},{:.12},{:.12}",
                ns(p.t_s),
                x.x,
                x.y,
                x.z,
                q.w,
                q.i,
                q.j,
                q.k
            )?;
        }
        Ok::<(), std::io::Error>(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use gravcal_nostd::nalgebra::Quaternion;

    #[test]
    fn t_bs_of_a_camera_mounted_upside_down_is_a_half_turn() {
        let yaml = "T_BS:\n  cols: 4\n  rows: 4\n  data: [-1.0, 0.0, 0.0, 0.1,\n         \
                    0.0, -1.0, 0.0, 0.0,\n         0.0, 0.0, 1.0, 0.0,\n         \
                    0.0, 0.0, 0.0, 1.0]\n";
        let q = t_bs_rotation(yaml).unwrap();
        assert!(
            (q.angle() - std::f64::consts::PI).abs() < 1e-9,
            "{}",
            q.angle()
        );
        let v = q * Vector3::x();
        assert!((v - Vector3::new(-1.0, 0.0, 0.0)).norm() < 1e-9);
    }

    /// Fuzz finding (target `euroc`, 30-min run): interpolating between two poses 1e-4 rad
    /// apart gave a quaternion 1.25e-9 off unit length (nalgebra's slerp).
    #[test]
    fn interpolation_of_nearly_equal_poses_stays_unit() {
        let pose = |t_s: f64, q: Quaternion<f64>| PoseSample {
            t_s,
            r_world_body: UnitQuaternion::new_normalize(q),
            position_m: Vector3::zeros(),
        };
        let poses = [
            pose(0.0, Quaternion::new(1.0, 0.0, 0.0001, 0.0)),
            pose(0.005, Quaternion::new(1.0, 0.0, 0.0, 0.0)),
            pose(0.010, Quaternion::new(0.0, 0.0, 0.0, 1.0)),
            pose(0.015, Quaternion::new(0.0, 0.00015, 0.0, 1.0)),
        ];
        // Up to the last pose (not past it: no pose after it to interpolate towards).
        for k in 0..300 {
            let t = k as f64 * 0.00005;
            let q = interpolate(&poses, t).unwrap();
            assert!(
                (q.coords.norm() - 1.0).abs() < 1e-12,
                "t {t}: {:?}",
                q.coords
            );
        }
    }
}
