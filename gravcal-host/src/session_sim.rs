//! A simulated phone recording session, in memory: the IMU stream as the phone logs it, camera
//! frames with the VIO pose, the true pose and the IMU → camera mount, with the imperfections
//! that make real IMU gravity priors bad (paper section 3.3, Table 1 "IMU prior" row).
//!
//! [`simulate_session`] runs the seeded no_std simulator ([`gravcal_nostd::sim`]) on a
//! [`Profile`] (default [`Profile::Mixed`]: handheld, walking, table) and layers on top of it,
//! each switchable ([`Mechanism`]): vehicle rides, episodes of vigorous handling at arm's length,
//! landscape holds; then what the phone's logging adds: an IMU → camera clock offset, timestamp
//! jitter and a temperature-driven gyro bias drift; and a VIO pose with a little noise.
//! [`SimulatedSession::to_recording`] turns it into a [`Recording`] ([`Format::Stray`], no
//! images), so the standard [`crate::sequence_prior::sequence_prior`] pipeline runs on it
//! unchanged.
//!
//! # Frames
//! - World: Z up (as every [`Recording`]).
//! - Phone body = IMU body of the simulator: X right, Y up along the screen, Z out of the
//!   screen.
//! - Camera: the rear camera, CV frame (X right, Y down, Z forward). It looks along −Z of the
//!   phone and its image Y runs along −Y, so its axes are the phone's `(x, −y, −z)`:
//!   [`nominal_r_body_cam`]. The vehicle profiles (FLU body) carry a forward-looking camera
//!   instead, tilted up on the FPV racer ([`nominal_r_body_cam_for`]). The true mount is the
//!   nominal rotation times a small per-session perturbation (IMU chip vs. camera module
//!   tolerance), which Procrustes must recover.
//! - With this mount a phone held upright in portrait has label tilt 0°, landscape or flat
//!   90°, upside-down portrait 180°.
//!
//! # Calibration against the paper ([`SessionConfig::paper_mixed`])
//! Over 24 sessions of 150 s at 30 fps (seeds 0-23, `tests/tests/paper_prior_distribution.rs`)
//! the per-frame errors of `sequence_prior` with the default Mahony settings are
//!
//! | | mean | median | P90 | P95 | tilt 0-60° | 60-120° | 120-180° |
//! |---|---|---|---|---|---|---|---|
//! | paper (Tables 1, 2) | 22.02 | 13.89 | 52.47 | 69.33 | 31.5 % | 57.5 % | 11.1 % |
//! | `paper_mixed` | 22.14 | 14.05 | 54.78 | 68.80 | 31.8 % | 54.3 % | 13.8 % |
//!
//! and with one mechanism switched off ([`SessionConfig::without`]):
//!
//! | off | mean | median | P90 | P95 |
//! |---|---|---|---|---|
//! | clock offset | 6.29 | 4.84 | 13.53 | 16.29 |
//! | vigorous handling | 7.75 | 3.63 | 19.21 | 27.98 |
//! | vehicle rides | 21.31 | 12.57 | 54.44 | 68.68 |
//! | jitter, temperature drift, mount perturbation or VIO noise | ±0.01 of the full model | | | |
//! | everything | 0.83 | 0.70 | 1.44 | 1.86 |
//!
//! So the errors come from the *combination* of a frame ↔ IMU time offset with fast, continuous
//! rotations (error ≈ rotation rate × offset), plus the sustained centripetal acceleration of
//! rotating at arm's length; vehicles add about 1° (1.5° to the median). With the other
//! mechanisms at realistic values the filter is good to ~1°, as it is on the real calm trials
//! of the README. **Caveat**: the clock offset that reproduces the paper's tail (0.15-0.65 s)
//! is an order of magnitude above the tens of ms a phone's sensor clocks differ by; it stands
//! for a frame ↔ IMU *association* error of a logging pipeline (IMU samples stamped on
//! delivery in batches, a stream start latency, poses matched to the wrong IMU time). With a
//! 10-60 ms offset the same sessions give 6.56° mean (median 5.16°, P90 13.9°, P95 16.8°):
//! no physically typical combination found here reaches the paper's 22° with the default
//! filter; see [`SessionConfig::paper_mixed`].
//!
//! Determinism: everything derives from [`SessionConfig::seed`]; same config → identical output.
use gravcal_nostd::nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use gravcal_nostd::sim::{
    ImuSimulator, LinearMotion, Profile, ProfileTrajectory, STANDARD_GRAVITY_M_S2, SensorModel,
    SimConfig, SimRng, Trajectory, TrajectoryState,
};

use crate::imu_csv::{ImuRow, ImuTable};
use crate::recording::{Format, Frame, Recording};

/// PRNG streams of the session layer (the simulator uses streams 1 and 2 of the same seed).
const STREAM_SESSION: u64 = 101;
const STREAM_VEHICLE: u64 = 102;
const STREAM_LOGGING: u64 = 103;
const STREAM_VIO: u64 = 104;
const STREAM_HAND: u64 = 105;
const STREAM_GRIP: u64 = 106;
const LANDSCAPE: f64 = 0.45;

