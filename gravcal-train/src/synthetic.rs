//! Seeded synthetic datasets for tests and the epoch benchmark (**not** real data):
//! `features = ReLU(W · g_gt + noise)` for a fixed random `W` (C × 3), and priors that are the
//! ground truth rotated by a random error (40% small, 0-15°; 60% large, 20-90°).

use gravcal_host::dataset::format::{
    FORMAT_VERSION, assign_splits, write_index, write_meta, write_session,
};
use gravcal_host::dataset::{DatasetMeta, FeatureDtype, FrameRow, SplitSpec};
use gravcal_host::heads_blob::SplitMix64;
use std::path::Path;

fn unit(rng: &mut SplitMix64) -> [f64; 3] {
    let u = rng.unit();
    [u.x as f64, u.y as f64, u.z as f64]
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn norm(a: [f64; 3]) -> [f64; 3] {
    let n = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
    [a[0] / n, a[1] / n, a[2] / n]
}

/// `g` rotated by `deg` about a random axis perpendicular to it.
fn perturb(rng: &mut SplitMix64, g: [f64; 3], deg: f64) -> [f64; 3] {
    let axis = norm(cross(g, unit(rng)));
    let t = deg.to_radians();
    let w = cross(axis, g);
    norm([
        g[0] * t.cos() + w[0] * t.sin(),
        g[1] * t.cos() + w[1] * t.sin(),
        g[2] * t.cos() + w[2] * t.sin(),
    ])
}

/// Writes a dataset of `sessions × per_session` frames with `c` features; splits 0.6/0.2/0.2
/// by session.
pub fn make_dataset(
    root: &Path,
    sessions: usize,
    per_session: usize,
    c: usize,
    seed: u64,
) -> Result<(), gravcal_host::dataset::DatasetError> {
    make_dataset_shaped(root, sessions, per_session, "pooled", &[c], seed)
}

/// Like [`make_dataset`], with features of any shape under the output name `output` (e.g.
/// `block_14`, `[192, 7, 7]`: a stand-in for cached block activations, to exercise
/// fine-tuning the backbone tail).
pub fn make_dataset_shaped(
    root: &Path,
    sessions: usize,
    per_session: usize,
    output: &str,
    shape: &[usize],
    seed: u64,
) -> Result<(), gravcal_host::dataset::DatasetError> {
    let spec = SplitSpec::Fractions {
        train: 0.6,
        val: 0.2,
        test: 0.2,
    };
    make_dataset_split(root, sessions, per_session, output, shape, seed, spec)
}

/// Like [`make_dataset_shaped`], with the sessions split by `spec` (e.g. every session in the
/// validation split: a platform's own recordings for `--recalibrate`).
pub fn make_dataset_split(
    root: &Path,
    sessions: usize,
    per_session: usize,
    output: &str,
    shape: &[usize],
    seed: u64,
    spec: SplitSpec,
) -> Result<(), gravcal_host::dataset::DatasetError> {
    let c: usize = shape.iter().product();
    let meta = DatasetMeta {
        format_version: FORMAT_VERSION,
        backbone_id: "synthetic".into(),
        backbone_sha256: "0".repeat(64),
        feature_output: output.into(),
        feature_shape: shape.to_vec(),
        dtype: FeatureDtype::F32,
        input_normalization: "(x - 127) / 128".into(),
    };
    write_meta(root, &meta)?;
    let mut wrng = SplitMix64(1234);
    let w: Vec<f32> = (0..3 * c).map(|_| wrng.uniform(1.5)).collect();
    let mut rng = SplitMix64(seed);
    let mut names = Vec::new();
    for s in 0..sessions {
        let name = format!("s{s:02}");
        let mut rows = Vec::new();
        let mut feats = Vec::new();
        for i in 0..per_session {
            let g = unit(&mut rng);
            let err = if rng.uniform(1.0) < 0.4 {
                7.5 + rng.uniform(7.5) as f64
            } else {
                55.0 + rng.uniform(35.0) as f64
            };
            let p = perturb(&mut rng, g, err);
            for j in 0..c {
                let v = w[3 * j] * g[0] as f32
                    + w[3 * j + 1] * g[1] as f32
                    + w[3 * j + 2] * g[2] as f32
                    + rng.uniform(0.3);
                feats.push(v.max(0.0));
            }
            rows.push(FrameRow {
                frame_id: format!("{name}/{i}"),
                session: name.clone(),
                split: None,
                index: i as u64,
                t_s: i as f64 / 30.0,
                gt_x: g[0],
                gt_y: g[1],
                gt_z: g[2],
                prior_x: p[0],
                prior_y: p[1],
                prior_z: p[2],
                prior_err_deg: err,
                nongravity_ratio: 0.05,
                tilt_deg: 0.0,
                image: format!("{i}.jpg"),
            });
        }
        write_session(root, &meta, &name, &rows, &feats)?;
        names.push(name);
    }
    let splits = assign_splits(&names, &|s: &str| s.to_string(), spec, 5);
    write_index(root, &meta, &splits)?;
    Ok(())
}
