//! GravCal on a host computer: everything that needs `std`.
//!
//! | module | what |
//! |---|---|
//! | [`atomic`] | write-to-temporary-then-rename output files |
//! | [`firmware_assets`] | the firmware example's flash assets and golden output (synthetic heads and features) |
//! | [`heads_blob`] | heads-blob writers with `Vec`, int8 calibration, seeded synthetic heads |
//! | [`imu_csv`] | IMU streams as CSV, columns found by name |
//! | [`prior`] | the Mahony gravity prior over a stream, and its output file |
//! | [`prior_eval`] | scoring the prior against simulated, motion-capture or phone references |
//! | [`stats`] | mean / median / P90 / P95 of angular errors |
//! | [`eval_metrics`] | per-frame predictions of every method, scored as in the paper's section 5 |
//! | [`evaluate`] | `gravcal eval`: every Table 1 method on a dataset split |
//! | [`report`] | the evaluation report directory: metrics.json, predictions.csv, report.md, figures |
//! | [`figures`] | PNG figures of an evaluation, with a built-in bitmap font |
//! | [`recording`] | Stray Scanner and EuRoC / TUM-VI recordings, read and written |
//! | [`labels`] | gravity labels in the camera frame (paper section 3.2) |
//! | [`sequence_prior`] | the prior at frame times with the per-sequence IMU → camera fit (section 3.3) |
//! | [`session_sim`] | simulated phone recording sessions with realistic prior errors (Table 1) |
//! | [`cli_backbone`] | the `assets`, `backbone` and `bench` subcommands |
//! | [`backbone`] | EfficientNet-Lite0 weights → ONNX → tract, camera models, the fused remap |
//! | [`panorama`] | equirectangular panoramas (HDR, sRGB photos) sampled in linear light |
//! | [`panorama_level`] | how far a panorama's zenith is from its scene's vertical lines, and levelling it |
//! | [`render`] | camera frames rendered from a panorama: lens, antialiasing, blur, exposure, noise, JPEG |
//! | [`recording_sim`] | simulated Stray / EuRoC recordings rendered from real panoramas |
//! | [`model`] | a trained model folder: heads in f32 and int8 behind the backbone |
//! | [`predict`] | image + prior → corrected gravity (remap, backbone, heads, fusion) |
//! | [`test_time_augmentation`] | the model averaged over the mirrored and quarter-turned input (`--tta`), and the image estimates' spread |
//! | [`overlay`] | gravity arrows on a frame (prior, output, truth) |
//! | [`dataset`] | datasets: frames, labels, priors and cached features; split by session |
//! | [`view_eval`] | the image branch on views at uniformly random orientations (the probes' protocol) |
//! | [`vp_estimator`] | the "VP estimator" baseline: LSD segments, RANSAC vertical vanishing point |
//! | [`vp_refinement`] | the vertical vanishing point searched near a guide (the model's answer), MAP with it |

pub mod atomic;
pub mod backbone;
pub mod cli_backbone;
pub mod dataset;
pub mod eval_metrics;
pub mod evaluate;
pub mod figures;
pub mod film_equalization;
pub mod firmware_assets;
#[doc(hidden)]
pub mod fuzz_entry;
pub mod heads_blob;
pub mod imu_csv;
pub mod labels;
pub mod model;
pub mod overlay;
pub mod panorama;
pub mod panorama_level;
pub mod predict;
pub mod prior;
pub mod prior_eval;
pub mod procedural_scene;
pub mod recording;
pub mod recording_sim;
pub mod render;
pub mod report;
pub mod sequence_prior;
pub mod session_sim;
pub mod stats;
pub mod test_time_augmentation;
pub mod view_eval;
pub mod vp_estimator;
pub mod vp_refinement;