/// Rides in a vehicle (bus, car, tram) while the person keeps handling the phone.
///
/// The session is cut into blocks of `block_s`; each block is a ride with probability
/// `ride_probability`. A ride repeats: pull away at `accel_m_s2` up to a cruise speed, cruise
/// (a turn of `turn_angle_rad` at `turn_rate_rad_s` with probability `turn_probability`), brake
/// at `brake_m_s2` to a stop, stand still 1-4 s. The longitudinal acceleration follows its target
/// through a first-order lag of `jerk_time_constant_s` (drivers do not step the pedal). The
/// vehicle's heading turns the whole phone motion about world Z; its acceleration
/// (longitudinal plus centripetal `v·ψ̇`) adds to the hand's; road vibration adds
/// `vibration_m_s2 · v / 10 m/s` per axis at 8-20 Hz.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VehicleConfig {
    /// Chance that a block is a ride, 0-1.
    pub ride_probability: f64,
    /// Block length range, s.
    pub block_s: (f64, f64),
    /// Cruise speed range, m/s (city traffic: 8-15 m/s = 30-55 km/h).
    pub speed_m_s: (f64, f64),
    /// Pull-away acceleration range, m/s² (buses and city cars: 1-2.5 m/s²).
    pub accel_m_s2: (f64, f64),
    /// Braking deceleration range (positive), m/s² (normal braking: 1.5-3.5 m/s²).
    pub brake_m_s2: (f64, f64),
    /// Cruise duration range, s.
    pub cruise_s: (f64, f64),
    /// Chance of a turn during a cruise, 0-1.
    pub turn_probability: f64,
    /// Heading change of a turn, rad.
    pub turn_angle_rad: (f64, f64),
    /// Peak yaw rate of a turn, rad/s (a 90° corner taken in 5-10 s: 0.15-0.35 rad/s).
    pub turn_rate_rad_s: (f64, f64),
    /// Time constant of the longitudinal acceleration lag, s.
    pub jerk_time_constant_s: f64,
    /// Road vibration amplitude at 10 m/s, m/s² per axis.
    pub vibration_m_s2: f64,
}

impl Default for VehicleConfig {
    /// City bus / car rides: see the field docs for the ranges.
    fn default() -> Self {
        Self {
            ride_probability: 0.35,
            block_s: (30.0, 60.0),
            speed_m_s: (8.0, 15.0),
            accel_m_s2: (1.0, 2.5),
            brake_m_s2: (1.5, 3.5),
            cruise_s: (3.0, 10.0),
            turn_probability: 0.6,
            turn_angle_rad: (0.8, 1.7),
            turn_rate_rad_s: (0.15, 0.35),
            jerk_time_constant_s: 0.5,
            vibration_m_s2: 0.4,
        }
    }
}

/// Episodes of vigorous handling: the person swings and shakes the phone while sweeping it
/// through orientations, so the hand's own translation dominates the accelerometer.
///
/// The session is cut into blocks of `block_s`; each block is vigorous with probability
/// `probability`. During one, the world-frame hand acceleration is a sum of three sinusoids per
/// axis at `frequency_hz`, scaled to an RMS of `rms_m_s2` per axis (drawn per episode), faded in
/// and out over 0.5 s. The real trial BROAD 15 ("fast translation", in `shared/data/imu`) has
/// 5-9 m/s² RMS per axis, |a| − g above 15 m/s² 10 % of the time and |ω| of 2.1 rad/s median,
/// 4.1 rad/s P90, and gives this very filter a 20° mean error (README, "Results on real
/// trials"). The synthetic episodes below have that acceleration level but give the filter only
/// 7.6° mean when a session is vigorous all the time (no clock offset, no vehicle): whatever
/// else makes BROAD 15 that hard is not modelled here.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VigorousConfig {
    /// Chance that a block is vigorous, 0-1.
    pub probability: f64,
    /// Block length range, s.
    pub block_s: (f64, f64),
    /// RMS hand acceleration per axis, m/s² (range, drawn per episode).
    pub rms_m_s2: (f64, f64),
    /// Frequency range of the sinusoids, Hz (arm swings: 0.6-2.5 Hz; at 1 Hz and 6 m/s² the
    /// hand moves ±15 cm).
    pub frequency_hz: (f64, f64),
    /// Shoulder → phone distance, m (an adult arm: 0.5-0.7 m). During an episode the phone is
    /// also panned left and right at arm's length about a vertical axis through the shoulder,
    /// so the accelerometer feels the centripetal `θ̇² r` (always toward the shoulder) and the
    /// tangential `θ̈ r`; the profile's own lever arm is only a wrist's 8 cm.
    pub arm_length_m: f64,
    /// Amplitude range of the pan, rad (±30-70°).
    pub sweep_amplitude_rad: (f64, f64),
    /// Frequency range of the pan, Hz.
    pub sweep_frequency_hz: (f64, f64),
    /// Amplitude range of the rocking, rad: each episode also rocks the phone continuously
    /// about one body axis, either X (tilting up and down at arm's length, pivot at the
    /// shoulder: centripetal toward the user) or Z (portrait ↔ landscape roll in the hand).
    pub rock_amplitude_rad: (f64, f64),
    /// Frequency range of the rocking, Hz.
    pub rock_frequency_hz: (f64, f64),
    /// Chance that a roll (body Z) rocking episode is centred on landscape (±90°) rather than
    /// on the hold it started from, 0-1.
    pub landscape_probability: f64,
}

impl Default for VigorousConfig {
    /// The calibrated episode model: see the field docs for the ranges.
    fn default() -> Self {
        Self {
            probability: 0.55,
            block_s: (10.0, 30.0),
            rms_m_s2: (5.0, 9.0),
            frequency_hz: (0.6, 2.5),
            arm_length_m: 0.6,
            sweep_amplitude_rad: (0.5, 1.2),
            sweep_frequency_hz: (0.2, 0.5),
            rock_amplitude_rad: (0.6, 1.2),
            rock_frequency_hz: (0.4, 0.8),
            landscape_probability: 0.0,
        }
    }
}

/// A gyro zero-rate offset that follows the phone's temperature: the SoC and camera warm the
/// phone while recording, `ΔT(t) = rise_k · (1 − exp(−t / time_constant_s))`, and the offset
/// moves by `coefficient` per kelvin on each axis (drawn in `±coefficient_rad_s_k`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GyroTempDrift {
    /// Temperature rise at steady state, K (phones recording video with ARKit: 10-20 K).
    pub rise_k: f64,
    /// Warm-up time constant, s (a phone reaches its recording temperature in minutes).
    pub time_constant_s: f64,
    /// Largest offset temperature coefficient per axis, rad/s/K (BMI160-class datasheets:
    /// ±0.05 °/s/K = 8.7e-4 rad/s/K).
    pub coefficient_rad_s_k: f64,
}

