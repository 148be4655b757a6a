//! Simulated recordings with images: a [`crate::session_sim`] session rendered from a real
//! panorama and written in the layout a real tool writes (Stray Scanner or EuRoC / ASL), so
//! `gravcal dataset build` reads it exactly like a real one.
//!
//! Per session (everything drawn from the session seed):
//! - a panorama yaw (the scene is rotated about the vertical, which changes nothing about
//!   gravity but everything about what the camera sees);
//! - a camera: horizontal field of view 50-90°, principal point within ±2 % of the centre,
//!   square pixels within 0.2 %, and for EuRoC a lens (`radial-tangential` with barrel
//!   distortion k1 ∈ [−0.30, −0.05], or `equidistant` fisheye coefficients) that the
//!   renderer applies and the dataset build undoes. Stray Scanner's `camera_matrix.csv` has no
//!   distortion (ARKit frames are undistorted), so Stray sessions get a pinhole;
//! - exposure (±1 EV around "median luminance → 18 % grey"), exposure time 1/500-1/30 s (motion
//!   blur from the true angular velocity), shot and read noise, JPEG quality 75-95 (Stray) or
//!   8-bit grey PNG (EuRoC's `cam0` is a monochrome camera).
//!
//! `frames` images are rendered at evenly spaced frames of the session (the rest of the camera
//! stream is not written: a recording with fewer, spread-out frames, as a dataset wants). The
//! IMU stream is the whole session's. Positions are written as zero: only orientations matter
//! for gravity, and the session model has no global position.
//!
//! Frames of the files: the pose is the VIO pose (truth + VIO noise), the labels come from it;
//! the images are rendered at the true orientation; the IMU → camera mount carries a per-session
//! perturbation that only the IMU knows (Procrustes recovers it). EuRoC's `T_BS` is the nominal
//! mount of the platform (the phone's rear camera, or the vehicles' forward camera:
//! [`crate::session_sim::nominal_r_body_cam_for`]) and the ground-truth body pose is
//! `R_wc,vio · T_BSᵀ`, so the labels equal the Stray ones.
use std::path::{Path, PathBuf};

use gravcal_nostd::nalgebra::{Matrix3, UnitQuaternion, Vector3};
use gravcal_nostd::sim::{Profile, SensorModel, SimRng};

use crate::backbone::camera::{Camera, Distortion};
use crate::backbone::remap::{TargetPinhole, TargetSpec};
use crate::panorama::{MIRROR_SUFFIX, Panorama};
use crate::recording::euroc::{self, CameraYaml, PoseSample};
use crate::recording::stray::{self, FrameOut};
use crate::recording::{Format, PoseFrame};
use crate::render::{RayTable, RenderSettings, render, write_jpeg};
use crate::session_sim::{
    SessionConfig, SimulatedSession, nominal_r_body_cam_for, simulate_session,
};

/// Random stream of the per-session choices made here (camera, yaw, exposure).
const STREAM_RECORDING: u64 = 0x7265_6364;

/// Motion presets of `gravcal simulate`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MotionPreset {
    /// A phone in the hand, with the calibrated logging errors of [`SessionConfig::paper_mixed`].
    Handheld,
    /// The phone's `Handheld` motion with every hold at a uniformly random attitude
    /// ([`Profile::AnyPose`]), same logging errors: training views at any orientation.
    AnyPose,
    /// Walking while looking at the phone, same logging errors.
    Walking,
    /// Multirotor cruise (flight-controller IMU, 5-20 ms camera ↔ IMU offset, forward-looking
    /// camera as on EuRoC's MAV).
    Mav,
    /// FPV racing (flight-controller IMU, 5-20 ms camera ↔ IMU offset, forward camera tilted
    /// up by [`crate::session_sim::FPV_CAMERA_UPTILT_DEG`]).
    Fpv,
    /// The paper-calibrated phone sessions ([`SessionConfig::paper_mixed`], default).
    Mixed,
}

