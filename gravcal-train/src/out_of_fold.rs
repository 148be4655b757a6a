//! Out-of-fold gate calibration (the trainer issue's remedy for an over-trusted image branch
//! when the validation scenes are too few to calibrate the gate on).
//!
//! The gate calibration ([`crate::gate_calibration`]) needs the model's raw outputs on scenes
//! its image branch never saw. With every scene we have in training, the validation split is
//! a handful of scenes, and the scene margin keeps the gate closed. Out of fold, the training
//! scenes themselves serve:
//!
//! 1. `gravcal-train --hold-out-fold K/N` (K = 1..N): the training split's scenes are dealt
//!    into N folds ([`fold_of_scenes`]: a fixed seeded shuffle of the sorted scene names, then
//!    round robin, so every run of one dataset agrees); fold K's frames leave the training set
//!    and take the test split's place. The run trains as usual (the best epoch is still chosen
//!    on the validation split) and writes its raw head outputs on the held-out fold to
//!    `out_of_fold.csv` ([`write_predictions`]).
//! 2. The final model trains on every training scene with `--gate-from F1,F2,…` (the N
//!    `out_of_fold.csv`): its gate scalars are fitted, with the scene margin, on those
//!    predictions ([`read_predictions`]: every training scene once, each predicted by a model
//!    that did not train on it) instead of on the validation split, and folded into the
//!    exported weights as before. The validation split stays what it was: scenes no model of
//!    the procedure trained on, the check of the result.
//!
//! 3. Or, a second stage: `gravcal-train --init FINAL --fusion-from F1,F2,…` trains the gate
//!    and the correction (PriorMLP and correction head) of the final model again, its
//!    backbone tail and image head frozen, with each training frame's image estimate in
//!    `L_main`'s fusion replaced by its out-of-fold one ([`image_estimates`]) and `L_img` off:
//!    the gate learns how far to trust an image estimate of a scene the image branch did not
//!    see, instead of one of a scene it trained on (the trainer issue's "train the gate and the
//!    fusion on image predictions from scenes the image branch did not see").
//!    [`FusionLayers`] says what of the correction side it trains: all of it, or only the
//!    correction head's output layer (`δ` and the τ logit from the fixed hidden layer: a few
//!    hundred weights, too few to learn the training scenes' features by heart).
//!
//! The fitted scalars act on the final model's outputs, not the fold models': the procedure
//! assumes the final model errs on a new scene the way the fold models erred on theirs (the
//! usual assumption of out-of-fold calibration; the final model trained on more scenes, so its
//! image branch is if anything better than the folds' and the gate errs on the careful side).

use crate::data::{Frames, angle_deg64};
use crate::error::TrainError;
use crate::loss::tau_star;
use crate::metrics::RawOutputs;
use gravcal_host::dataset::Dataset;
use gravcal_host::heads_blob::SplitMix64;
use gravcal_host::recording_sim::session_scene;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// Seed of the deal of scenes into folds (fixed: every fold run of a dataset must agree).
pub const FOLD_SEED: u64 = 0x0f01_d5ee_d000_0001;

/// File a `--hold-out-fold` run writes into its model folder.
pub const PREDICTIONS_FILE: &str = "out_of_fold.csv";

/// What a `--fusion-from` stage trains (the backbone tail and the image head stay frozen).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum FusionLayers {
    /// PriorMLP and both correction-head layers.
    #[default]
    Correction,
    /// Only the correction head's output layer (`Corr2`: `δx, δy` and the τ logit).
    Output,
}

/// Fold `k` (1-based) of `n`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub struct Fold {
    /// 1..=n.
    pub k: usize,
    /// Folds, ≥ 2.
    pub n: usize,
}

impl std::str::FromStr for Fold {
    type Err = String;
    /// `K/N`, e.g. `2/3`.
    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || format!("fold `{s}`: expected K/N with 1 <= K <= N and N >= 2, e.g. 1/3");
        let (k, n) = s.split_once('/').ok_or_else(bad)?;
        let k: usize = k.trim().parse().map_err(|_| bad())?;
        let n: usize = n.trim().parse().map_err(|_| bad())?;
        if n >= 2 && (1..=n).contains(&k) {
            Ok(Fold { k, n })
        } else {
            Err(bad())
        }
    }
}