impl Default for GyroTempDrift {
    fn default() -> Self {
        Self {
            rise_k: 15.0,
            time_constant_s: 300.0,
            coefficient_rad_s_k: 8.7e-4,
        }
    }
}

/// Everything [`simulate_session`] needs. Every field has a unit; see
/// [`SessionConfig::paper_mixed`] for the calibrated values and why they are plausible.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SessionConfig {
    /// Seed of every random process of the session.
    pub seed: u64,
    /// Length of the session, s.
    pub duration_s: f64,
    /// IMU sample rate, Hz (Core Motion as Stray Scanner records it: 100 Hz).
    pub imu_rate_hz: f64,
    /// Camera frame rate, Hz (default 30).
    pub fps: f64,
    /// The phone's motion.
    pub profile: Profile,
    /// The IMU error model.
    pub sensor: SensorModel,
    /// Angle range of the random per-session IMU → camera mount perturbation, degrees (about a
    /// uniformly random axis).
    pub mount_perturbation_deg: (f64, f64),
    /// Magnitude range of the IMU → camera clock offset, s (sign random per session). A frame
    /// stamped `t` was exposed at `t`, the IMU sample stamped `t` was taken at `t − offset`.
    pub clock_offset_s: (f64, f64),
    /// Standard deviation of the IMU timestamp jitter, s (delivery-time stamping), clamped to
    /// ±40 % of the sample period so that stamps stay increasing.
    pub timestamp_jitter_s: f64,
    /// Temperature drift of the gyro offset; `None`: none.
    pub gyro_temp_drift: Option<GyroTempDrift>,
    /// Vehicle rides; `None`: on foot only.
    pub vehicle: Option<VehicleConfig>,
    /// Episodes of vigorous handling (large hand translations); `None`: none.
    pub vigorous: Option<VigorousConfig>,
    /// Chance that a 10-40 s block of the session is held in landscape (the phone rolled by
    /// ±90° about its screen normal, with 1 s transitions), 0-1. People film in landscape;
    /// this shapes the tilt distribution (Table 2) and is not an error mechanism.
    pub landscape_block_probability: f64,
    /// VIO orientation noise: white, degrees (1σ per axis per frame).
    pub vio_noise_deg: f64,
}

/// One mechanism of the session model, for ablations ([`SessionConfig::without`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mechanism {
    /// The IMU → camera clock offset.
    ClockOffset,
    /// Timestamp jitter.
    TimestampJitter,
    /// Temperature drift of the gyro bias.
    GyroTempDrift,
    /// Vehicle rides (sustained linear and centripetal accelerations, road vibration).
    Vehicle,
    /// Episodes of vigorous handling.
    VigorousHandling,
    /// The mount perturbation.
    MountPerturbation,
    /// VIO orientation noise.
    VioNoise,
}

impl Mechanism {
    /// Every mechanism, in the order of the ablation table.
    pub const ALL: [Mechanism; 7] = [
        Mechanism::ClockOffset,
        Mechanism::TimestampJitter,
        Mechanism::GyroTempDrift,
        Mechanism::Vehicle,
        Mechanism::VigorousHandling,
        Mechanism::MountPerturbation,
        Mechanism::VioNoise,
    ];

    /// A short name.
    pub fn name(self) -> &'static str {
        match self {
            Mechanism::ClockOffset => "clock offset",
            Mechanism::TimestampJitter => "timestamp jitter",
            Mechanism::GyroTempDrift => "gyro temperature drift",
            Mechanism::Vehicle => "vehicle rides",
            Mechanism::VigorousHandling => "vigorous handling",
            Mechanism::MountPerturbation => "mount perturbation",
            Mechanism::VioNoise => "VIO noise",
        }
    }
}

impl SessionConfig {
    /// A clean session: `profile` through the phone IMU preset, 100 Hz IMU, 30 fps, no clock
    /// offset, jitter, drift, rides, mount perturbation or VIO noise.
    pub fn new(seed: u64, duration_s: f64, profile: Profile) -> Self {
        Self {
            seed,
            duration_s,
            imu_rate_hz: 100.0,
            fps: 30.0,
            profile,
            sensor: SensorModel::phone(),
            mount_perturbation_deg: (0.0, 0.0),
            clock_offset_s: (0.0, 0.0),
            timestamp_jitter_s: 0.0,
            gyro_temp_drift: None,
            vehicle: None,
            vigorous: None,
            landscape_block_probability: 0.0,
            vio_noise_deg: 0.0,
        }
    }