impl MotionPreset {
    /// All presets.
    pub const ALL: [MotionPreset; 6] = [
        MotionPreset::Handheld,
        MotionPreset::AnyPose,
        MotionPreset::Walking,
        MotionPreset::Mav,
        MotionPreset::Fpv,
        MotionPreset::Mixed,
    ];

    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            MotionPreset::Handheld => "handheld",
            MotionPreset::AnyPose => "any-pose",
            MotionPreset::Walking => "walking",
            MotionPreset::Mav => "mav",
            MotionPreset::Fpv => "fpv",
            MotionPreset::Mixed => "mixed",
        }
    }

    /// The session model of this preset (150 s for phones, 60 s for drones).
    pub fn session(self, seed: u64) -> SessionConfig {
        let phone = SessionConfig::paper_mixed(seed);
        match self {
            MotionPreset::Mixed => phone,
            MotionPreset::Handheld | MotionPreset::AnyPose | MotionPreset::Walking => {
                SessionConfig {
                    profile: match self {
                        MotionPreset::Handheld => Profile::Handheld,
                        MotionPreset::AnyPose => Profile::AnyPose,
                        _ => Profile::Walking,
                    },
                    vehicle: None,
                    ..phone
                }
            }
            MotionPreset::Mav | MotionPreset::Fpv => SessionConfig {
                mount_perturbation_deg: (0.5, 2.0),
                clock_offset_s: (0.005, 0.02),
                timestamp_jitter_s: 0.0005,
                vio_noise_deg: 0.3,
                imu_rate_hz: 200.0,
                sensor: SensorModel::mav(),
                ..SessionConfig::new(
                    seed,
                    60.0,
                    if self == MotionPreset::Mav {
                        Profile::MavCruise
                    } else {
                        Profile::Fpv
                    },
                )
            },
        }
    }
}

impl std::str::FromStr for MotionPreset {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Self::ALL
            .into_iter()
            .find(|p| p.name() == s)
            .ok_or_else(|| {
                let names: Vec<&str> = Self::ALL.iter().map(|p| p.name()).collect();
                format!("unknown profile `{s}` ({})", names.join(", "))
            })
    }
}

/// What one simulated recording looks like.
#[derive(Clone, Debug, PartialEq)]
pub struct RecordingSpec {
    /// Motion and logging model.
    pub preset: MotionPreset,
    /// Output layout.
    pub format: Format,
    /// Image width, px.
    pub width: usize,
    /// Image height, px.
    pub height: usize,
    /// Images to render (evenly spaced over the session).
    pub frames: usize,
    /// Camera frame rate of the session, Hz (`None`: the preset's).
    pub fps: Option<f64>,
    /// IMU rate, Hz (`None`: the preset's).
    pub imu_rate_hz: Option<f64>,
    /// Session length, s (`None`: the preset's).
    pub duration_s: Option<f64>,
    /// Sub-pixel rays per axis (antialiasing).
    pub supersample: u32,
    /// Stray layout only: store the frames as `rgb.mp4` (HEVC, through ffmpeg) as the app
    /// does, instead of an `rgb/` folder of JPEGs.
    pub video: bool,
    /// Simulate in the mirrored world of each panorama ([`Panorama::mirrored`]): the
    /// horizontal-mirror augmentation. Sessions are named `<stem>~mirror-s<seed>` and belong to
    /// the scene of `<stem>` (one split with the unmirrored sessions).
    pub mirror: bool,
    /// Colour augmentation: each frame's red and blue channels scaled by `2^u` relative to
    /// green, `u` uniform in ±[`COLOUR_JITTER_STOPS`] (a white-balance error or colour cast),
    /// drawn from a random stream of its own, so the session (motion, IMU, exposure, noise)
    /// is the one rendered without it.
    pub colour_jitter: bool,
    /// Level each panorama first ([`crate::panorama_level::auto_level`]: measured once per
    /// panorama from its vertical lines, corrected where the measurement is repeatable and the
    /// tilt at least 0.5°), so that the labels hold for photos taken off level.
    pub level: bool,
}

/// Largest white-balance error of [`RecordingSpec::colour_jitter`], in stops (±0.35: ±27 %).
pub const COLOUR_JITTER_STOPS: f64 = 0.35;