/// The fold (0-based) of each scene: the sorted names shuffled with [`FOLD_SEED`], then dealt
/// round robin, so fold sizes differ by at most one scene.
pub fn fold_of_scenes(scenes: &BTreeSet<String>, n: usize) -> BTreeMap<String, usize> {
    let mut names: Vec<&String> = scenes.iter().collect();
    let mut rng = SplitMix64(FOLD_SEED);
    for i in (1..names.len()).rev() {
        let j = (rng.next_u64() % (i as u64 + 1)) as usize;
        names.swap(i, j);
    }
    names
        .into_iter()
        .enumerate()
        .map(|(rank, s)| (s.clone(), rank % n.max(1)))
        .collect()
}

/// Splits the training rows `train_idx` of `ds` into `(kept, held_out)` by `fold` of their
/// scenes (a mirrored session counts as its scene). Errors when either side is empty.
pub fn hold_out(
    ds: &Dataset,
    train_idx: &[usize],
    fold: Fold,
) -> Result<(Vec<usize>, Vec<usize>), TrainError> {
    let scene_of = |i: usize| session_scene(&ds.rows[i].session);
    let scenes: BTreeSet<String> = train_idx.iter().map(|&i| scene_of(i)).collect();
    if scenes.len() < fold.n {
        return Err(TrainError::Config(format!(
            "hold-out-fold {}/{}: the training split has only {} scenes",
            fold.k,
            fold.n,
            scenes.len()
        )));
    }
    let folds = fold_of_scenes(&scenes, fold.n);
    let (held, kept): (Vec<usize>, Vec<usize>) = train_idx
        .iter()
        .partition(|&&i| folds[&scene_of(i)] == fold.k - 1);
    Ok((kept, held))
}

const HEADER: [&str; 14] = [
    "session",
    "prior_x",
    "prior_y",
    "prior_z",
    "gt_x",
    "gt_y",
    "gt_z",
    "nongravity_ratio",
    "h1",
    "h2",
    "h3",
    "img_x",
    "img_y",
    "img_z",
];

/// Writes the labels of `frames` and their raw head outputs `raw` (uncalibrated) to `path`,
/// atomically (temporary file, then rename).
pub fn write_predictions(path: &Path, frames: &Frames, raw: &RawOutputs) -> Result<(), TrainError> {
    if raw.corr_logits.len() != frames.len() || raw.img_raw.len() != frames.len() {
        return Err(TrainError::Config(format!(
            "{}: {} frames but {} / {} outputs",
            path.display(),
            frames.len(),
            raw.corr_logits.len(),
            raw.img_raw.len()
        )));
    }
    gravcal_host::atomic::write_atomic(path, |w| -> Result<(), TrainError> {
        let mut c = csv::Writer::from_writer(w);
        let err = |e: csv::Error| TrainError::bad_file(path, e.to_string());
        c.write_record(HEADER).map_err(err)?;
        for i in 0..frames.len() {
            let (p, g) = (frames.prior_of(i), frames.gt_of(i));
            let (h, m) = (raw.corr_logits[i], raw.img_raw[i]);
            let mut rec = vec![frames.session[i].clone()];
            rec.extend(p.iter().chain(&g).map(|v| v.to_string()));
            rec.push(frames.nongravity[i].to_string());
            rec.extend(h.iter().chain(&m).map(|v| v.to_string()));
            c.write_record(&rec).map_err(err)?;
        }
        c.flush().map_err(|e| TrainError::io(path, e))?;
        Ok(())
    })
    .map_err(|e| match e {
        TrainError::Io { path: p, source } if p.as_os_str().is_empty() => {
            TrainError::io(path, source)
        }
        e => e,
    })
}

/// Out-of-fold predictions read back: labels, raw outputs and the files they came from.
#[derive(Clone, Debug)]
pub struct Predictions {
    /// Labels (no features).
    pub frames: Frames,
    /// Raw head outputs.
    pub raw: RawOutputs,
    /// The files, in the order given.
    pub files: Vec<PathBuf>,
}

fn unit3(v: [f32; 3]) -> Option<[f32; 3]> {
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    (n.is_finite() && (n - 1.0).abs() < 1e-3).then(|| [v[0] / n, v[1] / n, v[2] / n])
}

