//! The on-disk layout of a dataset (what `gravcal dataset build` writes and `gravcal-train`
//! and `gravcal eval` read).
//!
//! ```text
//! DATASET/
//!   dataset.json                      DatasetMeta: backbone id and sha256, feature shape, dtype
//!   sessions/<name>/frames.csv        one FrameRow per frame (split column empty)
//!   sessions/<name>/camera.json       the recording's camera (size, intrinsics, distortion)
//!   sessions/<name>/features.safetensors
//!                                     tensor "features", [frames, ...feature_shape], f16 or f32
//!   index.csv                         every FrameRow of every finished session, with its split
//!   failed.json                       recordings that could not be used, with the reason
//!   summary.json, figures/*.png       statistics (see `dataset::summary`)
//! ```
//! Vectors are unit gravity directions in the output camera frame (X right, Y forward, Z up;
//! DESIGN.md "Conventions"). A session is finished when both of its files exist and agree on
//! the frame count; every file is written atomically (temporary file, then rename), and the
//! features file is written last, so a killed build never leaves a session that looks finished.
//! Splits are assigned per session (never per frame) when the index is written.
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use half::f16;
use safetensors::{Dtype, SafeTensors, tensor::TensorView};
use serde::{Deserialize, Serialize};

/// Version of this layout, in `dataset.json`.
pub const FORMAT_VERSION: u32 = 1;
/// Name of the tensor in a session's features file.
pub const FEATURES_TENSOR: &str = "features";

/// A dataset split.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    /// Training sessions.
    Train,
    /// Validation sessions (model selection).
    Val,
    /// Test sessions (reporting only).
    Test,
}

impl Split {
    /// All splits.
    pub const ALL: [Split; 3] = [Split::Train, Split::Val, Split::Test];

    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Val => "val",
            Split::Test => "test",
        }
    }
}

impl std::str::FromStr for Split {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "train" => Ok(Split::Train),
            "val" => Ok(Split::Val),
            "test" => Ok(Split::Test),
            _ => Err(format!("unknown split `{s}` (train, val or test)")),
        }
    }
}

/// Element type of a features file.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FeatureDtype {
    /// IEEE half precision (default: halves the cache; the pooled Lite0 features lose < 1e-3
    /// relative precision, far below what the heads resolve).
    F16,
    /// Single precision.
    F32,
}

/// What a dataset's features are.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DatasetMeta {
    /// [`FORMAT_VERSION`].
    pub format_version: u32,
    /// Backbone identifier (its manifest's name).
    pub backbone_id: String,
    /// sha256 of the backbone ONNX file.
    pub backbone_sha256: String,
    /// Which backbone output the features are (`pooled`, or a block activation name).
    pub feature_output: String,
    /// Shape of one frame's features (`[1280]` for the pooled Lite0 feature).
    pub feature_shape: Vec<usize>,
    /// Element type on disk.
    pub dtype: FeatureDtype,
    /// Input normalization applied before the backbone, as text (e.g. `(x - 127) / 128`).
    pub input_normalization: String,
}

impl DatasetMeta {
    /// Number of values per frame.
    pub fn feature_len(&self) -> usize {
        self.feature_shape.iter().product()
    }
}

/// One frame of a dataset.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FrameRow {
    /// `session/index`, unique in the dataset.
    pub frame_id: String,
    /// Session (recording) name.
    pub session: String,
    /// Split, assigned per session in `index.csv` (`None` in a session's own `frames.csv`).
    pub split: Option<Split>,
    /// Frame number in the recording.
    pub index: u64,
    /// Time, s.
    pub t_s: f64,
    /// Ground-truth gravity.
    pub gt_x: f64,
    /// Ground-truth gravity.
    pub gt_y: f64,
    /// Ground-truth gravity.
    pub gt_z: f64,
    /// IMU prior.
    pub prior_x: f64,
    /// IMU prior.
    pub prior_y: f64,
    /// IMU prior.
    pub prior_z: f64,
    /// Angle between prior and ground truth, degrees.
    pub prior_err_deg: f64,
    /// Non-gravity ratio `r = |a|/g − 1` at the frame time.
    pub nongravity_ratio: f64,
    /// Tilt of the ground truth, degrees.
    pub tilt_deg: f64,
    /// The frame's image (absolute path when the dataset was built).
    pub image: String,
}