impl Default for RecordingSpec {
    fn default() -> Self {
        Self {
            preset: MotionPreset::Mixed,
            format: Format::Stray,
            width: 640,
            height: 480,
            frames: 100,
            fps: None,
            imu_rate_hz: None,
            duration_s: None,
            supersample: 2,
            video: false,
            mirror: false,
            colour_jitter: false,
            level: false,
        }
    }
}

/// Why a recording could not be simulated.
#[derive(Debug, thiserror::Error)]
pub enum RecordingSimError {
    /// The settings are unusable.
    #[error("simulate: {0}")]
    Settings(String),
    /// Writing failed.
    #[error("{path}: {source}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// Encoding `rgb.mp4` failed.
    #[error(transparent)]
    Video(#[from] crate::recording::video::VideoError),
}

/// What was written.
#[derive(Clone, Debug, PartialEq)]
pub struct SimulatedRecording {
    /// The recording folder.
    pub root: PathBuf,
    /// Panorama (scene) name.
    pub scene: String,
    /// Images written.
    pub frames: usize,
    /// The camera.
    pub camera: Camera,
    /// The session's IMU ↔ camera clock offset, s.
    pub clock_offset_s: f64,
}

impl RecordingSpec {
    fn check(&self) -> Result<SessionConfig, RecordingSimError> {
        let bad = |m: &str| Err(RecordingSimError::Settings(m.to_string()));
        if !(16..=4096).contains(&self.width) || !(16..=4096).contains(&self.height) {
            return bad("image size must be 16-4096 px per side");
        }
        if self.frames == 0 {
            return bad("--frames must be at least 1");
        }
        if !(1..=8).contains(&self.supersample) {
            return bad("supersample must be 1-8");
        }
        if self.video && self.format != Format::Stray {
            return bad("--video is for the Stray layout (EuRoC stores PNG frames)");
        }
        if self.video && (!self.width.is_multiple_of(2) || !self.height.is_multiple_of(2)) {
            return bad("--video needs an even width and height (HEVC 4:2:0)");
        }
        let mut cfg = self.preset.session(0);
        for (v, name, lo, hi) in [
            (self.fps, "--fps", 0.1, 1000.0),
            (self.imu_rate_hz, "--imu-rate", 10.0, 10_000.0),
            (self.duration_s, "--duration", 1.0, 36_000.0),
        ] {
            if let Some(v) = v
                && !(v.is_finite() && (lo..=hi).contains(&v))
            {
                return Err(RecordingSimError::Settings(format!(
                    "{name} {v} is outside {lo}-{hi}"
                )));
            }
        }
        cfg.fps = self.fps.unwrap_or(cfg.fps);
        cfg.imu_rate_hz = self.imu_rate_hz.unwrap_or(cfg.imu_rate_hz);
        cfg.duration_s = self.duration_s.unwrap_or(cfg.duration_s);
        let camera_frames = (cfg.duration_s * cfg.fps).floor() as usize;
        if camera_frames < self.frames.max(2) {
            return Err(RecordingSimError::Settings(format!(
                "{} frames requested but the session has only {camera_frames} ({} s at {} fps)",
                self.frames, cfg.duration_s, cfg.fps
            )));
        }
        Ok(cfg)
    }
}

/// Draws of a camera before the lens is taken to be impossible for the image size.
const CAMERA_DRAWS: usize = 64;

/// Draws the session's camera: a lens whose distortion cannot be undone at an image edge (a
/// strong barrel at a wide field of view folds back before it, so the dataset build could not
/// remap it) is drawn again. A camera that inverts on the first draw consumes
/// the random stream exactly as before this check existed.
fn draw_camera(spec: &RecordingSpec, rng: &mut SimRng) -> Result<Camera, RecordingSimError> {
    for _ in 0..CAMERA_DRAWS {
        let camera = draw_camera_once(spec, rng)?;
        if remap_can_undistort(&camera) {
            return Ok(camera);
        }
    }
    Err(RecordingSimError::Settings(format!(
        "camera: no lens of {CAMERA_DRAWS} draws inverts over a {}×{} image",
        spec.width, spec.height
    )))
}

/// Whether the dataset build can undistort the camera: the remap to the backbone's input
/// unprojects the four ends of the principal lines to find the field of view
/// ([`TargetPinhole::for_source`]), which fails where the lens folds back before the image edge.
fn remap_can_undistort(camera: &Camera) -> bool {
    TargetPinhole::for_source(camera, &TargetSpec::default()).is_ok()
}

/// One draw of a camera.
fn draw_camera_once(spec: &RecordingSpec, rng: &mut SimRng) -> Result<Camera, RecordingSimError> {
    let (w, h) = (spec.width as f64, spec.height as f64);
    let hfov = rng.range(50.0, 90.0).to_radians();
    let fx = w / 2.0 / (hfov / 2.0).tan();
    let fy = fx * (1.0 + rng.range(-0.002, 0.002));
    let cx = (w - 1.0) / 2.0 + rng.range(-0.02, 0.02) * w;
    let cy = (h - 1.0) / 2.0 + rng.range(-0.02, 0.02) * h;
    let distortion = match spec.format {
        Format::Stray => Distortion::None,
        Format::Euroc if rng.uniform() < 0.6 => Distortion::RadTan {
            k1: rng.range(-0.30, -0.05),
            k2: rng.range(0.0, 0.08),
            p1: rng.range(-5e-4, 5e-4),
            p2: rng.range(-5e-4, 5e-4),
            k3: 0.0,
        },
        Format::Euroc => Distortion::Equidistant {
            k1: rng.range(-0.02, 0.04),
            k2: rng.range(-0.01, 0.01),
            k3: 0.0,
            k4: 0.0,
        },
    };
    Camera::new(spec.width, spec.height, fx, fy, cx, cy, distortion)
        .map_err(|e| RecordingSimError::Settings(format!("camera: {e}")))
}

/// Angular velocity in the camera frame at frame `k` (central difference of the true poses).
fn omega_cam(session: &SimulatedSession, k: usize) -> Vector3<f64> {
    let f = &session.frames;
    let (a, b) = (k.saturating_sub(1), (k + 1).min(f.len() - 1));
    if a == b {
        return Vector3::zeros();
    }
    let dq = f[a].r_world_cam_true.inverse() * f[b].r_world_cam_true;
    dq.scaled_axis() / (f[b].t_s - f[a].t_s)
}

/// Simulates one recording of `pano` into `root` (created; files written atomically, images
/// first and the pose files last, so an interrupted run leaves no readable recording).
pub fn simulate_recording(
    pano: &Panorama,
    root: &Path,
    seed: u64,
    spec: &RecordingSpec,
) -> Result<SimulatedRecording, RecordingSimError> {
    let mut cfg = spec.check()?;
    let mirrored;
    let pano = if spec.mirror {
        mirrored = pano.mirrored();
        &mirrored
    } else {
        pano
    };
    let preset = spec.preset.session(seed);
    cfg = SessionConfig {
        seed,
        fps: cfg.fps,
        imu_rate_hz: cfg.imu_rate_hz,
        duration_s: cfg.duration_s,
        ..preset
    };
    let session = simulate_session(&cfg);
    let mut rng = SimRng::new(seed, STREAM_RECORDING);
    let camera = draw_camera(spec, &mut rng)?;
    let yaw = UnitQuaternion::from_axis_angle(
        &Vector3::z_axis(),
        rng.range(-1.0, 1.0) * std::f64::consts::PI,
    );
    let table = RayTable::new(&camera, spec.supersample, &mut rng);
    let quality = rng.range(75.0, 95.0).round() as u8;
    let n = session.frames.len();
    let picks: Vec<usize> = (0..spec.frames)
        .map(|i| ((i as f64 + 0.5) * n as f64 / spec.frames as f64) as usize)
        .map(|k| k.min(n - 1))
        .collect();

    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| RecordingSimError::Io { path, source }
    };
    // With `video`, JPEG frames go to a scratch folder that becomes rgb.mp4.
    let scratch = if spec.video {
        std::fs::create_dir_all(root).map_err(io(root))?;
        Some(
            tempfile::Builder::new()
                .prefix(".rgb-frames-")
                .tempdir_in(root)
                .map_err(io(root))?,
        )
    } else {
        None
    };
    let img_dir = match (spec.format, &scratch) {
        (Format::Stray, Some(dir)) => dir.path().to_path_buf(),
        (Format::Stray, None) => root.join("rgb"),
        (Format::Euroc, _) => root.join("mav0/cam0/data"),
    };
    std::fs::create_dir_all(&img_dir).map_err(io(&img_dir))?;
    let mut colour_rng = SimRng::new(seed, STREAM_RECORDING ^ 2);
    for (i, &k) in picks.iter().enumerate() {
        let f = &session.frames[k];
        let colour_gain = if spec.colour_jitter {
            let mut stops =
                || 2f64.powf(colour_rng.range(-COLOUR_JITTER_STOPS, COLOUR_JITTER_STOPS)) as f32;
            let (r, b) = (stops(), stops());
            [r, 1.0, b]
        } else {
            [1.0; 3]
        };
        let settings = RenderSettings {
            supersample: spec.supersample,
            blur_steps: 4,
            exposure_s: 1.0 / rng.range(30.0, 500.0),
            exposure_gain: 2f64.powf(rng.range(-1.0, 1.0)) as f32,
            shot_gain: rng.range(1e-4, 1e-3) as f32,
            read_noise: rng.range(1e-3, 4e-3) as f32,
            colour_gain,
        };
        let img = render(
            pano,
            &table,
            &(yaw * f.r_world_cam_true),
            &omega_cam(&session, k),
            &settings,
            &mut rng,
        );
        match spec.format {
            Format::Stray => {
                let p = img_dir.join(format!("{i:06}.jpg"));
                write_jpeg(&p, &img, quality).map_err(io(&p))?;
            }
            Format::Euroc => {
                let p = img_dir.join(format!("{}.png", (f.t_s * 1e9).round() as i64));
                let grey = image::DynamicImage::ImageRgb8(img).into_luma8();
                crate::atomic::write_atomic(&p, |w| {
                    grey.write_to(w, image::ImageFormat::Png)
                        .map_err(std::io::Error::other)
                })
                .map_err(io(&p))?;
            }
        }
    }

