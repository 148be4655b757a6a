//! `gravcal dataset build`: recordings → labelled frames with IMU priors and cached backbone
//! features, in the layout of [`super::format`].
//!
//! Per recording (Stray Scanner or EuRoC / TUM-VI, real or simulated):
//! 1. read it ([`crate::recording::read_recording`]; the Stray pose-frame convention is an
//!    option), labels per section 3.2 and the prior per section 3.3
//!    ([`crate::sequence_prior::sequence_prior`]: Mahony over the whole stream with the default
//!    settings, `g_imu` at frame times, `R_imu→cam` by Procrustes per sequence);
//! 2. for each frame with a prior and an image: undistort + resize with the recording's camera
//!    in one remap ([`crate::backbone::remap`]), normalize, run the backbone, keep the pooled
//!    feature;
//! 3. write the session (rows, then features, atomically).
//!
//! Frames run through the backbone in parallel (rayon); recordings one after the other. A
//! recording that fails (unreadable, malformed, no IMU overlap, images of the wrong size) is
//! reported with its reason in `failed.json` and skipped; the others go on. A session that is
//! already finished in the output is not recomputed, so a killed build resumes. Splits are
//! assigned per scene when the index is written at the end: a simulated recording's panorama
//! ([`crate::recording_sim::scene_of`]), named as [`crate::panorama::scene_of`] names it so that
//! copies of one scene from different sources share a split; a real recording is its own scene.
use std::path::{Path, PathBuf};

use gravcal_nostd::mahony::MahonySettings;
use rayon::prelude::*;
use serde::Serialize;

use super::format::{
    DatasetError, DatasetMeta, FORMAT_VERSION, FeatureDtype, FrameRow, SplitSpec, assign_splits,
    extend_splits, finished_session, list_sessions, read_index_splits, read_meta, write_index,
    write_json, write_meta, write_session,
};
use crate::backbone::camera::Camera;
use crate::backbone::image_input::load_rgb8;
use crate::backbone::remap::RemapTable;
use crate::backbone::runtime::Backbone;
use crate::recording::{Format, PoseFrame, Recording, read_recording};
use crate::sequence_prior::sequence_prior;

/// Options of a build.
#[derive(Clone, Debug)]
pub struct BuildOptions {
    /// Folder of recordings (each sub-folder one recording, or the folder itself).
    pub recordings: PathBuf,
    /// Output dataset folder.
    pub out: PathBuf,
    /// How sessions are split.
    pub split: SplitSpec,
    /// Seed of the split.
    pub seed: u64,
    /// Pose frame of Stray Scanner recordings.
    pub pose_frame: PoseFrame,
    /// Feature storage type.
    pub dtype: FeatureDtype,
    /// Mahony settings of the prior.
    pub mahony: MahonySettings,
    /// Keep the split of every session already in the output's `index.csv` (and of their
    /// scenes); only new sessions are assigned by `split` (see
    /// [`super::format::extend_splits`]).
    pub keep_splits: bool,
}

/// A recording that could not be used, and why.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Failure {
    /// The recording folder.
    pub recording: String,
    /// The reason.
    pub reason: String,
}

/// What a build did.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct BuildReport {
    /// Sessions computed in this run.
    pub built: Vec<String>,
    /// Sessions that were already finished.
    pub skipped: Vec<String>,
    /// Recordings that failed.
    pub failed: Vec<Failure>,
    /// Frames in the index.
    pub frames: usize,
    /// Frames run through the backbone in this run.
    pub frames_computed: usize,
    /// Wall time of the backbone part, s.
    pub backbone_s: f64,
}

/// The recordings under `dir`: `dir` itself if it is one, else its sub-folders that are
/// (Stray: `odometry.csv`; EuRoC: `mav0/`), sorted.
pub fn find_recordings(dir: &Path) -> Result<Vec<PathBuf>, DatasetError> {
    let is_rec = |p: &Path| p.join("odometry.csv").is_file() || p.join("mav0").is_dir();
    if is_rec(dir) {
        return Ok(vec![dir.to_path_buf()]);
    }
    let io = |e| DatasetError::Io {
        path: dir.to_path_buf(),
        source: e,
    };
    let mut v = Vec::new();
    for e in std::fs::read_dir(dir).map_err(io)? {
        let p = e.map_err(io)?.path();
        if p.is_dir() && (is_rec(&p) || p.join("rgb").is_dir()) {
            v.push(p);
        }
    }
    v.sort();
    Ok(v)
}

/// The camera of a recording for images of `width × height`.
fn recording_camera(rec: &Recording, width: usize, height: usize) -> Result<Camera, String> {
    let file = rec
        .camera_file
        .as_ref()
        .ok_or_else(|| format!("{}: no camera file", rec.root.display()))?;
    let cam = match rec.format {
        Format::Stray => Camera::from_intrinsics_csv_file(file, width, height),
        Format::Euroc => Camera::from_sensor_yaml_file(file),
    }
    .map_err(|e| e.to_string())?;
    if (cam.width, cam.height) != (width, height) {
        return Err(format!(
            "{}: camera is {}×{} but the images are {width}×{height}",
            file.display(),
            cam.width,
            cam.height
        ));
    }
    Ok(cam)
}