impl FrameRow {
    /// Ground truth as an array.
    pub fn gt(&self) -> [f64; 3] {
        [self.gt_x, self.gt_y, self.gt_z]
    }

    /// Prior as an array.
    pub fn prior(&self) -> [f64; 3] {
        [self.prior_x, self.prior_y, self.prior_z]
    }
}

/// Why a dataset could not be read or written. Every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// Reading or writing failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A file exists but its content is not what this layout says.
    #[error("{path}: {message}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What was wrong.
        message: String,
    },
}

impl DatasetError {
    pub(crate) fn io(path: &Path, source: std::io::Error) -> Self {
        Self::Io {
            path: path.to_path_buf(),
            source,
        }
    }

    pub(crate) fn invalid(path: &Path, message: impl Into<String>) -> Self {
        Self::Invalid {
            path: path.to_path_buf(),
            message: message.into(),
        }
    }
}

/// Folder of a session's files.
pub fn session_dir(dataset: &Path, session: &str) -> PathBuf {
    dataset.join("sessions").join(session)
}

fn frames_path(dataset: &Path, session: &str) -> PathBuf {
    session_dir(dataset, session).join("frames.csv")
}

fn features_path(dataset: &Path, session: &str) -> PathBuf {
    session_dir(dataset, session).join("features.safetensors")
}

/// Writes a session's `camera.json`.
pub fn write_camera(
    dataset: &Path,
    session: &str,
    camera: &crate::backbone::camera::Camera,
) -> Result<(), DatasetError> {
    let dir = session_dir(dataset, session);
    std::fs::create_dir_all(&dir).map_err(|e| DatasetError::io(&dir, e))?;
    write_json(&dir.join("camera.json"), camera)
}

/// Reads a session's `camera.json` (validated).
pub fn read_camera(
    dataset: &Path,
    session: &str,
) -> Result<crate::backbone::camera::Camera, DatasetError> {
    let path = session_dir(dataset, session).join("camera.json");
    let text = std::fs::read_to_string(&path).map_err(|e| DatasetError::io(&path, e))?;
    let cam: crate::backbone::camera::Camera =
        serde_json::from_str(&text).map_err(|e| DatasetError::invalid(&path, e.to_string()))?;
    cam.validate()
        .map_err(|e| DatasetError::invalid(&path, e.to_string()))?;
    Ok(cam)
}

/// Writes `dataset.json` atomically.
pub fn write_meta(dataset: &Path, meta: &DatasetMeta) -> Result<(), DatasetError> {
    let path = dataset.join("dataset.json");
    std::fs::create_dir_all(dataset).map_err(|e| DatasetError::io(dataset, e))?;
    write_json(&path, meta)
}

/// Reads `dataset.json`.
pub fn read_meta(dataset: &Path) -> Result<DatasetMeta, DatasetError> {
    let path = dataset.join("dataset.json");
    let text = std::fs::read_to_string(&path).map_err(|e| DatasetError::io(&path, e))?;
    let meta: DatasetMeta =
        serde_json::from_str(&text).map_err(|e| DatasetError::invalid(&path, e.to_string()))?;
    if meta.format_version != FORMAT_VERSION {
        return Err(DatasetError::invalid(
            &path,
            format!(
                "format version {} (this build reads {FORMAT_VERSION})",
                meta.format_version
            ),
        ));
    }
    if meta.feature_shape.is_empty() || meta.feature_len() == 0 {
        return Err(DatasetError::invalid(&path, "empty feature shape"));
    }
    Ok(meta)
}

/// Writes a JSON value atomically.
pub fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), DatasetError> {
    let text = serde_json::to_string_pretty(value)
        .map_err(|e| DatasetError::invalid(path, e.to_string()))?;
    crate::atomic::write_atomic(path, |w| {
        use std::io::Write;
        w.write_all(text.as_bytes())?;
        w.write_all(b"\n")
    })
    .map_err(|e| DatasetError::io(path, e))
}