/// Reads and concatenates [`write_predictions`] files. Every value must parse and be finite,
/// priors and ground truths unit vectors; a scene may come from one file only (each fold
/// model predicts its own held-out scenes; a scene in two files means the files are not folds
/// of one deal). Errors name the file and the line.
pub fn read_predictions(paths: &[PathBuf]) -> Result<Predictions, TrainError> {
    if paths.is_empty() {
        return Err(TrainError::Config("gate-from: no files".into()));
    }
    let mut frames = Frames::default();
    let mut raw = RawOutputs::default();
    let mut owner: BTreeMap<String, usize> = BTreeMap::new();
    for (fi, path) in paths.iter().enumerate() {
        let file = std::fs::File::open(path).map_err(|e| TrainError::io(path, e))?;
        let mut r = csv::Reader::from_reader(std::io::BufReader::new(file));
        let bad = |line: u64, m: String| TrainError::bad_file(path, format!("line {line}: {m}"));
        let header = r.headers().map_err(|e| bad(1, e.to_string()))?.clone();
        if header.iter().ne(HEADER) {
            return Err(bad(1, format!("expected the columns {}", HEADER.join(","))));
        }
        let mut rows = 0usize;
        for rec in r.records() {
            let rec = rec.map_err(|e| bad(e.position().map_or(0, |p| p.line()), e.to_string()))?;
            let line = rec.position().map_or(0, |p| p.line());
            let mut v = [0f32; 13];
            for (j, x) in v.iter_mut().enumerate() {
                let s = &rec[j + 1];
                *x = s
                    .trim()
                    .parse::<f32>()
                    .ok()
                    .filter(|x| x.is_finite())
                    .ok_or_else(|| {
                        bad(
                            line,
                            format!("{}: `{s}` is not a finite number", HEADER[j + 1]),
                        )
                    })?;
            }
            let p = unit3([v[0], v[1], v[2]])
                .ok_or_else(|| bad(line, "the prior is not a unit vector".into()))?;
            let g = unit3([v[3], v[4], v[5]])
                .ok_or_else(|| bad(line, "the ground truth is not a unit vector".into()))?;
            let session = rec[0].to_string();
            let scene = session_scene(&session);
            match owner.get(&scene) {
                Some(&o) if o != fi => {
                    return Err(bad(
                        line,
                        format!(
                            "scene `{scene}` is also in {}: the files are not folds of one deal",
                            paths[o].display()
                        ),
                    ));
                }
                _ => {
                    owner.insert(scene, fi);
                }
            }
            let err = angle_deg64(p.map(f64::from), g.map(f64::from));
            frames.prior.extend(p);
            frames.gt.extend(g);
            frames.tau_star.push(tau_star(err) as f32);
            frames.prior_err_deg.push(err);
            frames.nongravity.push(f64::from(v[6]));
            frames.session.push(session);
            raw.corr_logits.push([v[7], v[8], v[9]]);
            raw.img_raw.push([v[10], v[11], v[12]]);
            rows += 1;
        }
        if rows == 0 {
            return Err(bad(1, "no predictions".into()));
        }
    }
    Ok(Predictions {
        frames,
        raw,
        files: paths.to_vec(),
    })
}

/// The scenes of `frames` (a mirrored session counts as its scene).
pub fn scene_set(frames: &Frames) -> BTreeSet<String> {
    frames.session.iter().map(|s| session_scene(s)).collect()
}

/// Refuses predictions of a scene in `other` (the validation or test split): the gate would be
/// fitted on the scenes it is then judged on.
pub fn check_disjoint(
    predictions: &Predictions,
    other: &Frames,
    what: &str,
) -> Result<(), TrainError> {
    let shared: Vec<String> = scene_set(&predictions.frames)
        .intersection(&scene_set(other))
        .cloned()
        .collect();
    if shared.is_empty() {
        Ok(())
    } else {
        Err(TrainError::Config(format!(
            "out-of-fold predictions hold {what} scenes ({}): the gate must be fitted on \
             training scenes only",
            shared.join(", ")
        )))
    }
}