    if let Some(dir) = &scratch {
        let jpgs: Vec<std::path::PathBuf> = (0..picks.len())
            .map(|i| dir.path().join(format!("{i:06}.jpg")))
            .collect();
        crate::recording::video::encode_frames(&jpgs, cfg.fps, &root.join("rgb.mp4"))?;
    }
    drop(scratch);

    match spec.format {
        Format::Stray => {
            let frames: Vec<FrameOut> = picks
                .iter()
                .enumerate()
                .map(|(i, &k)| FrameOut {
                    index: i as u64,
                    t_s: session.frames[k].t_s,
                    r_world_cam: session.frames[k].r_world_cam_vio,
                    position_m: Vector3::zeros(),
                })
                .collect();
            let k = Matrix3::new(
                camera.fx, 0.0, camera.cx, 0.0, camera.fy, camera.cy, 0.0, 0.0, 1.0,
            );
            stray::write(root, &frames, &session.imu.rows, &k, PoseFrame::Arkit)
                .map_err(io(root))?;
        }
        Format::Euroc => {
            // The calibration a user would have: the nominal mount of the platform.
            let nominal = nominal_r_body_cam_for(session.config.profile);
            let times: Vec<f64> = picks.iter().map(|&k| session.frames[k].t_s).collect();
            // Ground truth at every camera frame of the session (as a mocap system would give
            // at its own rate), so interpolation at the image times is exact.
            let gt: Vec<PoseSample> = session
                .frames
                .iter()
                .map(|f| PoseSample {
                    t_s: f.t_s,
                    r_world_body: f.r_world_cam_vio * nominal.inverse(),
                    position_m: Vector3::zeros(),
                })
                .collect();
            let (model, distortion) = match camera.distortion {
                Distortion::RadTan { k1, k2, p1, p2, .. } => {
                    ("radial-tangential", [k1, k2, p1, p2])
                }
                Distortion::Equidistant { k1, k2, k3, k4 } => ("equidistant", [k1, k2, k3, k4]),
                Distortion::None => ("radial-tangential", [0.0; 4]),
            };
            let cam = CameraYaml {
                r_body_cam: nominal.to_rotation_matrix(),
                intrinsics: [camera.fx, camera.fy, camera.cx, camera.cy],
                distortion_model: model,
                distortion,
                resolution: [spec.width as u32, spec.height as u32],
                rate_hz: cfg.fps,
            };
            euroc::write(root, &session.imu.rows, &times, &cam, &gt).map_err(io(root))?;
        }
    }
    Ok(SimulatedRecording {
        root: root.to_path_buf(),
        scene: pano.name.clone(),
        frames: picks.len(),
        camera,
        clock_offset_s: session.clock_offset_s,
    })
}

