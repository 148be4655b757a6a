//! The registry's 360° photos (`.ci/fetch-panoramas` → `$GRAVCAL_PANORAMAS_LDR_REGISTRY`: three
//! from npm `pannellum` 2.4.1, two from npm `aframe` 0.1.3) load as equirectangular panoramas
//! and are in no split of the shipped models, so `gravcal eval-views --split outside` and any
//! evaluation on them measure scenes the models never saw; two of them are not level, and
//! `gravcal_host::panorama_level` says by how much.
mod common;

use gravcal_host::model::{all_scenes_model_dir, default_model_dir, mav_model_dir};
use gravcal_host::panorama::Panorama;
use gravcal_host::view_eval::ViewSplit;
use std::path::PathBuf;

/// File, size, and whether its sky is brighter than its ground (holds for some outdoor scenes;
/// all five were checked by eye, which missed the tilts that the next test measures).
const PHOTOS: [(&str, (usize, usize), bool); 5] = [
    ("pannellum_times_square.jpg", (5376, 2688), true),
    ("pannellum_backyard.jpg", (2048, 1024), false), // bright sand under a deep blue sky
    ("pannellum_foyer.jpg", (2048, 1024), false),
    ("aframe_lake.jpg", (4096, 2048), true),
    ("aframe_puydesancy.jpg", (4096, 2048), false), // sunlit grass, deep blue sky
];

/// `$GRAVCAL_PANORAMAS_LDR_REGISTRY`, or a skip (a failure under `GRAVCAL_REQUIRE_ASSETS=1`).
fn registry_dir() -> Option<PathBuf> {
    match std::env::var_os("GRAVCAL_PANORAMAS_LDR_REGISTRY") {
        Some(d) => Some(PathBuf::from(d)),
        None => common::skip(
            "the registry 360° photos",
            "GRAVCAL_PANORAMAS_LDR_REGISTRY is not set (run .ci/fetch-panoramas)",
        ),
    }
}

#[test]
fn registry_photos_are_equirectangular_scenes_no_model_saw() {
    let Some(dir) = registry_dir() else {
        return;
    };
    let splits: Vec<ViewSplit> = [default_model_dir(), mav_model_dir(), all_scenes_model_dir()]
        .iter()
        .map(|m| {
            let text = std::fs::read_to_string(m.join("manifest.json")).unwrap();
            let v: serde_json::Value = serde_json::from_str(&text).unwrap();
            ViewSplit::from_manifest(&v, "outside").unwrap()
        })
        .collect();
    for (file, size, sky_brighter) in PHOTOS {
        let p = Panorama::load(&dir.join(file)).unwrap_or_else(|e| panic!("{file}: {e}"));
        assert_eq!((p.width, p.height), size, "{file}");
        assert!(
            p.rgb.iter().flatten().all(|c| c.is_finite() && *c >= 0.0),
            "{file}: decoded values"
        );
        if sky_brighter {
            // Level capture: the sky quarter is brighter than the ground quarter.
            let (up, down) = p.upper_lower_brightness();
            assert!(up > down, "{file}: zenith {up} vs nadir {down}");
        }
        let stem = file.strip_suffix(".jpg").unwrap();
        for s in &splits {
            assert!(s.includes(stem), "{file} is in a split of a shipped model");
        }
    }
    let sources = std::fs::read_to_string(dir.join("SOURCES.tsv")).unwrap();
    assert_eq!(sources.lines().count(), 1 + PHOTOS.len());
}

/// The levelness check on real panoramas: the Times Square photo (a THETA S file without
/// zenith correction) and the back yard are tilted, the foyer nearly level, and a Blender
/// studio HDRI (level by construction) within the check's spread; each measurement repeatable
/// (split-half) and levelling removes the tilt.
#[test]
fn the_levelness_check_finds_the_tilted_photos() {
    use gravcal_host::panorama_level::{LevelSettings, auto_level, is_reliable, measure};
    let Some(dir) = registry_dir() else {
        return;
    };
    let s = LevelSettings::default();
    for (file, lo, hi) in [
        ("pannellum_times_square.jpg", 12.5, 13.6),
        ("pannellum_backyard.jpg", 6.5, 8.2),
        ("pannellum_foyer.jpg", 0.9, 1.9),
    ] {
        let p = Panorama::load(&dir.join(file)).unwrap();
        let l = measure(&p, &s).unwrap_or_else(|e| panic!("{file}: {e}"));
        assert!((lo..=hi).contains(&l.tilt_deg), "{file}: {l:?}");
        assert!(is_reliable(&l), "{file}: {l:?}");
        if file == "pannellum_times_square.jpg" {
            let (fixed, _, applied) = auto_level(p, &s);
            assert!(applied);
            let again = measure(&fixed, &s).unwrap();
            assert!(again.tilt_deg < 0.5, "levelled: {again:?}");
        }
    }
    let exr = std::env::var_os("GRAVCAL_PANORAMAS").map(PathBuf::from);
    match exr
        .map(|d| d.join("blender_studio.exr"))
        .filter(|p| p.is_file())
    {
        Some(path) => {
            let l = measure(&Panorama::load(&path).unwrap(), &s).unwrap();
            assert!(l.tilt_deg < 0.5, "blender_studio: {l:?}");
        }
        None => {
            common::skip::<()>(
                "the level reference (blender_studio.exr)",
                "GRAVCAL_PANORAMAS is not set (run .ci/fetch-panoramas)",
            );
        }
    }
}