fn write_rows(path: &Path, rows: &[FrameRow]) -> Result<(), DatasetError> {
    crate::atomic::write_atomic(path, |w| {
        let mut csv = csv::Writer::from_writer(w);
        for r in rows {
            csv.serialize(r).map_err(std::io::Error::other)?;
        }
        csv.flush()
    })
    .map_err(|e| DatasetError::io(path, e))
}

fn read_rows(path: &Path) -> Result<Vec<FrameRow>, DatasetError> {
    let file = std::fs::File::open(path).map_err(|e| DatasetError::io(path, e))?;
    let mut rd = csv::Reader::from_reader(std::io::BufReader::new(file));
    let mut rows = Vec::new();
    for (i, rec) in rd.deserialize::<FrameRow>().enumerate() {
        let row = rec.map_err(|e| DatasetError::invalid(path, format!("row {}: {e}", i + 1)))?;
        let finite = row
            .gt()
            .iter()
            .chain(row.prior().iter())
            .all(|v| v.is_finite())
            && row.prior_err_deg.is_finite()
            && row.tilt_deg.is_finite()
            && row.nongravity_ratio.is_finite();
        if !finite {
            return Err(DatasetError::invalid(
                path,
                format!("row {}: non-finite value", i + 1),
            ));
        }
        rows.push(row);
    }
    Ok(rows)
}

/// Writes one session: `frames.csv`, then `features.safetensors` (`features` holds
/// `rows.len() × meta.feature_len()` values, row-major), both atomically.
pub fn write_session(
    dataset: &Path,
    meta: &DatasetMeta,
    session: &str,
    rows: &[FrameRow],
    features: &[f32],
) -> Result<(), DatasetError> {
    let dir = session_dir(dataset, session);
    std::fs::create_dir_all(&dir).map_err(|e| DatasetError::io(&dir, e))?;
    let len = meta.feature_len();
    let fpath = features_path(dataset, session);
    if features.len() != rows.len() * len {
        return Err(DatasetError::invalid(
            &fpath,
            format!(
                "{} feature values for {} frames of {len}",
                features.len(),
                rows.len()
            ),
        ));
    }
    if !features.iter().all(|v| v.is_finite()) {
        return Err(DatasetError::invalid(&fpath, "non-finite feature value"));
    }
    // A stale features file from an earlier, interrupted run must not pair with new rows.
    let _ = std::fs::remove_file(&fpath);
    write_rows(&frames_path(dataset, session), rows)?;
    let (dtype, bytes): (Dtype, Vec<u8>) = match meta.dtype {
        FeatureDtype::F16 => (
            Dtype::F16,
            features
                .iter()
                .flat_map(|&v| f16::from_f32(v).to_le_bytes())
                .collect(),
        ),
        FeatureDtype::F32 => (
            Dtype::F32,
            features.iter().flat_map(|v| v.to_le_bytes()).collect(),
        ),
    };
    let mut shape = vec![rows.len()];
    shape.extend_from_slice(&meta.feature_shape);
    let view = TensorView::new(dtype, shape, &bytes)
        .map_err(|e| DatasetError::invalid(&fpath, e.to_string()))?;
    let data = safetensors::serialize([(FEATURES_TENSOR, view)], None)
        .map_err(|e| DatasetError::invalid(&fpath, e.to_string()))?;
    crate::atomic::write_atomic(&fpath, |w| {
        use std::io::Write;
        w.write_all(&data)
    })
    .map_err(|e| DatasetError::io(&fpath, e))
}

/// The frames of a finished session, or `None` when the session is missing or unfinished.
pub fn finished_session(
    dataset: &Path,
    meta: &DatasetMeta,
    session: &str,
) -> Option<Vec<FrameRow>> {
    let rows = read_rows(&frames_path(dataset, session)).ok()?;
    let feats = read_features(dataset, meta, session, rows.len()).ok()?;
    (feats.len() == rows.len() * meta.feature_len()).then_some(rows)
}