/// Seed of session `i` of a run seeded `seed`.
pub fn session_seed(seed: u64, i: usize) -> u64 {
    seed.wrapping_mul(1_000_003).wrapping_add(i as u64)
}

/// Whether `root` holds a finished simulated recording (its pose file is written last).
pub fn is_finished(root: &Path, format: Format) -> bool {
    match format {
        Format::Stray => root.join("odometry.csv").is_file(),
        Format::Euroc => root
            .join("mav0/state_groundtruth_estimate0/data.csv")
            .is_file(),
    }
}

/// One line of [`simulate_recordings`]' outcome.
#[derive(Debug)]
pub struct SessionOutcome {
    /// Folder name.
    pub name: String,
    /// `Ok(None)`: already there (skipped); `Ok(Some)`: written; `Err`: failed.
    pub result: Result<Option<SimulatedRecording>, String>,
}

/// What `--level` did with one panorama ([`RecordingSpec::level`]).
#[derive(Debug, Clone)]
pub struct PanoramaLevelling {
    /// The panorama file.
    pub panorama: PathBuf,
    /// Its measurement ([`crate::panorama_level::measure`]), or why there is none (it could
    /// not be loaded, or has too few lines): then it is rendered as it is
    /// ([`crate::panorama_level::verdict`] says it in words).
    pub measured: Result<crate::panorama_level::Levelness, String>,
}