    /// The session preset calibrated against the paper's IMU prior (Table 1) and tilt
    /// distribution (Table 2): 150 s of [`Profile::Mixed`] on [`SensorModel::phone`], 100 Hz
    /// IMU, 30 fps, with
    ///
    /// - mount perturbation 1-3° about a random axis: IMU chip vs. camera module placement;
    /// - clock offset 0.15-0.65 s, random sign: *not* a sensor-clock difference (those are
    ///   tens of ms) but the frame ↔ IMU association error of a logging pipeline that stamps
    ///   IMU samples on delivery (Core Motion batches them, and the app's queue is busy
    ///   encoding video) or starts the two streams with a latency; it is the one parameter
    ///   pushed past typical values to reach the paper's tail (module docs);
    /// - timestamp jitter 1 ms (1σ): delivery-time stamping of 100 Hz samples;
    /// - gyro temperature drift: [`GyroTempDrift::default`] (15 K warm-up, 300 s, ≤ 0.05 °/s/K);
    /// - vehicle rides: [`VehicleConfig::default`] (the paper's "streets" sessions: ≈ 30 % of
    ///   the time on a bus or in a car);
    /// - vigorous handling: [`VigorousConfig::default`] (≈ 55 % of the time the phone is
    ///   deliberately swung through orientations, as the paper's collection protocol asks; hand
    ///   accelerations of 5-9 m/s² RMS per axis as in the real BROAD 15 trial);
    /// - landscape holds: 45 % of 10-40 s blocks (filming in landscape), for Table 2's bins;
    /// - VIO noise 0.3° (1σ per axis): ARKit's gravity is IMU-aided and good to a fraction of a
    ///   degree.
    pub fn paper_mixed(seed: u64) -> Self {
        Self {
            mount_perturbation_deg: (1.0, 3.0),
            clock_offset_s: (0.15, 0.65),
            timestamp_jitter_s: 0.001,
            gyro_temp_drift: Some(GyroTempDrift::default()),
            vehicle: Some(VehicleConfig::default()),
            vigorous: Some(VigorousConfig::default()),
            landscape_block_probability: LANDSCAPE,
            vio_noise_deg: 0.3,
            ..Self::new(seed, 150.0, Profile::Mixed)
        }
    }

    /// This configuration with `mechanism` switched off.
    pub fn without(mut self, mechanism: Mechanism) -> Self {
        match mechanism {
            Mechanism::ClockOffset => self.clock_offset_s = (0.0, 0.0),
            Mechanism::TimestampJitter => self.timestamp_jitter_s = 0.0,
            Mechanism::GyroTempDrift => self.gyro_temp_drift = None,
            Mechanism::Vehicle => self.vehicle = None,
            Mechanism::VigorousHandling => self.vigorous = None,
            Mechanism::MountPerturbation => self.mount_perturbation_deg = (0.0, 0.0),
            Mechanism::VioNoise => self.vio_noise_deg = 0.0,
        }
        self
    }
}

/// One camera frame of a simulated session.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SimFrame {
    /// Frame number (0-based).
    pub index: u64,
    /// Time, s, on the camera clock.
    pub t_s: f64,
    /// The VIO orientation, CV camera → Z-up world (truth plus VIO noise): what the recording
    /// stores and the labels come from.
    pub r_world_cam_vio: UnitQuaternion<f64>,
    /// The true orientation, CV camera → Z-up world.
    pub r_world_cam_true: UnitQuaternion<f64>,
}

/// A simulated session.
#[derive(Clone, Debug)]
pub struct SimulatedSession {
    /// The configuration it came from.
    pub config: SessionConfig,
    /// The IMU stream as the phone logs it (timestamps on the IMU clock with offset and
    /// jitter, gyro with temperature drift).
    pub imu: ImuTable,
    /// Camera frames at `fps`.
    pub frames: Vec<SimFrame>,
    /// True mount: CV camera frame → IMU body (`v_body = R v_cam`).
    pub r_body_cam: UnitQuaternion<f64>,
    /// The clock offset this session drew, s.
    pub clock_offset_s: f64,
    /// Fraction of IMU samples taken during a vehicle ride.
    pub ride_fraction: f64,
    /// Fraction of IMU samples taken during vigorous handling.
    pub vigorous_fraction: f64,
}

impl SimulatedSession {
    /// The session as a [`Recording`] (Stray format, VIO poses, no images).
    pub fn to_recording(&self) -> Recording {
        Recording {
            name: format!("sim-session-{}", self.config.seed),
            root: std::path::PathBuf::new(),
            format: Format::Stray,
            frames: self
                .frames
                .iter()
                .map(|f| Frame {
                    index: f.index,
                    t_s: f.t_s,
                    r_world_cam: f.r_world_cam_vio,
                    image: None,
                })
                .collect(),
            imu: self.imu.clone(),
            camera_file: None,
            imu_to_cam: None,
        }
    }

    /// True `R_imu→cam` into the output camera frame (X right, Y forward, Z up), the rotation
    /// `sequence_prior` fits.
    pub fn true_r_imu_to_cam(&self) -> Rotation3<f64> {
        let p = Matrix3::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, -1.0, 0.0);
        Rotation3::from_matrix_unchecked(
            p * self.r_body_cam.inverse().to_rotation_matrix().into_inner(),
        )
    }
}

/// The rear camera's nominal mount: CV camera axes = phone `(x, −y, −z)`.
pub fn nominal_r_body_cam() -> UnitQuaternion<f64> {
    let m = Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0));
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m))
}

/// How far an FPV racer's camera is tilted up from the frame's forward axis, degrees (racing
/// set-ups use 20-40° so that the view is level in fast forward flight).
pub const FPV_CAMERA_UPTILT_DEG: f64 = 25.0;

/// The nominal camera mount of `profile`'s body: the phone's rear camera for the phone
/// profiles ([`nominal_r_body_cam`]); for the vehicles (FLU body: X forward, Y left, Z up) a
/// forward-looking camera, as on a EuRoC-style MAV (CV axes: X right = −Y, Y down = −Z,
/// Z forward = +X of the body), tilted up by [`FPV_CAMERA_UPTILT_DEG`] on the FPV racer.
pub fn nominal_r_body_cam_for(profile: Profile) -> UnitQuaternion<f64> {
    let uptilt = match profile {
        Profile::MavHover | Profile::MavCruise => 0.0,
        Profile::Fpv => FPV_CAMERA_UPTILT_DEG.to_radians(),
        _ => return nominal_r_body_cam(),
    };
    let (s, c) = uptilt.sin_cos();
    // Columns: the camera's X, Y, Z axes in the body frame.
    let m = Matrix3::new(0.0, s, c, -1.0, 0.0, 0.0, 0.0, -c, s);
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m))
}

fn rot_z(a: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), a)
}