/// Reads a session's features as f32, checking shape and dtype against `meta`.
pub fn read_features(
    dataset: &Path,
    meta: &DatasetMeta,
    session: &str,
    frames: usize,
) -> Result<Vec<f32>, DatasetError> {
    let path = features_path(dataset, session);
    let bytes = std::fs::read(&path).map_err(|e| DatasetError::io(&path, e))?;
    let st = SafeTensors::deserialize(&bytes)
        .map_err(|e| DatasetError::invalid(&path, e.to_string()))?;
    let t = st
        .tensor(FEATURES_TENSOR)
        .map_err(|e| DatasetError::invalid(&path, e.to_string()))?;
    let mut want = vec![frames];
    want.extend_from_slice(&meta.feature_shape);
    if t.shape() != want.as_slice() {
        return Err(DatasetError::invalid(
            &path,
            format!("shape {:?}, expected {want:?}", t.shape()),
        ));
    }
    let values: Vec<f32> = match (t.dtype(), meta.dtype) {
        (Dtype::F16, FeatureDtype::F16) => t
            .data()
            .chunks_exact(2)
            .map(|b| f16::from_le_bytes([b[0], b[1]]).to_f32())
            .collect(),
        (Dtype::F32, FeatureDtype::F32) => t
            .data()
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect(),
        (d, _) => {
            return Err(DatasetError::invalid(
                &path,
                format!("dtype {d:?}, dataset.json says {:?}", meta.dtype),
            ));
        }
    };
    if !values.iter().all(|v| v.is_finite()) {
        return Err(DatasetError::invalid(&path, "non-finite feature value"));
    }
    Ok(values)
}

/// Sessions under `DATASET/sessions/`, sorted by name.
pub fn list_sessions(dataset: &Path) -> Result<Vec<String>, DatasetError> {
    let dir = dataset.join("sessions");
    if !dir.is_dir() {
        return Ok(Vec::new());
    }
    let mut names = Vec::new();
    for e in std::fs::read_dir(&dir).map_err(|e| DatasetError::io(&dir, e))? {
        let e = e.map_err(|e| DatasetError::io(&dir, e))?;
        if e.path().is_dir() {
            names.push(e.file_name().to_string_lossy().into_owned());
        }
    }
    names.sort();
    Ok(names)
}

/// How sessions are assigned to splits.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum SplitSpec {
    /// Fractions of sessions for train / val / test (the rest of rounding goes to train).
    Fractions {
        /// Train fraction.
        train: f64,
        /// Validation fraction.
        val: f64,
        /// Test fraction.
        test: f64,
    },
    /// Every session in one split (e.g. a held-out test dataset).
    All(Split),
}

impl std::str::FromStr for SplitSpec {
    type Err = String;
    /// `train`, `val`, `test`, or `a/b/c` fractions (e.g. `0.7/0.15/0.15`).
    fn from_str(s: &str) -> Result<Self, String> {
        if let Ok(split) = s.parse::<Split>() {
            return Ok(SplitSpec::All(split));
        }
        let parts: Vec<f64> = s
            .split('/')
            .map(|p| p.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|_| format!("split `{s}`: expected train/val/test fractions or a name"))?;
        match parts.as_slice() {
            &[train, val, test]
                if [train, val, test]
                    .iter()
                    .all(|f| f.is_finite() && *f >= 0.0)
                    && (train + val + test - 1.0).abs() < 1e-6 =>
            {
                Ok(SplitSpec::Fractions { train, val, test })
            }
            _ => Err(format!(
                "split `{s}`: need three non-negative fractions summing to 1"
            )),
        }
    }
}