impl PanoramaLevelling {
    /// The vertical it was levelled to ([`crate::panorama_level::correction`]); `None`: it
    /// was rendered as it is.
    pub fn correction(&self) -> Option<Vector3<f64>> {
        self.measured
            .as_ref()
            .ok()
            .and_then(crate::panorama_level::correction)
    }
}

/// What [`simulate_recordings`] did.
#[derive(Debug)]
pub struct Simulation {
    /// One outcome per session, in session order.
    pub sessions: Vec<SessionOutcome>,
    /// With [`RecordingSpec::level`], one entry per panorama, in the order given; else empty.
    pub levelling: Vec<PanoramaLevelling>,
}

/// `sessions` recordings under `out`, named `<scene>-s<session seed>`: session `i` uses
/// panorama `order[i mod n]` of a seeded shuffle of `panoramas` (so every scene is used before
/// any repeats), in parallel (rayon). Finished recordings are skipped, so an interrupted run
/// continues where it stopped. `progress` is called once per finished session.
pub fn simulate_recordings(
    panoramas: &[PathBuf],
    out: &Path,
    sessions: usize,
    seed: u64,
    spec: &RecordingSpec,
    progress: &(dyn Fn(&SessionOutcome) + Sync),
) -> Result<Simulation, RecordingSimError> {
    use rayon::prelude::*;
    spec.check()?;
    if panoramas.is_empty() {
        return Err(RecordingSimError::Settings("no panoramas given".into()));
    }
    let mut order: Vec<usize> = (0..panoramas.len()).collect();
    let mut rng = SimRng::new(seed, STREAM_RECORDING ^ 1);
    for i in (1..order.len()).rev() {
        order.swap(i, (rng.next_u64() % (i as u64 + 1)) as usize);
    }
    std::fs::create_dir_all(out).map_err(|source| RecordingSimError::Io {
        path: out.to_path_buf(),
        source,
    })?;
    // With `level`, each panorama's vertical is measured once, before any session.
    let levelling: Vec<PanoramaLevelling> = if spec.level {
        panoramas
            .par_iter()
            .map(|p| {
                let settings = crate::panorama_level::LevelSettings::default();
                let measured = Panorama::load(p)
                    .map_err(|e| e.to_string())
                    .and_then(|pano| {
                        crate::panorama_level::measure(&pano, &settings).map_err(|e| e.to_string())
                    });
                PanoramaLevelling {
                    panorama: p.clone(),
                    measured,
                }
            })
            .collect()
    } else {
        Vec::new()
    };
    let verticals: Vec<Option<Vector3<f64>>> = (0..panoramas.len())
        .map(|i| levelling.get(i).and_then(PanoramaLevelling::correction))
        .collect();
    let outcomes = (0..sessions)
        .into_par_iter()
        .map(|i| {
            let path = &panoramas[order[i % order.len()]];
            let vertical = verticals[order[i % order.len()]];
            let s = session_seed(seed, i);
            let stem = path
                .file_stem()
                .map_or_else(|| "scene".into(), |n| n.to_string_lossy().into_owned());
            let mirror = if spec.mirror { MIRROR_SUFFIX } else { "" };
            let name = format!("{stem}{mirror}-s{s}");
            let root = out.join(&name);
            let result = if is_finished(&root, spec.format) {
                Ok(None)
            } else {
                Panorama::load(path)
                    .map_err(|e| e.to_string())
                    .map(|pano| match vertical {
                        Some(v) => crate::panorama_level::leveled(&pano, &v),
                        None => pano,
                    })
                    .and_then(|pano| {
                        simulate_recording(&pano, &root, s, spec).map_err(|e| e.to_string())
                    })
                    .map(Some)
            };
            let o = SessionOutcome { name, result };
            progress(&o);
            o
        })
        .collect();
    Ok(Simulation {
        sessions: outcomes,
        levelling,
    })
}