/// Precomputed vehicle state on the IMU grid.
struct VehicleTrack {
    /// Heading ψ, rad.
    psi: Vec<f64>,
    /// Yaw rate, rad/s.
    psi_dot: Vec<f64>,
    /// World linear acceleration of the vehicle, m/s² (incl. road vibration).
    accel: Vec<Vector3<f64>>,
    /// Whether the sample is in a ride.
    riding: Vec<bool>,
}

#[derive(Clone, Copy)]
enum Phase {
    Off,
    Accel { v_target: f64, a: f64 },
    Cruise { until: f64 },
    Brake { a: f64 },
    Stop { until: f64 },
}

impl VehicleTrack {
    fn new(c: &VehicleConfig, n: usize, dt: f64, seed: u64) -> Self {
        let mut rng = SimRng::new(seed, STREAM_VEHICLE);
        let mut t_block_end = 0.0;
        let mut in_ride = false;
        let mut phase = Phase::Off;
        let (mut v, mut a, mut psi) = (0.0_f64, 0.0_f64, rng.range(0.0, std::f64::consts::TAU));
        // Active turn: (start, duration, total angle).
        let mut turn: Option<(f64, f64, f64)> = None;
        let k_lag = 1.0 - (-dt / c.jerk_time_constant_s.max(1e-3)).exp();
        let mut vib = [[0.0; 3]; 3];
        let mut vib_w = [[0.0; 3]; 3];
        for axis in 0..3 {
            for i in 0..3 {
                vib[axis][i] = rng.range(0.0, std::f64::consts::TAU);
                vib_w[axis][i] = std::f64::consts::TAU * rng.range(8.0, 20.0);
            }
        }
        let mut out = Self {
            psi: Vec::with_capacity(n),
            psi_dot: Vec::with_capacity(n),
            accel: Vec::with_capacity(n),
            riding: Vec::with_capacity(n),
        };
        for k in 0..n {
            let t = k as f64 * dt;
            if t >= t_block_end && matches!(phase, Phase::Off | Phase::Stop { .. }) {
                t_block_end = t + rng.range(c.block_s.0, c.block_s.1);
                in_ride = rng.uniform() < c.ride_probability;
                phase = if in_ride {
                    Phase::Stop { until: t + 1.0 }
                } else {
                    Phase::Off
                };
            }
            // Longitudinal target and phase changes.
            let target = match phase {
                Phase::Off => 0.0,
                Phase::Accel { v_target, a: acc } => {
                    if v >= v_target {
                        phase = Phase::Cruise {
                            until: t + rng.range(c.cruise_s.0, c.cruise_s.1),
                        };
                        if turn.is_none() && rng.uniform() < c.turn_probability {
                            let angle =
                                rng.sign() * rng.range(c.turn_angle_rad.0, c.turn_angle_rad.1);
                            let rate = rng.range(c.turn_rate_rad_s.0, c.turn_rate_rad_s.1);
                            // Raised-cosine yaw rate: peak `rate`, area `angle`.
                            turn = Some((t, 2.0 * angle.abs() / rate, angle));
                        }
                        0.0
                    } else {
                        acc
                    }
                }
                Phase::Cruise { until } => {
                    let turning = turn.is_some_and(|(t0, d, _)| t < t0 + d);
                    if t >= until && !turning {
                        phase = Phase::Brake {
                            a: rng.range(c.brake_m_s2.0, c.brake_m_s2.1),
                        };
                    }
                    0.0
                }
                Phase::Brake { a: dec } => {
                    if v <= 0.3 {
                        v = v.min(0.3);
                        phase = Phase::Stop {
                            until: t + rng.range(1.0, 4.0),
                        };
                        0.0
                    } else {
                        -dec
                    }
                }
                Phase::Stop { until } => {
                    if t >= until && in_ride && t + 12.0 < t_block_end {
                        phase = Phase::Accel {
                            v_target: rng.range(c.speed_m_s.0, c.speed_m_s.1),
                            a: rng.range(c.accel_m_s2.0, c.accel_m_s2.1),
                        };
                    }
                    0.0
                }
            };
            a += (target - a) * k_lag;
            if v <= 0.0 && a < 0.0 {
                // A stopped vehicle does not reverse.
                a = 0.0;
            }
            let mut psi_dot = 0.0;
            if let Some((t0, d, angle)) = turn {
                if t >= t0 + d {
                    turn = None;
                } else if t >= t0 {
                    let s = (t - t0) / d;
                    psi_dot = angle / d * (1.0 - (std::f64::consts::TAU * s).cos());
                }
            }
            let (sp, cp) = psi.sin_cos();
            let fwd = Vector3::new(cp, sp, 0.0);
            let left = Vector3::new(-sp, cp, 0.0);
            let mut acc = fwd * a + left * (v * psi_dot);
            if c.vibration_m_s2 > 0.0 && v > 0.0 {
                let amp = c.vibration_m_s2 * (v / 10.0);
                for axis in 0..3 {
                    for i in 0..3 {
                        acc[axis] += amp / 3.0 * (vib_w[axis][i] * t + vib[axis][i]).sin();
                    }
                }
            }
            out.psi.push(psi);
            out.psi_dot.push(psi_dot);
            out.accel.push(acc);
            out.riding.push(in_ride);
            v = (v + a * dt).max(0.0);
            psi += psi_dot * dt;
        }
        out
    }
}

/// Precomputed vigorous-handling motion on the IMU grid.
struct HandTrack {
    /// Hand translation acceleration, world, m/s².
    accel: Vec<Vector3<f64>>,
    /// Sweep yaw angle about the shoulder, rad, and its first two derivatives.
    theta: Vec<[f64; 3]>,
    /// Body-frame rocking angle, rad, and its first two derivatives.
    rock: Vec<[f64; 3]>,
    /// Rocking axis (body frame) per sample.
    rock_axis: Vec<Vector3<f64>>,
    /// Shoulder → IMU, body frame, m (the pivot of the rocking about body X).
    lever_body_m: Vector3<f64>,
    /// Episode envelope, 0-1 (only for statistics).
    env: Vec<f64>,
    /// Shoulder → phone, horizontal, world frame before any yaw, m.
    arm_m: Vector3<f64>,
}