/// Assigns sessions to splits: a seeded shuffle of the sorted names, then the fractions in
/// order val, test, train (each non-empty fraction gets at least one session when there are
/// enough). Sessions listed in `groups` with the same group key (e.g. their panorama) always
/// land in the same split, so a scene never appears in two splits.
pub fn assign_splits(
    sessions: &[String],
    group_of: &dyn Fn(&str) -> String,
    spec: SplitSpec,
    seed: u64,
) -> BTreeMap<String, Split> {
    let mut groups: BTreeMap<String, Vec<String>> = BTreeMap::new();
    for s in sessions {
        groups.entry(group_of(s)).or_default().push(s.clone());
    }
    let mut keys: Vec<String> = groups.keys().cloned().collect();
    let mut rng = gravcal_nostd::sim::SimRng::new(seed, 0x5b17);
    for i in (1..keys.len()).rev() {
        let j = (rng.next_u64() % (i as u64 + 1)) as usize;
        keys.swap(i, j);
    }
    let n = keys.len();
    let split_of_rank = |rank: usize| -> Split {
        match spec {
            SplitSpec::All(s) => s,
            SplitSpec::Fractions { val, test, .. } => {
                let count = |f: f64| {
                    if f <= 0.0 || n < 3 {
                        (f * n as f64).round() as usize
                    } else {
                        ((f * n as f64).round() as usize).max(1)
                    }
                };
                let (nv, nt) = (count(val), count(test));
                if rank < nv {
                    Split::Val
                } else if rank < nv + nt {
                    Split::Test
                } else {
                    Split::Train
                }
            }
        }
    };
    let mut out = BTreeMap::new();
    for (rank, k) in keys.iter().enumerate() {
        for s in &groups[k] {
            out.insert(s.clone(), split_of_rank(rank));
        }
    }
    out
}

/// The split of every session in a dataset's `index.csv`; empty when there is none yet.
pub fn read_index_splits(dataset: &Path) -> Result<BTreeMap<String, Split>, DatasetError> {
    let index = dataset.join("index.csv");
    if !index.is_file() {
        return Ok(BTreeMap::new());
    }
    let mut out = BTreeMap::new();
    for r in read_rows(&index)? {
        if let Some(s) = r.split {
            out.insert(r.session, s);
        }
    }
    Ok(out)
}

/// [`assign_splits`] that keeps the splits of `kept` sessions: a session already in `kept`
/// keeps its split, a new session of a scene (group) that a kept session belongs to joins
/// that split (a scene never spans two splits), and the remaining new sessions are assigned
/// by `spec` and `seed` among themselves. This is how sessions are added to a dataset without
/// moving a single existing one, e.g. new training scenes (`--split train --keep-splits`).
pub fn extend_splits(
    kept: &BTreeMap<String, Split>,
    sessions: &[String],
    group_of: &dyn Fn(&str) -> String,
    spec: SplitSpec,
    seed: u64,
) -> BTreeMap<String, Split> {
    let mut by_group: BTreeMap<String, Split> = BTreeMap::new();
    for (s, &split) in kept {
        by_group.entry(group_of(s)).or_insert(split);
    }
    let mut out = BTreeMap::new();
    let mut new = Vec::new();
    for s in sessions {
        if let Some(&split) = kept.get(s).or_else(|| by_group.get(&group_of(s))) {
            out.insert(s.clone(), split);
        } else {
            new.push(s.clone());
        }
    }
    out.extend(assign_splits(&new, group_of, spec, seed));
    out
}

/// Writes `index.csv`: every finished session's rows with their split. Returns the rows.
pub fn write_index(
    dataset: &Path,
    meta: &DatasetMeta,
    splits: &BTreeMap<String, Split>,
) -> Result<Vec<FrameRow>, DatasetError> {
    let mut all = Vec::new();
    for (session, split) in splits {
        let Some(rows) = finished_session(dataset, meta, session) else {
            continue;
        };
        all.extend(rows.into_iter().map(|mut r| {
            r.split = Some(*split);
            r
        }));
    }
    write_rows(&dataset.join("index.csv"), &all)?;
    Ok(all)
}

/// A dataset in memory: the index and every frame's features (f32).
#[derive(Clone, Debug)]
pub struct Dataset {
    /// The folder.
    pub root: PathBuf,
    /// `dataset.json`.
    pub meta: DatasetMeta,
    /// `index.csv`, in order.
    pub rows: Vec<FrameRow>,
    /// `rows.len() × meta.feature_len()` values, row `i` for `rows[i]`.
    pub features: Vec<f32>,
}

