//! The image branch on single views at uniformly random orientations: the protocol of the
//! trainer issue's probes ("crops at uniformly random orientations" of held-out panoramas),
//! so that the image-only error can be compared with their table like for like.
//!
//! Per panorama, `views` static frames (no motion blur) are rendered with a distortion-free
//! camera of horizontal field of view uniform in `fov_deg`, at an orientation uniform on SO(3)
//! ([`SimRng::rotation`]), from one seeded stream per panorama, keyed by the panorama's name
//! (so a scene gets the same views whatever other panoramas are listed with it); each goes
//! through the model's own preprocessing and backbone ([`Predictor`]) and its image-only
//! estimate `g_img` is compared with the true gravity ([`gravity_label`]). The image head does
//! not read the prior, so none is simulated.
use gravcal_nostd::nalgebra::Vector3;
use gravcal_nostd::sim::SimRng;

use crate::backbone::camera::Camera;
use crate::backbone::image_input::RgbFrame;
use crate::labels::gravity_label;
use crate::panorama::{Panorama, scene_of};
use crate::predict::{PredictError, Predictor, angle_deg};
use crate::render::{RayTable, RenderSettings, render};
use crate::test_time_augmentation::Tta;

/// How the views are drawn.
#[derive(Clone, Copy, Debug)]
pub struct ViewOptions {
    /// Views per panorama.
    pub views: usize,
    /// Seed of every random draw.
    pub seed: u64,
    /// Frame size, px.
    pub width: usize,
    /// Frame height, px.
    pub height: usize,
    /// Horizontal field of view range, degrees (uniform).
    pub fov_deg: (f64, f64),
    /// Test-time augmentation of each view ([`crate::test_time_augmentation`]).
    pub tta: Tta,
}

impl Default for ViewOptions {
    fn default() -> Self {
        Self {
            views: 50,
            seed: 1,
            width: 320,
            height: 240,
            fov_deg: (50.0, 90.0),
            tta: Tta::None,
        }
    }
}

/// One view's result.
#[derive(Clone, Debug, PartialEq)]
pub struct ViewResult {
    /// Scene of the panorama.
    pub scene: String,
    /// Index of the view within its panorama.
    pub view: usize,
    /// Horizontal field of view, degrees.
    pub fov_deg: f64,
    /// Tilt of the true gravity from "upright" (angle to (0, 0, −1)), degrees: the error of
    /// always predicting upright.
    pub upright_err_deg: f64,
    /// Angle between the image-only estimate and the true gravity, degrees.
    pub image_err_deg: f64,
}

/// Which panoramas a view evaluation uses, from a model's `manifest.json` (`data.*_scenes`).
#[derive(Clone, Debug, PartialEq)]
pub enum ViewSplit {
    /// The scenes of one listed split (`val` or `test`).
    Listed(Vec<String>),
    /// Scenes in none of the train, val and test lists: never trained on and never used to
    /// choose or calibrate the model (the probes' "other panoramas").
    Outside(Vec<String>),
}

impl ViewSplit {
    /// The split named `val`, `test` or `outside` of a model's manifest. Training entries
    /// carry a ` (mirrored)` suffix where mirrored sessions were used; it names the same scene.
    pub fn from_manifest(manifest: &serde_json::Value, split: &str) -> Result<Self, String> {
        let listed = |name: &str| -> Result<Vec<String>, String> {
            let key = format!("/data/{name}_scenes");
            let list = manifest
                .pointer(&key)
                .and_then(|v| v.as_array())
                .ok_or_else(|| {
                    format!("manifest.json has no `{key}` (a model from an older trainer)")
                })?;
            Ok(list
                .iter()
                .filter_map(|s| s.as_str())
                .map(|s| s.strip_suffix(" (mirrored)").unwrap_or(s).to_string())
                .collect())
        };
        match split {
            "val" | "test" => Ok(Self::Listed(listed(split)?)),
            "outside" => {
                let mut all = listed("train")?;
                all.extend(listed("val")?);
                all.extend(listed("test")?);
                Ok(Self::Outside(all))
            }
            other => Err(format!("--split {other}: expected val, test or outside")),
        }
    }

    /// Whether the panorama file with this stem (e.g. `pmndrs_city`, `noon_grass_1k`) belongs.
    pub fn includes(&self, stem: &str) -> bool {
        match self {
            Self::Listed(s) => s.contains(&scene_of(stem)),
            Self::Outside(s) => !s.contains(&scene_of(stem)),
        }
    }
}

/// The scenes of some view results, each once, in the order of their first view. Several
/// panorama files can be one scene (the registry's `blender_sunrise` and `pmndrs_sunrise` are
/// both `spruit_sunrise`), and they need not be adjacent in file order.
pub fn scenes_in_order(results: &[ViewResult]) -> Vec<&str> {
    let mut names: Vec<&str> = Vec::new();
    for r in results {
        if !names.contains(&r.scene.as_str()) {
            names.push(&r.scene);
        }
    }
    names
}