impl HandTrack {
    fn new(c: &VigorousConfig, n: usize, dt: f64, seed: u64) -> Self {
        let tau = std::f64::consts::TAU;
        let mut rng = SimRng::new(seed, STREAM_HAND);
        let heading = rng.range(0.0, tau);
        let mut out = Self {
            accel: Vec::with_capacity(n),
            theta: Vec::with_capacity(n),
            rock: Vec::with_capacity(n),
            rock_axis: Vec::with_capacity(n),
            lever_body_m: Vector3::new(0.0, 0.0, -c.arm_length_m),
            env: Vec::with_capacity(n),
            arm_m: Vector3::new(heading.cos(), heading.sin(), 0.0) * c.arm_length_m,
        };
        let mut theta = Vec::with_capacity(n);
        let mut rock = Vec::with_capacity(n);
        let mut k = 0;
        while k < n {
            let len = ((rng.range(c.block_s.0, c.block_s.1) / dt) as usize).max(1);
            let end = (k + len).min(n);
            if rng.uniform() < c.probability {
                let rms = rng.range(c.rms_m_s2.0, c.rms_m_s2.1);
                // Three sinusoids of equal amplitude a per axis have RMS a·√(3/2).
                let amp = rms / 1.5_f64.sqrt();
                let mut w = [[0.0; 3]; 3];
                let mut ph = [[0.0; 3]; 3];
                for axis in 0..3 {
                    for i in 0..3 {
                        w[axis][i] = tau * rng.range(c.frequency_hz.0, c.frequency_hz.1);
                        ph[axis][i] = rng.range(0.0, tau);
                    }
                }
                let sweep_amp = rng.range(c.sweep_amplitude_rad.0, c.sweep_amplitude_rad.1);
                let sweep_w = tau * rng.range(c.sweep_frequency_hz.0, c.sweep_frequency_hz.1);
                let sweep_ph = rng.range(0.0, tau);
                let rock_amp = rng.range(c.rock_amplitude_rad.0, c.rock_amplitude_rad.1);
                let rock_w = tau * rng.range(c.rock_frequency_hz.0, c.rock_frequency_hz.1);
                let rock_ph = rng.range(0.0, tau);
                let (axis, center) = if rng.uniform() < 0.5 {
                    (Vector3::x(), 0.0)
                } else if rng.uniform() < c.landscape_probability {
                    (Vector3::z(), rng.sign() * std::f64::consts::FRAC_PI_2)
                } else {
                    (Vector3::z(), 0.0)
                };
                let (t0, t1) = (k as f64 * dt, end as f64 * dt);
                for j in k..end {
                    let t = j as f64 * dt;
                    let fade = ((t - t0).min(t1 - t) / 1.0).clamp(0.0, 1.0);
                    let env = 0.5 - 0.5 * (std::f64::consts::PI * fade).cos();
                    let mut a = Vector3::zeros();
                    for axis in 0..3 {
                        for i in 0..3 {
                            a[axis] += amp / 3.0 * (w[axis][i] * t + ph[axis][i]).sin();
                        }
                    }
                    out.accel.push(a * env);
                    out.env.push(env);
                    theta.push(env * sweep_amp * (sweep_w * t + sweep_ph).sin());
                    rock.push(env * (center + rock_amp * (rock_w * t + rock_ph).sin()));
                    out.rock_axis.push(axis);
                }
            } else {
                for _ in k..end {
                    out.accel.push(Vector3::zeros());
                    out.env.push(0.0);
                    theta.push(0.0);
                    rock.push(0.0);
                    out.rock_axis.push(Vector3::x());
                }
            }
            k = end;
        }
        out.theta = with_derivatives(&theta, dt);
        out.rock = with_derivatives(&rock, dt);
        out
    }
}

/// Magnitude of the roll about the screen normal (body Z) on the IMU grid: blocks of 10-40 s,
/// each in landscape (90°) with probability `p`, raised-cosine transitions of 1 s. The sign is
/// chosen when the roll leaves 0 (see [`SessionTrajectory`]).
fn grip_roll(p: f64, n: usize, dt: f64, seed: u64) -> Vec<[f64; 3]> {
    let mut rng = SimRng::new(seed, STREAM_GRIP);
    let mut x = Vec::with_capacity(n);
    let mut prev = 0.0;
    while x.len() < n {
        let len = ((rng.range(10.0, 40.0) / dt) as usize).max(1);
        let target = if rng.uniform() < p {
            std::f64::consts::FRAC_PI_2
        } else {
            0.0
        };
        let ramp = (1.0 / dt) as usize;
        for j in 0..len {
            if x.len() == n {
                break;
            }
            let s = (j as f64 / ramp.max(1) as f64).min(1.0);
            let e = 0.5 - 0.5 * (std::f64::consts::PI * s).cos();
            x.push(prev + (target - prev) * e);
        }
        prev = target;
    }
    with_derivatives(&x, dt)
}

/// `[x, ẋ, ẍ]` by central differences, so angle, rate and acceleration agree.
fn with_derivatives(x: &[f64], dt: f64) -> Vec<[f64; 3]> {
    let n = x.len();
    (0..n)
        .map(|j| {
            let p = x[j.saturating_sub(1)];
            let q = x[(j + 1).min(n - 1)];
            let d2 = if j == 0 || j + 1 == n {
                0.0
            } else {
                (q - 2.0 * x[j] + p) / (dt * dt)
            };
            [x[j], (q - p) / (2.0 * dt), d2]
        })
        .collect()
}