impl Dataset {
    /// Opens a dataset, optionally only the frames of some splits.
    pub fn open(root: &Path, splits: Option<&[Split]>) -> Result<Self, DatasetError> {
        let meta = read_meta(root)?;
        let index = root.join("index.csv");
        let mut rows = read_rows(&index)?;
        if let Some(want) = splits {
            rows.retain(|r| r.split.is_some_and(|s| want.contains(&s)));
        }
        let len = meta.feature_len();
        let mut features = Vec::with_capacity(rows.len() * len);
        let mut cache: BTreeMap<String, (Vec<FrameRow>, Vec<f32>)> = BTreeMap::new();
        for r in &rows {
            if r.split.is_none() {
                return Err(DatasetError::invalid(
                    &index,
                    format!("frame {} has no split", r.frame_id),
                ));
            }
            if !cache.contains_key(&r.session) {
                let srows = read_rows(&frames_path(root, &r.session))?;
                let feats = read_features(root, &meta, &r.session, srows.len())?;
                cache.insert(r.session.clone(), (srows, feats));
            }
            let (srows, feats) = &cache[&r.session];
            let pos = srows
                .iter()
                .position(|s| s.frame_id == r.frame_id)
                .ok_or_else(|| {
                    DatasetError::invalid(
                        &frames_path(root, &r.session),
                        format!("frame {} of index.csv is missing", r.frame_id),
                    )
                })?;
            features.extend_from_slice(&feats[pos * len..(pos + 1) * len]);
        }
        Ok(Self {
            root: root.to_path_buf(),
            meta,
            rows,
            features,
        })
    }

    /// Features of row `i`.
    pub fn feature(&self, i: usize) -> &[f32] {
        let len = self.meta.feature_len();
        &self.features[i * len..(i + 1) * len]
    }

    /// Indices of the rows of a split.
    pub fn split_indices(&self, split: Split) -> Vec<usize> {
        (0..self.rows.len())
            .filter(|&i| self.rows[i].split == Some(split))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) fn meta(dtype: FeatureDtype) -> DatasetMeta {
        DatasetMeta {
            format_version: FORMAT_VERSION,
            backbone_id: "test".into(),
            backbone_sha256: "0".repeat(64),
            feature_output: "pooled".into(),
            feature_shape: vec![4],
            dtype,
            input_normalization: "(x - 127) / 128".into(),
        }
    }

    fn row(session: &str, index: u64) -> FrameRow {
        FrameRow {
            frame_id: format!("{session}/{index}"),
            session: session.into(),
            split: None,
            index,
            t_s: index as f64 / 30.0,
            gt_x: 0.0,
            gt_y: 0.0,
            gt_z: -1.0,
            prior_x: 0.0,
            prior_y: 0.1f64.sin(),
            prior_z: -(0.1f64.cos()),
            prior_err_deg: 0.1f64.to_degrees(),
            nongravity_ratio: 0.01,
            tilt_deg: 0.0,
            image: format!("rgb/{index:06}.jpg"),
        }
    }