/// The random stream of a panorama's views: the first 8 bytes of the SHA-256 of its name.
fn stream_of(name: &str) -> u64 {
    use sha2::{Digest, Sha256};
    let d = Sha256::digest(name.as_bytes());
    u64::from_le_bytes(d[..8].try_into().expect("a SHA-256 has 32 bytes"))
}

/// The views of one panorama and their image-only errors. The views depend on `opts` and
/// `pano.name` only.
pub fn evaluate_panorama(
    predictor: &Predictor,
    pano: &Panorama,
    opts: &ViewOptions,
) -> Result<Vec<ViewResult>, PredictError> {
    let mut rng = SimRng::new(opts.seed, stream_of(&pano.name));
    let settings = RenderSettings {
        supersample: 1,
        blur_steps: 1,
        ..RenderSettings::default()
    };
    let scene = scene_of(&pano.name);
    let mut out = Vec::with_capacity(opts.views);
    for view in 0..opts.views {
        let (lo, hi) = opts.fov_deg;
        let fov = lo + (hi - lo) * rng.uniform();
        let f = opts.width as f64 / 2.0 / (fov.to_radians() / 2.0).tan();
        let camera = Camera::centred_pinhole(opts.width, opts.height, f)
            .map_err(|e| PredictError::Camera(e.to_string()))?;
        let r = rng.rotation();
        let table = RayTable::new(&camera, 1, &mut rng);
        let img = render(pano, &table, &r, &Vector3::zeros(), &settings, &mut rng);
        let frame = RgbFrame {
            width: opts.width,
            height: opts.height,
            data: img.into_raw(),
        };
        let table = predictor.remap_for(&camera)?;
        let p = predictor.predict_frame(&frame, &table, [0.0, 0.0, -1.0], false, opts.tta)?;
        let g = gravity_label(&r);
        let g = [g.x, g.y, g.z];
        out.push(ViewResult {
            scene: scene.clone(),
            view,
            fov_deg: fov,
            upright_err_deg: angle_deg(&g, &[0.0, 0.0, -1.0]),
            image_err_deg: angle_deg(&g, &p.g_img),
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scenes_in_order_lists_a_scene_of_two_files_once() {
        let v = |scene: &str| ViewResult {
            scene: scene.into(),
            view: 0,
            fov_deg: 60.0,
            upright_err_deg: 0.0,
            image_err_deg: 0.0,
        };
        let results = [
            v("spruit_sunrise"),
            v("pmndrs_lab"),
            v("spruit_sunrise"),
            v("pmndrs_sky"),
        ];
        assert_eq!(
            scenes_in_order(&results),
            ["spruit_sunrise", "pmndrs_lab", "pmndrs_sky"]
        );
        assert!(scenes_in_order(&[]).is_empty());
    }

    #[test]
    fn random_views_tilt_like_uniform_orientations() {
        // Uniform on SO(3): the tilt of the gravity label is distributed as the angle of a
        // uniform direction from a pole, mean 90°, P(tilt < 60°) = (1 − cos 60°)/2 = 1/4.
        let mut rng = SimRng::new(3, 1);
        let tilts: Vec<f64> = (0..20_000)
            .map(|_| {
                let g = gravity_label(&rng.rotation());
                angle_deg(&[g.x, g.y, g.z], &[0.0, 0.0, -1.0])
            })
            .collect();
        let st = crate::stats::ErrorStats::of(&tilts);
        let (mean, median) = (st.mean, st.median);
        assert!(
            (mean - 90.0).abs() < 1.0 && (median - 90.0).abs() < 1.5,
            "{mean} {median}"
        );
        let below = tilts.iter().filter(|t| **t < 60.0).count() as f64 / tilts.len() as f64;
        assert!((below - 0.25).abs() < 0.015, "{below}");
    }

    #[test]
    fn outside_split_is_every_scene_in_no_list() {
        let m = serde_json::json!({"data": {
            "train_scenes": ["lebombo (mirrored)", "pmndrs_lab"],
            "val_scenes": ["noon_grass"],
            "test_scenes": ["potsdamer_platz"],
        }});
        let val = ViewSplit::from_manifest(&m, "val").unwrap();
        assert!(val.includes("noon_grass_1k") && !val.includes("pmndrs_lab"));
        let out = ViewSplit::from_manifest(&m, "outside").unwrap();
        // A mirrored training entry and a registry copy of a test scene are not outside.
        for inside in [
            "lebombo_1k",
            "pmndrs_apartment",
            "pmndrs_lab",
            "noon_grass_1k",
            "pmndrs_city",
        ] {
            assert!(!out.includes(inside), "{inside}");
        }
        for unseen in ["blender_courtyard", "pmndrs_esplanade", "panolens_golf"] {
            assert!(out.includes(unseen), "{unseen}");
        }
        let e = ViewSplit::from_manifest(&m, "train").unwrap_err();
        assert!(e.contains("expected val, test or outside"), "{e}");
        let old = serde_json::json!({"data": {"val_scenes": []}});
        let e = ViewSplit::from_manifest(&old, "outside").unwrap_err();
        assert!(e.contains("data/train_scenes"), "{e}");
    }
}