/// The profile's motion, turned about world Z by the vehicle's heading and the shoulder sweep,
/// with the vehicle's, the hand's and the sweep's accelerations added.
struct SessionTrajectory {
    base: ProfileTrajectory,
    vehicle: Option<VehicleTrack>,
    hand: Option<HandTrack>,
    /// Landscape roll magnitude `[ρ, ρ̇, ρ̈]` per sample (empty: none).
    roll: Vec<[f64; 3]>,
    /// Sign of the current landscape roll: picked, when the roll leaves 0, so that the phone
    /// ends with its top edge up rather than down (nobody films upside down on purpose).
    roll_sign: f64,
    rate_hz: f64,
}

impl Trajectory for SessionTrajectory {
    fn state_at(&mut self, t_s: f64) -> TrajectoryState {
        let st = self.base.state_at(t_s);
        let k = (t_s * self.rate_hz).round().max(0.0) as usize;
        let a_base = match st.linear {
            LinearMotion::WorldAccel(a) => a,
            // Human profiles state world accelerations; convert anything else.
            LinearMotion::SpecificForceBody(f) => {
                st.q_body_to_world.transform_vector(&f)
                    - Vector3::new(0.0, 0.0, STANDARD_GRAVITY_M_S2)
            }
        };
        let (psi, psi_dot, a_vehicle) =
            self.vehicle
                .as_ref()
                .map_or((0.0, 0.0, Vector3::zeros()), |v| {
                    let k = k.min(v.psi.len() - 1);
                    (v.psi[k], v.psi_dot[k], v.accel[k])
                });
        let (th, a_hand, a_sweep) =
            self.hand
                .as_ref()
                .map_or(([0.0; 3], Vector3::zeros(), Vector3::zeros()), |h| {
                    let k = k.min(h.theta.len() - 1);
                    let th = h.theta[k];
                    // The phone on a circle about the shoulder: tangential θ̈ (e_z × r) and
                    // centripetal −θ̇² r.
                    let r = rot_z(psi + th[0]).transform_vector(&h.arm_m);
                    let a = Vector3::z().cross(&r) * th[2] - r * (th[1] * th[1]);
                    (th, h.accel[k], a)
                });
        let yaw = rot_z(psi + th[0]);
        let yaw_rate = psi_dot + th[1];
        let w_outer = st.omega_body_rad_s
            + st.q_body_to_world
                .inverse_transform_vector(&Vector3::new(0.0, 0.0, yaw_rate));
        let (q_outer, w_outer) = match self.roll.get(k.min(self.roll.len().saturating_sub(1))) {
            Some(&[rho, rho_d, _]) => {
                if rho == 0.0 {
                    // ρ = ±90° makes cos(tilt) = ±g_body.x: pick the sign that keeps it ≥ 0.
                    let g = st.q_body_to_world.inverse_transform_vector(&-Vector3::z());
                    self.roll_sign = if g.x >= 0.0 { 1.0 } else { -1.0 };
                }
                let (rho, rho_d) = (rho * self.roll_sign, rho_d * self.roll_sign);
                let q_roll = rot_z(rho);
                (
                    yaw * st.q_body_to_world * q_roll,
                    q_roll.inverse_transform_vector(&w_outer) + Vector3::new(0.0, 0.0, rho_d),
                )
            }
            None => (yaw * st.q_body_to_world, w_outer),
        };
        // Rocking in the body frame: q = q_outer ⊗ exp(φ u), pivot at the shoulder.
        let (q, w, a_rock) = match &self.hand {
            Some(h) => {
                let k = k.min(h.rock.len() - 1);
                let [phi, phi_d, phi_dd] = h.rock[k];
                let u = h.rock_axis[k];
                let q_rock = UnitQuaternion::from_scaled_axis(u * phi);
                let q = q_outer * q_rock;
                let w_r = u * phi_d;
                let r = h.lever_body_m;
                let lever = (u * phi_dd).cross(&r) + w_r.cross(&w_r.cross(&r));
                (
                    q,
                    q_rock.inverse_transform_vector(&w_outer) + w_r,
                    q.transform_vector(&lever),
                )
            }
            None => (q_outer, w_outer, Vector3::zeros()),
        };
        TrajectoryState {
            q_body_to_world: q,
            omega_body_rad_s: w,
            linear: LinearMotion::WorldAccel(
                yaw.transform_vector(&a_base) + a_vehicle + a_hand + a_sweep + a_rock,
            ),
        }
    }
}