/// Labels, priors and features of one recording.
pub fn process_recording(
    rec: &Recording,
    backbone: &Backbone,
    mahony: MahonySettings,
) -> Result<(Vec<FrameRow>, Vec<f32>, Camera), String> {
    let prior = sequence_prior(rec, mahony).map_err(|e| e.to_string())?;
    let by_index: std::collections::HashMap<u64, &crate::recording::Frame> =
        rec.frames.iter().map(|f| (f.index, f)).collect();
    let frames: Vec<(&crate::sequence_prior::FramePrior, &PathBuf)> = prior
        .frames
        .iter()
        .filter_map(|p| {
            by_index
                .get(&p.index)
                .and_then(|f| f.image.as_ref())
                .map(|img| (p, img))
        })
        .collect();
    if frames.is_empty() {
        return Err("no frame has both an image and an IMU prior".into());
    }
    let first = load_rgb8(frames[0].1).map_err(|e| e.to_string())?;
    let camera = recording_camera(rec, first.width, first.height)?;
    let table = RemapTable::for_manifest(&camera, backbone.manifest())
        .map_err(|e| format!("remap: {e}"))?;
    let features: Vec<Vec<f32>> = frames
        .par_iter()
        .map(|(_, img)| {
            let frame = load_rgb8(img).map_err(|e| e.to_string())?;
            let input = table
                .apply_to_vec(&frame.data, frame.width, frame.height)
                .map_err(|e| format!("{}: {e}", img.display()))?;
            let out = backbone
                .run(&input)
                .map_err(|e| format!("{}: {e}", img.display()))?;
            out.features
                .into_iter()
                .next()
                .ok_or_else(|| "backbone gave no feature".to_string())
        })
        .collect::<Result<_, String>>()?;
    let rows = frames
        .iter()
        .map(|(p, img)| FrameRow {
            frame_id: format!("{}/{}", rec.name, p.index),
            session: rec.name.clone(),
            split: None,
            index: p.index,
            t_s: p.t_s,
            gt_x: p.g_gt.x,
            gt_y: p.g_gt.y,
            gt_z: p.g_gt.z,
            prior_x: p.g_prior.x,
            prior_y: p.g_prior.y,
            prior_z: p.g_prior.z,
            prior_err_deg: p.prior_err_deg,
            nongravity_ratio: p.nongravity_ratio,
            tilt_deg: p.tilt_deg,
            image: std::path::absolute(img)
                .unwrap_or_else(|_| img.to_path_buf())
                .display()
                .to_string(),
        })
        .collect();
    Ok((rows, features.concat(), camera))
}

/// The metadata a dataset built with `backbone` has.
pub fn meta_for(backbone: &Backbone, dtype: FeatureDtype) -> Result<DatasetMeta, DatasetError> {
    let sha = crate::backbone::assets::sha256_file(backbone.path()).map_err(|e| {
        DatasetError::Invalid {
            path: backbone.path().to_path_buf(),
            message: e.to_string(),
        }
    })?;
    let m = backbone.manifest();
    Ok(DatasetMeta {
        format_version: FORMAT_VERSION,
        backbone_id: m.name.clone(),
        backbone_sha256: sha,
        feature_output: m.feature_output.clone(),
        feature_shape: backbone.feature_shape().to_vec(),
        dtype,
        input_normalization: format!(
            "(x - {:?}) / {:?} per RGB channel, x in 0..=255",
            m.mean, m.std
        ),
    })
}

/// Builds (or continues) a dataset. `progress(done, total, name)` is called per recording.
pub fn build(
    opts: &BuildOptions,
    backbone: &Backbone,
    progress: &mut dyn FnMut(usize, usize, &str),
) -> Result<BuildReport, DatasetError> {
    let meta = meta_for(backbone, opts.dtype)?;
    // Continuing a folder: a build killed mid-write left its temporary file behind; nothing
    // reads it, but the folder should hold only the dataset.
    crate::atomic::remove_stale_temps(&opts.out).map_err(|e| DatasetError::io(&opts.out, e))?;
    if opts.out.join("dataset.json").is_file() {
        let old = read_meta(&opts.out)?;
        if old != meta {
            return Err(DatasetError::Invalid {
                path: opts.out.join("dataset.json"),
                message: format!(
                    "the dataset was built with another backbone or feature type ({} {} {:?}); \
                     build into a new folder",
                    old.backbone_id, old.backbone_sha256, old.dtype
                ),
            });
        }
    } else {
        write_meta(&opts.out, &meta)?;
    }
    // The splits to keep are read before anything is written (the index is rewritten last).
    let kept = if opts.keep_splits {
        read_index_splits(&opts.out)?
    } else {
        Default::default()
    };
    let recordings = find_recordings(&opts.recordings)?;
    let mut report = BuildReport::default();
    let start = std::time::Instant::now();
    for (i, root) in recordings.iter().enumerate() {
        let name = root
            .file_name()
            .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
        progress(i, recordings.len(), &name);
        if finished_session(&opts.out, &meta, &name).is_some() {
            report.skipped.push(name);
            continue;
        }
        let result = read_recording(root, opts.pose_frame)
            .map_err(|e| e.to_string())
            .and_then(|rec| process_recording(&rec, backbone, opts.mahony));
        match result {
            Ok((rows, feats, camera)) => {
                super::format::write_camera(&opts.out, &name, &camera)?;
                write_session(&opts.out, &meta, &name, &rows, &feats)?;
                report.frames_computed += rows.len();
                report.built.push(name);
            }
            Err(reason) => report.failed.push(Failure {
                recording: root.display().to_string(),
                reason,
            }),
        }
    }
    progress(recordings.len(), recordings.len(), "");
    report.backbone_s = start.elapsed().as_secs_f64();
    write_json(&opts.out.join("failed.json"), &report.failed)?;
    let sessions = list_sessions(&opts.out)?;
    let scene = crate::recording_sim::session_scene;
    let splits = if opts.keep_splits {
        extend_splits(&kept, &sessions, &scene, opts.split, opts.seed)
    } else {
        assign_splits(&sessions, &scene, opts.split, opts.seed)
    };
    let rows = write_index(&opts.out, &meta, &splits)?;
    report.frames = rows.len();
    super::summary::write_summary(&opts.out, &rows)?;
    Ok(report)
}