/// The out-of-fold image estimate (unit vector) of every frame of `frames`, in its row order:
/// the k-th frame of a session is the k-th prediction of that session (both keep the
/// dataset's row order), and its prior and ground truth must be the frame's (to 1e-6). Every
/// frame needs a prediction and every prediction a frame: files of another dataset, of another
/// training split or missing a fold are refused, naming the session.
pub fn image_estimates(
    predictions: &Predictions,
    frames: &Frames,
) -> Result<Vec<[f32; 3]>, TrainError> {
    let p = &predictions.frames;
    let mut rows: BTreeMap<&str, Vec<usize>> = BTreeMap::new();
    for (i, s) in p.session.iter().enumerate() {
        rows.entry(s.as_str()).or_default().push(i);
    }
    let mut used: BTreeMap<&str, usize> = BTreeMap::new();
    let bad = |m: String| TrainError::Config(format!("fusion-from: {m}"));
    let close = |a: [f32; 3], b: [f32; 3]| a.iter().zip(&b).all(|(x, y)| (x - y).abs() <= 1e-6);
    let mut out = Vec::with_capacity(frames.len());
    for i in 0..frames.len() {
        let s = frames.session[i].as_str();
        let k = used.entry(s).or_default();
        let j = *rows.get(s).and_then(|r| r.get(*k)).ok_or_else(|| {
            bad(format!(
                "no out-of-fold prediction for frame {} of training session `{s}` (a fold missing?)",
                *k + 1
            ))
        })?;
        *k += 1;
        if !close(p.prior_of(j), frames.prior_of(i)) || !close(p.gt_of(j), frames.gt_of(i)) {
            return Err(bad(format!(
                "frame {k} of session `{s}`: the prediction's prior or ground truth is not the \
                 dataset's (predictions of another dataset?)"
            )));
        }
        let m = predictions.raw.img_raw[j];
        let n = (m[0] * m[0] + m[1] * m[1] + m[2] * m[2]).sqrt();
        if !(n.is_finite() && n > 1e-12) {
            return Err(bad(format!(
                "frame {k} of session `{s}`: the image estimate has no direction"
            )));
        }
        out.push([m[0] / n, m[1] / n, m[2] / n]);
    }
    if let Some((s, r)) = rows.iter().find(|(s, r)| used.get(*s) != Some(&r.len())) {
        return Err(bad(format!(
            "{} predictions of session `{s}`, {} training frames: the files are not of this \
             training split",
            r.len(),
            used.get(s).copied().unwrap_or(0)
        )));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn labels(sessions: &[&str]) -> (Frames, RawOutputs) {
        let mut f = Frames::default();
        let mut r = RawOutputs::default();
        for (i, s) in sessions.iter().enumerate() {
            let a = 0.1 * i as f32;
            let p = [a.sin(), -a.cos(), 0.0];
            f.prior.extend(p);
            f.gt.extend([0.0, -1.0, 0.0]);
            let e = angle_deg64(p.map(f64::from), [0.0, -1.0, 0.0]);
            f.tau_star.push(tau_star(e) as f32);
            f.prior_err_deg.push(e);
            f.nongravity.push(0.01 * i as f64);
            f.session.push(s.to_string());
            r.corr_logits.push([0.5 * a, -0.25, a - 3.0]);
            r.img_raw.push([1.0, -2.0 * a, 0.5]);
        }
        (f, r)
    }

    #[test]
    fn fold_parses_and_rejects_what_is_not_a_fold() {
        assert_eq!("2/3".parse::<Fold>(), Ok(Fold { k: 2, n: 3 }));
        for bad in ["0/3", "4/3", "1/1", "3", "a/b", "1/3/4", ""] {
            assert!(bad.parse::<Fold>().is_err(), "{bad}");
        }
    }

    #[test]
    fn scenes_are_dealt_evenly_and_the_deal_depends_only_on_the_names() {
        let scenes: BTreeSet<String> = (0..10).map(|i| format!("scene{i:02}")).collect();
        let a = fold_of_scenes(&scenes, 3);
        let mut sizes = [0usize; 3];
        a.values().for_each(|&f| sizes[f] += 1);
        sizes.sort();
        assert_eq!(sizes, [3, 3, 4]);
        assert_eq!(a, fold_of_scenes(&scenes, 3));
        // A fixed seed, not the identity order: some scene is not in fold rank % 3.
        assert!(scenes.iter().enumerate().any(|(i, s)| a[s] != i % 3));
    }

    #[test]
    fn predictions_round_trip_through_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let (f, r) = labels(&["alpha-s1", "alpha-s2", "beta-s3"]);
        let path = dir.path().join(PREDICTIONS_FILE);
        write_predictions(&path, &f, &r).unwrap();
        let p = read_predictions(std::slice::from_ref(&path)).unwrap();
        assert_eq!(p.frames.session, f.session);
        assert_eq!(p.raw.corr_logits, r.corr_logits);
        assert_eq!(p.raw.img_raw, r.img_raw);
        for (a, b) in p.frames.prior.iter().zip(&f.prior) {
            assert!((a - b).abs() < 1e-6);
        }
        for (a, b) in p.frames.prior_err_deg.iter().zip(&f.prior_err_deg) {
            assert!((a - b).abs() < 1e-3, "{a} vs {b}");
        }
        assert_eq!(p.frames.tau_star.len(), 3);
        // No temporary file is left beside it.
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn bad_files_give_errors_that_name_the_file_and_line() {
        let dir = tempfile::tempdir().unwrap();
        let (f, r) = labels(&["alpha-s1", "beta-s2"]);
        let good = dir.path().join("good.csv");
        write_predictions(&good, &f, &r).unwrap();
        let text = std::fs::read_to_string(&good).unwrap();
        let cases = [
            ("nan.csv", text.replacen("-0.25", "NaN", 1), "line 2"),
            (
                "short.csv",
                text.lines().take(2).collect::<Vec<_>>().join("\n") + ",\n",
                "line",
            ),
            ("header.csv", text.replacen("h1", "h0", 1), "columns"),
            (
                "empty.csv",
                text.lines().next().unwrap().to_string() + "\n",
                "no predictions",
            ),
            (
                "prior.csv",
                text.replacen("0,-1,0", "0,-2,0", 1),
                "unit vector",
            ),
        ];
        for (name, body, want) in cases {
            let p = dir.path().join(name);
            std::fs::write(&p, body).unwrap();
            let e = read_predictions(std::slice::from_ref(&p))
                .unwrap_err()
                .to_string();
            assert!(e.contains(name) && e.contains(want), "{name}: {e}");
        }
        let missing = read_predictions(&[dir.path().join("missing.csv")]).unwrap_err();
        assert!(missing.to_string().contains("missing.csv"));
        assert!(read_predictions(&[]).is_err());
    }

    #[test]
    fn a_scene_in_two_files_and_a_validation_scene_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let (f, r) = labels(&["alpha-s1"]);
        let (a, b) = (dir.path().join("a.csv"), dir.path().join("b.csv"));
        write_predictions(&a, &f, &r).unwrap();
        write_predictions(&b, &f, &r).unwrap();
        let e = read_predictions(&[a.clone(), b]).unwrap_err().to_string();
        assert!(e.contains("not folds of one deal"), "{e}");
        let p = read_predictions(&[a]).unwrap();
        let (val, _) = labels(&["alpha-s9"]);
        let (other, _) = labels(&["zeta-s9"]);
        assert_eq!(scene_set(&p.frames), scene_set(&val));
        assert!(check_disjoint(&p, &val, "validation").is_err());
        assert!(check_disjoint(&p, &other, "validation").is_ok());
    }

    #[test]
    fn image_estimates_follow_each_session_in_order_and_refuse_what_does_not_match() {
        let (f, r) = labels(&["alpha-s1", "beta-s2", "alpha-s1", "beta-s2"]);
        // The predictions in another order of sessions (fold files concatenated), each
        // session's frames still in their order.
        let order = [1, 3, 0, 2];
        let pick = |idx: &[usize]| {
            let mut pf = Frames::default();
            let mut pr = RawOutputs::default();
            for &i in idx {
                pf.prior.extend(f.prior_of(i));
                pf.gt.extend(f.gt_of(i));
                pf.tau_star.push(f.tau_star[i]);
                pf.prior_err_deg.push(f.prior_err_deg[i]);
                pf.nongravity.push(f.nongravity[i]);
                pf.session.push(f.session[i].clone());
                pr.corr_logits.push(r.corr_logits[i]);
                pr.img_raw.push(r.img_raw[i]);
            }
            Predictions {
                frames: pf,
                raw: pr,
                files: Vec::new(),
            }
        };
        let p = pick(&order);
        let est = image_estimates(&p, &f).unwrap();
        for (i, e) in est.iter().enumerate() {
            let m = r.img_raw[i];
            let n = (m[0] * m[0] + m[1] * m[1] + m[2] * m[2]).sqrt();
            for a in 0..3 {
                assert!((e[a] - m[a] / n).abs() < 1e-6, "frame {i}");
            }
        }
        // A session's frames swapped: priors differ, refused.
        let e = image_estimates(&pick(&[3, 1, 0, 2]), &f).unwrap_err();
        assert!(e.to_string().contains("not the dataset's"), "{e}");
        // A frame without a prediction, and a prediction without a frame.
        let e = image_estimates(&pick(&[1, 3, 0]), &f).unwrap_err();
        assert!(e.to_string().contains("no out-of-fold prediction"), "{e}");
        let (fewer, _) = labels(&["alpha-s1", "beta-s2", "alpha-s1"]);
        let e = image_estimates(&p, &fewer).unwrap_err();
        assert!(e.to_string().contains("not of this training split"), "{e}");
        // An image estimate without a direction.
        let mut zero = pick(&order);
        zero.raw.img_raw[0] = [0.0; 3];
        assert!(image_estimates(&zero, &f).is_err());
    }
}