    #[test]
    fn sessions_round_trip_and_split_by_group() {
        let dir = tempfile::tempdir().unwrap();
        for dtype in [FeatureDtype::F16, FeatureDtype::F32] {
            let root = dir.path().join(format!("{dtype:?}"));
            let m = meta(dtype);
            write_meta(&root, &m).unwrap();
            let names: Vec<String> = (0..6).map(|i| format!("s{i}")).collect();
            for (k, s) in names.iter().enumerate() {
                let rows: Vec<FrameRow> = (0..3).map(|i| row(s, i)).collect();
                let feats: Vec<f32> = (0..12).map(|v| (v + 100 * k) as f32 * 0.25).collect();
                write_session(&root, &m, s, &rows, &feats).unwrap();
            }
            // Sessions s0/s1, s2/s3, s4/s5 share a scene.
            let group = |s: &str| format!("g{}", s[1..].parse::<usize>().unwrap() / 2);
            let spec: SplitSpec = "0.34/0.33/0.33".parse().unwrap();
            let splits = assign_splits(&names, &group, spec, 7);
            for pair in names.chunks(2) {
                assert_eq!(splits[&pair[0]], splits[&pair[1]]);
            }
            let seen: std::collections::BTreeSet<Split> = splits.values().copied().collect();
            assert_eq!(seen.len(), 3);
            write_index(&root, &m, &splits).unwrap();
            let ds = Dataset::open(&root, None).unwrap();
            assert_eq!(ds.rows.len(), 18);
            for (i, r) in ds.rows.iter().enumerate() {
                let k = r.session[1..].parse::<usize>().unwrap();
                let want: Vec<f32> = (0..4)
                    .map(|v| (v + 4 * r.index as usize + 100 * k) as f32 * 0.25)
                    .collect();
                let tol = if dtype == FeatureDtype::F16 { 0.2 } else { 0.0 };
                for (a, b) in ds.feature(i).iter().zip(&want) {
                    assert!((a - b).abs() <= tol, "{a} vs {b}");
                }
            }
            let val = Dataset::open(&root, Some(&[Split::Val])).unwrap();
            assert_eq!(val.rows.len(), 6);
            assert_eq!(read_index_splits(&root).unwrap(), splits);
        }
    }

    #[test]
    fn extending_keeps_every_split_and_new_sessions_of_known_scenes_join_them() {
        let group = |s: &str| s.split('-').next().unwrap().to_string();
        let names = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        let old = names(&["a-1", "a-2", "b-1", "c-1", "d-1", "e-1"]);
        let spec: SplitSpec = "0.34/0.33/0.33".parse().unwrap();
        let kept = assign_splits(&old, &group, spec, 3);
        let mut all = old.clone();
        all.extend(names(&["a-3", "x-1", "y-1", "y-2"]));
        let out = extend_splits(&kept, &all, &group, SplitSpec::All(Split::Train), 9);
        for s in &old {
            assert_eq!(out[s], kept[s], "{s} kept");
        }
        assert_eq!(
            out["a-3"], kept["a-1"],
            "a new session of a kept scene joins its split"
        );
        for s in ["x-1", "y-1", "y-2"] {
            assert_eq!(out[s], Split::Train, "{s}");
        }
        assert_eq!(out.len(), all.len());
        // Nothing kept: the same as a plain assignment.
        assert_eq!(extend_splits(&BTreeMap::new(), &old, &group, spec, 3), kept);
        // No index yet: nothing to keep.
        let dir = tempfile::tempdir().unwrap();
        assert!(read_index_splits(dir.path()).unwrap().is_empty());
    }

    #[test]
    fn unfinished_and_broken_sessions_are_detected() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path();
        let m = meta(FeatureDtype::F16);
        write_meta(root, &m).unwrap();
        let rows: Vec<FrameRow> = (0..2).map(|i| row("a", i)).collect();
        // Wrong feature count is refused before anything is written.
        assert!(write_session(root, &m, "a", &rows, &[0.0; 7]).is_err());
        assert!(finished_session(root, &m, "a").is_none());
        write_session(root, &m, "a", &rows, &[0.5; 8]).unwrap();
        assert_eq!(finished_session(root, &m, "a").unwrap().len(), 2);
        // Truncated features file: not finished, and reading it is a typed error.
        let f = features_path(root, "a");
        let bytes = std::fs::read(&f).unwrap();
        std::fs::write(&f, &bytes[..bytes.len() - 3]).unwrap();
        assert!(finished_session(root, &m, "a").is_none());
        assert!(matches!(
            read_features(root, &m, "a", 2),
            Err(DatasetError::Invalid { .. })
        ));
        // Wrong version in dataset.json.
        let mut bad = m.clone();
        bad.format_version = 99;
        write_json(&root.join("dataset.json"), &bad).unwrap();
        assert!(read_meta(root).is_err());
        assert!("0.5/0.6/0.1".parse::<SplitSpec>().is_err());
        assert!("nope".parse::<SplitSpec>().is_err());
    }
}