/// Simulates one session (see the module docs).
///
/// # Panics
/// If the configuration is invalid: non-positive rates or duration, or an invalid sensor model.
pub fn simulate_session(config: &SessionConfig) -> SimulatedSession {
    assert!(
        config.imu_rate_hz > 0.0 && config.fps > 0.0 && config.duration_s > 0.0,
        "rates and duration must be positive"
    );
    let rate = config.imu_rate_hz;
    let dt = 1.0 / rate;
    let n = (config.duration_s * rate).ceil() as usize + 1;
    let mut rng = SimRng::new(config.seed, STREAM_SESSION);

    // Mount.
    let (lo, hi) = config.mount_perturbation_deg;
    let angle = rng.range(lo, hi.max(lo)).to_radians();
    let axis = rng.unit_vector();
    let perturb = UnitQuaternion::from_scaled_axis(axis * angle);
    let r_body_cam = perturb * nominal_r_body_cam_for(config.profile);

    // Clock offset.
    let (lo, hi) = config.clock_offset_s;
    let clock_offset_s = rng.sign() * rng.range(lo, hi.max(lo));

    let sim_config = SimConfig::new(config.profile, config.sensor)
        .with_rate_hz(rate)
        .with_seed(config.seed);
    let base = ProfileTrajectory::new(&sim_config).expect("valid session config");
    let vehicle = config
        .vehicle
        .map(|c| VehicleTrack::new(&c, n, dt, config.seed));
    let ride_fraction = vehicle.as_ref().map_or(0.0, |v| {
        v.riding.iter().filter(|r| **r).count() as f64 / n as f64
    });
    let hand = config
        .vigorous
        .map(|c| HandTrack::new(&c, n, dt, config.seed));
    let vigorous_fraction = hand.as_ref().map_or(0.0, |h| {
        h.env.iter().filter(|e| **e > 0.0).count() as f64 / n as f64
    });
    let traj = SessionTrajectory {
        base,
        vehicle,
        hand,
        roll: if config.landscape_block_probability > 0.0 {
            grip_roll(config.landscape_block_probability, n, dt, config.seed)
        } else {
            Vec::new()
        },
        roll_sign: 1.0,
        rate_hz: rate,
    };
    let mut sim = ImuSimulator::with_trajectory(traj, config.sensor, rate, config.seed)
        .expect("valid sensor model");

    // Temperature drift coefficients.
    let drift = config.gyro_temp_drift.map(|d| {
        let c = Vector3::new(
            rng.range(-1.0, 1.0),
            rng.range(-1.0, 1.0),
            rng.range(-1.0, 1.0),
        ) * d.coefficient_rad_s_k;
        (d, c)
    });

    let mut log_rng = SimRng::new(config.seed, STREAM_LOGGING);
    let jitter_max = 0.4 * dt;
    let mut rows = Vec::with_capacity(n);
    let mut q_true = Vec::with_capacity(n);
    for _ in 0..n {
        let s = sim.next_sample();
        let mut gyro = s.gyro_rad_s.cast::<f64>();
        if let Some((d, c)) = &drift {
            let dt_k = d.rise_k * (1.0 - (-s.t_s / d.time_constant_s.max(1e-3)).exp());
            gyro += c * dt_k;
        }
        let jitter = if config.timestamp_jitter_s > 0.0 {
            (log_rng.gaussian() * config.timestamp_jitter_s).clamp(-jitter_max, jitter_max)
        } else {
            0.0
        };
        rows.push(ImuRow {
            t_s: s.t_s + clock_offset_s + jitter,
            gyro_rad_s: [gyro.x as f32, gyro.y as f32, gyro.z as f32],
            accel_m_s2: s.accel_m_s2.into(),
        });
        q_true.push(s.q_body_to_world.cast::<f64>());
    }

    // Frames on the camera clock, true orientation interpolated between IMU samples.
    let mut vio_rng = SimRng::new(config.seed, STREAM_VIO);
    let n_frames = (config.duration_s * config.fps).floor() as u64;
    let mut frames = Vec::with_capacity(n_frames as usize);
    for index in 0..n_frames {
        let t = index as f64 / config.fps;
        let x = t * rate;
        let i = (x.floor() as usize).min(n - 2);
        let s = (x - i as f64).clamp(0.0, 1.0);
        let q_body = q_true[i].slerp(&q_true[i + 1], s);
        let r_true = q_body * r_body_cam;
        let noise = vio_rng.gaussian3() * config.vio_noise_deg.to_radians();
        let r_vio = r_true * UnitQuaternion::from_scaled_axis(noise);
        frames.push(SimFrame {
            index,
            t_s: t,
            r_world_cam_vio: r_vio,
            r_world_cam_true: r_true,
        });
    }
    SimulatedSession {
        config: *config,
        imu: ImuTable {
            rows,
            ..Default::default()
        },
        frames,
        r_body_cam,
        clock_offset_s,
        ride_fraction,
        vigorous_fraction,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::labels::gravity_label;

    #[test]
    fn upright_portrait_has_upright_label() {
        // Phone upright in portrait: body Y up = world Z; rear camera looks along −Z_body.
        let q = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::FRAC_PI_2);
        let g = gravity_label(&(q * nominal_r_body_cam()));
        assert!((g - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-12, "{g}");
    }

    #[test]
    fn vehicle_cameras_look_forward() {
        // A level vehicle (FLU body = world): the MAV's camera sees an upright, level world;
        // the FPV racer's camera, tilted up, sees gravity tilted by the same angle.
        let level = UnitQuaternion::identity();
        for p in [Profile::MavHover, Profile::MavCruise] {
            let g = gravity_label(&(level * nominal_r_body_cam_for(p)));
            assert!(
                (g - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-12,
                "{p:?}: {g}"
            );
        }
        let g = gravity_label(&(level * nominal_r_body_cam_for(Profile::Fpv)));
        let tilt = g.angle(&Vector3::new(0.0, 0.0, -1.0)).to_degrees();
        assert!((tilt - FPV_CAMERA_UPTILT_DEG).abs() < 1e-9, "{tilt}");
        // Tilted up, not down: gravity has a component against the camera's forward axis
        // (output Y). Every mount is a proper rotation.
        assert!(g.y < 0.0, "{g}");
        for p in [Profile::Fpv, Profile::MavCruise, Profile::Handheld] {
            let m = nominal_r_body_cam_for(p).to_rotation_matrix().into_inner();
            assert!((m.determinant() - 1.0).abs() < 1e-12);
        }
        assert_eq!(nominal_r_body_cam_for(Profile::Mixed), nominal_r_body_cam());
    }

    #[test]
    fn session_is_deterministic_and_consistent() {
        let c = SessionConfig {
            duration_s: 20.0,
            ..SessionConfig::paper_mixed(5)
        };
        let a = simulate_session(&c);
        let b = simulate_session(&c);
        assert_eq!(a.imu.rows, b.imu.rows);
        assert_eq!(a.frames, b.frames);
        assert_eq!(a.frames.len(), 600);
        assert!(a.imu.rows.windows(2).all(|w| w[1].t_s > w[0].t_s));
        let rec = a.to_recording();
        assert_eq!(rec.frames.len(), 600);
        assert!(rec.frames.iter().all(|f| f.image.is_none()));
    }
}