/// The scene (panorama) a simulated recording folder was made from: the folder name up to the
/// last `-s<N>` (see `gravcal simulate`'s naming `<scene>-s<seed>`), or the whole name.
pub fn scene_of(recording_name: &str) -> String {
    match recording_name.rfind("-s") {
        Some(i) if recording_name[i + 2..].chars().all(|c| c.is_ascii_digit()) && i > 0 => {
            recording_name[..i].to_string()
        }
        _ => recording_name.to_string(),
    }
}

/// The panorama scene of a simulated session (its recording name): [`scene_of`], then
/// [`crate::panorama::scene_of`], so that mirrored sessions and the resolution suffixes of a
/// panorama's files count as one scene, as the dataset builder groups its splits.
pub fn session_scene(session: &str) -> String {
    crate::panorama::scene_of(&scene_of(session))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn level_reports_what_it_did_with_each_panorama() {
        let tmp = tempfile::tempdir().unwrap();
        let save = |p: &Panorama, name: &str| {
            let img = image::RgbImage::from_fn(p.width as u32, p.height as u32, |x, y| {
                let c = p.rgb[y as usize * p.width + x as usize];
                image::Rgb(c.map(|v| (crate::panorama::linear_to_srgb(v) * 255.0).round() as u8))
            });
            let path = tmp.path().join(name);
            img.save(&path).unwrap();
            path
        };
        let tilted = save(&crate::panorama_level::tests::striped(8.0), "tilted.png");
        let level = save(&crate::panorama_level::tests::striped(0.0), "level.png");
        let flat = save(
            &Panorama {
                name: "flat".into(),
                width: 256,
                height: 128,
                rgb: vec![[0.3; 3]; 256 * 128],
                hdr: false,
            },
            "flat.png",
        );
        let spec = RecordingSpec {
            width: 64,
            height: 48,
            frames: 2,
            duration_s: Some(4.0),
            supersample: 1,
            level: true,
            ..RecordingSpec::default()
        };
        let files = [tilted.clone(), level.clone(), flat.clone()];
        let sim =
            simulate_recordings(&files, &tmp.path().join("recs"), 3, 1, &spec, &|_| {}).unwrap();
        assert_eq!(sim.sessions.len(), 3);
        assert!(sim.sessions.iter().all(|o| matches!(o.result, Ok(Some(_)))));
        let by_file: Vec<_> = sim.levelling.iter().map(|l| &l.panorama).collect();
        assert_eq!(by_file, files.iter().collect::<Vec<_>>());
        let [t, l, f] = &sim.levelling[..] else {
            panic!("{:?}", sim.levelling)
        };
        let m = t.measured.as_ref().unwrap();
        assert!(
            t.correction().is_some() && (m.tilt_deg - 8.0).abs() < 0.5,
            "{t:?}"
        );
        let m = l.measured.as_ref().unwrap();
        assert!(l.correction().is_none() && m.tilt_deg < 0.5, "{l:?}");
        assert!(f.correction().is_none() && f.measured.is_err(), "{f:?}");
        for (x, words) in [(t, "levelled"), (l, "level already"), (f, "left as it is")] {
            let v = crate::panorama_level::verdict(&x.measured);
            assert!(v.starts_with(words), "{v}");
        }
        // Without `level` nothing is measured.
        let plain = RecordingSpec {
            level: false,
            ..spec
        };
        let sim =
            simulate_recordings(&files, &tmp.path().join("plain"), 1, 1, &plain, &|_| {}).unwrap();
        assert!(sim.levelling.is_empty());
    }

    #[test]
    fn presets_parse_and_settings_are_checked() {
        for p in MotionPreset::ALL {
            assert_eq!(p.name().parse::<MotionPreset>().unwrap(), p);
        }
        let err = "boat".parse::<MotionPreset>().unwrap_err();
        assert_eq!(
            err,
            "unknown profile `boat` (handheld, any-pose, walking, mav, fpv, mixed)"
        );
        let spec = RecordingSpec {
            frames: 10_000_000,
            ..RecordingSpec::default()
        };
        assert!(matches!(spec.check(), Err(RecordingSimError::Settings(_))));
        let spec = RecordingSpec {
            fps: Some(f64::NAN),
            ..RecordingSpec::default()
        };
        assert!(spec.check().is_err());
        assert_eq!(scene_of("venice_sunset_1k-s12"), "venice_sunset_1k");
        assert_eq!(scene_of("my-scan"), "my-scan");
    }

    #[test]
    fn every_drawn_lens_can_be_undistorted_by_the_dataset_build() {
        // A strong barrel at a wide field of view folds back before the image edge; such draws
        // were once written and then refused by the dataset build ("the distortion does not
        // invert there"). Now they are drawn again, and only they.
        let spec = RecordingSpec {
            format: Format::Euroc,
            width: 320,
            height: 240,
            ..RecordingSpec::default()
        };
        let mut redrawn = 0;
        for seed in 0..400 {
            let camera = draw_camera(&spec, &mut SimRng::new(seed, 5)).unwrap();
            assert!(remap_can_undistort(&camera), "seed {seed}");
            crate::backbone::remap::RemapTable::new(
                &camera,
                &TargetSpec::default(),
                &crate::backbone::remap::Normalization {
                    mean: [127.0; 3],
                    std: [128.0; 3],
                },
            )
            .unwrap();
            let first = draw_camera_once(&spec, &mut SimRng::new(seed, 5)).unwrap();
            if first != camera {
                assert!(
                    !remap_can_undistort(&first),
                    "seed {seed}: a good lens redrawn"
                );
                redrawn += 1;
            }
        }
        // The check is not vacuous: some first draws fold back (10 of these 400).
        assert!(redrawn > 0, "no draw needed redrawing");
        let folding = Camera::new(
            320,
            240,
            160.0 / 45f64.to_radians().tan(),
            160.0,
            159.5,
            119.5,
            // r (1 − 0.4 r²) folds back at r = 0.91, inside the image's half-width of 1.
            Distortion::RadTan {
                k1: -0.40,
                k2: 0.0,
                p1: 0.0,
                p2: 0.0,
                k3: 0.0,
            },
        )
        .unwrap();
        assert!(!remap_can_undistort(&folding));
    }
}
