//! A deterministic, seeded IMU stream simulator (feature `sim`).
//!
//! `no_std`, no allocation, no `unsafe`: it runs on the host and on a Cortex-M4F alike. The whole
//! simulator is a plain value of well under 2 KiB (see the `state_is_small` test); on the MCU its
//! `f64` arithmetic is software-emulated, which is slow but exact and identical to the host.
//!
//! # Frames and units
//! - **World frame**: Z up. Gravity is `−9.80665 e_z` m/s² ([`STANDARD_GRAVITY_M_S2`]).
//! - **Body frame**: the IMU's axes. Orientation is `q_body_to_world` (`v_world = R v_body`).
//! - Angular velocity is the body-frame rate in rad/s: `Ṙ = R [ω]×`.
//! - The accelerometer measures the body-frame **specific force** `f = Rᵀ(a_world + g e_z)`
//!   in m/s²: at rest it reads `+9.80665` on the body axis that points up.
//! - `g_body` is the unit gravity direction in the body frame, `−Rᵀ e_z`.
//!
//! # How a sample is made
//! 1. A [`Trajectory`] gives the true state at `t_k = k / rate_hz`: orientation, body angular
//!    velocity and either the world linear acceleration or (thrust-driven vehicles) the body
//!    specific force. The built-in [`Profile`]s ([`ProfileTrajectory`]) make the body rate at
//!    each sample and integrate the orientation exactly (4th-order Magnus step, which is exact to
//!    `O(dt⁵)` for the rate interpolated linearly between samples), so the true `g_body` label is
//!    consistent with the true gyro: integrating the true rates with any consistent scheme
//!    reproduces the true orientation.
//! 2. The [`SensorModel`] turns the true rate and specific force into measurements:
//!    `y = sat((I + diag(s) + M) x + b + n)`, with `b` a constant initial bias plus a random
//!    walk, `n` white noise (std = density·√rate_hz), `s` the scale-factor errors, `M` the axis
//!    misalignment (cross-axis) matrix, `sat` clipping each axis to the range. The accelerometer
//!    also sees the vibration and impact disturbances, which are not part of the rigid-body
//!    motion.
//!
//! # Determinism
//! One `seed` drives everything, through a small documented PRNG ([`SimRng`]: xoshiro256++
//! seeded by SplitMix64, bit-exact on every target). The motion and the sensor errors use two
//! independent streams, so changing the sensor model does not change the motion. Same seed →
//! identical stream, bit for bit.
//!
//! # Example
//! ```
//! use gravcal_nostd::sim::{ImuSimulator, Profile, SensorModel, SimConfig};
//! let config = SimConfig::new(Profile::Handheld, SensorModel::phone()).with_seed(7);
//! for s in ImuSimulator::new(config).take(100) {
//!     assert!(s.accel_m_s2.norm() > 0.0 && s.g_body.norm() > 0.99);
//! }
//! ```

use core::f64::consts::{FRAC_PI_2, PI, TAU};
use core::fmt;

use nalgebra::{Matrix3, Quaternion, Rotation3, Unit, UnitQuaternion, Vector3};

/// Standard gravity, m/s² (the magnitude of world gravity in the simulator).
pub const STANDARD_GRAVITY_M_S2: f64 = 9.80665;

const G: f64 = STANDARD_GRAVITY_M_S2;
const E_Z: Vector3<f64> = Vector3::new(0.0, 0.0, 1.0);
/// Highest accepted sample rate, Hz.
const MAX_RATE_HZ: f64 = 100_000.0;
/// Stream ids for [`SimRng::new`].
const STREAM_MOTION: u64 = 1;
const STREAM_SENSOR: u64 = 2;

// ---------------------------------------------------------------------------------------------
// PRNG
// ---------------------------------------------------------------------------------------------

/// The simulator's PRNG: xoshiro256++ (Blackman & Vigna, <https://prng.di.unimi.it/>), its
/// 256-bit state filled by SplitMix64 from `(seed, stream)`. Gaussian variates by Box–Muller
/// (`libm`), the second value of each pair cached. Integer arithmetic and `libm` only, so the
/// output is bit-identical on every target.
#[derive(Clone, Debug)]
pub struct SimRng {
    s: [u64; 4],
    spare: Option<f64>,
}

fn splitmix64(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

impl SimRng {
    /// A generator for `seed`; different `stream`s give independent sequences.
    pub fn new(seed: u64, stream: u64) -> Self {
        let mut sm = seed ^ stream.wrapping_mul(0xD1B5_4A32_D192_ED03);
        let mut s = [0u64; 4];
        for x in &mut s {
            *x = splitmix64(&mut sm);
        }
        Self { s, spare: None }
    }

    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        let s = &mut self.s;
        let result = s[0].wrapping_add(s[3]).rotate_left(23).wrapping_add(s[0]);
        let t = s[1] << 17;
        s[2] ^= s[0];
        s[3] ^= s[1];
        s[1] ^= s[2];
        s[0] ^= s[3];
        s[2] ^= t;
        s[3] = s[3].rotate_left(45);
        result
    }

    /// Uniform in `[0, 1)`, 53 bits.
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / 9_007_199_254_740_992.0)
    }

    /// Uniform in `[lo, hi)`.
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }

    /// `+1` or `−1` with equal probability.
    pub fn sign(&mut self) -> f64 {
        if self.next_u64() >> 63 == 0 {
            1.0
        } else {
            -1.0
        }
    }

    /// Standard normal variate (Box–Muller).
    pub fn gaussian(&mut self) -> f64 {
        if let Some(z) = self.spare.take() {
            return z;
        }
        let u1 = 1.0 - self.uniform(); // (0, 1]: the log is finite
        let u2 = self.uniform();
        let r = libm::sqrt(-2.0 * libm::log(u1));
        let (s, c) = libm::sincos(TAU * u2);
        self.spare = Some(r * s);
        r * c
    }

    /// Three independent standard normal variates.
    pub fn gaussian3(&mut self) -> Vector3<f64> {
        Vector3::new(self.gaussian(), self.gaussian(), self.gaussian())
    }

    /// Uniformly distributed unit vector.
    pub fn unit_vector(&mut self) -> Vector3<f64> {
        loop {
            let v = self.gaussian3();
            let n = v.norm();
            if n > 1e-6 {
                return v / n;
            }
        }
    }

    /// Uniformly distributed rotation (Haar measure).
    pub fn rotation(&mut self) -> UnitQuaternion<f64> {
        loop {
            let q = Quaternion::new(
                self.gaussian(),
                self.gaussian(),
                self.gaussian(),
                self.gaussian(),
            );
            let n = q.norm();
            if n > 1e-6 {
                return UnitQuaternion::new_unchecked(q / n);
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Rotation helpers (f64)
// ---------------------------------------------------------------------------------------------

/// Exponential map: rotation vector (rad) → unit quaternion.
fn exp_rv(v: &Vector3<f64>) -> UnitQuaternion<f64> {
    let th = v.norm();
    let (s, c) = libm::sincos(0.5 * th);
    let k = if th > 1e-9 {
        s / th
    } else {
        0.5 - th * th / 48.0
    };
    UnitQuaternion::new_normalize(Quaternion::new(c, k * v.x, k * v.y, k * v.z))
}

/// Logarithm map: unit quaternion → rotation vector with angle in `[0, π]`.
fn log_rq(q: &UnitQuaternion<f64>) -> Vector3<f64> {
    let (w, v) = if q.w < 0.0 {
        (-q.w, -q.imag())
    } else {
        (q.w, q.imag())
    };
    let n = v.norm();
    if n < 1e-15 {
        return v * 2.0;
    }
    v * (2.0 * libm::atan2(n, w) / n)
}

/// Rotation vector of one sample step for a body rate varying linearly from `w0` to `w1` over
/// `h` seconds: 4th-order Magnus expansion (two Gauss–Legendre points, closed form for a linear
/// rate). `q(t + h) = q(t) ⊗ exp(θ)`.
fn magnus_step(w0: &Vector3<f64>, w1: &Vector3<f64>, h: f64) -> Vector3<f64> {
    (w0 + w1) * (0.5 * h) + w0.cross(w1) * (h * h / 12.0)
}

fn rot_x(a: f64) -> UnitQuaternion<f64> {
    exp_rv(&Vector3::new(a, 0.0, 0.0))
}

fn rot_z(a: f64) -> UnitQuaternion<f64> {
    exp_rv(&Vector3::new(0.0, 0.0, a))
}

fn to_f32(v: &Vector3<f64>) -> Vector3<f32> {
    Vector3::new(v.x as f32, v.y as f32, v.z as f32)
}

fn to_f64(v: &Vector3<f32>) -> Vector3<f64> {
    Vector3::new(v.x as f64, v.y as f64, v.z as f64)
}

/// Body angular velocity of a closed-form orientation `q_of_t` at `t_s`, by the symmetric
/// difference `log(q(t−ε)⁻¹ q(t+ε)) / 2ε` (error `O(ε²)`; `ε = 1e-4` s is a good choice).
///
/// Helps a user [`Trajectory`] with an analytic orientation return a consistent rate.
pub fn body_rate_from_orientation<F>(mut q_of_t: F, t_s: f64, eps_s: f64) -> Vector3<f64>
where
    F: FnMut(f64) -> UnitQuaternion<f64>,
{
    let qa = q_of_t(t_s - eps_s);
    let qb = q_of_t(t_s + eps_s);
    log_rq(&(qa.inverse() * qb)) / (2.0 * eps_s)
}

/// Minimum-jerk profile `s(τ) = 10τ³ − 15τ⁴ + 6τ⁵`: returns `(ds/dτ, d²s/dτ²)`, zero outside
/// `[0, 1]`. Peak `ds/dτ` is 1.875 (at τ = ½).
fn min_jerk(tau: f64) -> (f64, f64) {
    if !(0.0..=1.0).contains(&tau) {
        return (0.0, 0.0);
    }
    let u = 1.0 - tau;
    (30.0 * tau * tau * u * u, 60.0 * tau * u * (1.0 - 2.0 * tau))
}

// ---------------------------------------------------------------------------------------------
// Public configuration types
// ---------------------------------------------------------------------------------------------

/// Linear-acceleration bursts on a still device, for tests of acceleration rejection.
///
/// Burst `n` starts at `first_s + n·period_s` and lasts `duration_s`. During it the device
/// translates (no rotation) with `a_world = peak · sin(2π τ / duration) · d_n`: one full sine
/// cycle (a push, then the stop; velocity returns to zero), along a random unit direction `d_n`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BurstConfig {
    /// Start of the first burst, s.
    pub first_s: f64,
    /// Time between burst starts, s (≥ `duration_s`).
    pub period_s: f64,
    /// Length of one burst, s.
    pub duration_s: f64,
    /// Peak linear acceleration, m/s².
    pub peak_m_s2: f64,
}

impl Default for BurstConfig {
    /// A 1 s, 5 m/s² burst every 10 s, the first at 5 s.
    fn default() -> Self {
        Self {
            first_s: 5.0,
            period_s: 10.0,
            duration_s: 1.0,
            peak_m_s2: 5.0,
        }
    }
}

/// The built-in motion profiles.
///
/// Phone-like profiles (`Handheld`, `Walking`, `Mixed`) use the phone body frame: X right, Y up
/// along the screen, Z out of the screen. Vehicle profiles use FLU: X forward, Y left, Z up
/// (thrust along +Z). Each profile's numbers are in its variant's doc.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Profile {
    /// Lying still at the initial orientation (default: flat, Z up). True rate and linear
    /// acceleration are exactly zero: the gyro reads its bias, `|accel| ≈ g`.
    Static,
    /// A phone in the hand. A schedule of holds (1–6 s) at target poses: portrait tilted back
    /// 10–60° (30 %), landscape either side (20 %), flat face up (12 %), face down (8 %),
    /// upside-down portrait (10 %), a uniformly random attitude (20 %); heading wanders
    /// ±0.7 rad per pose. Poses are reached by minimum-jerk rotations along the shortest arc:
    /// slow pans (peak 0.8–2.5 rad/s) or, for arcs under 2 rad, fast flicks (35 %, peak
    /// 6–12 rad/s, ≥ 0.12 s). 15 % of events are wrist flicks out and back (0.4–1.2 rad, peak
    /// 7–13 rad/s, pause 0.1–0.4 s). On top: physiological tremor (3 sinusoids per axis,
    /// 8–12 Hz, 0.01–0.03 rad/s each), slow sway (0.2–1.5 Hz, 0.02–0.08 rad/s), hand translation
    /// (0.2–1.5 Hz, 0.05–0.3 m/s² per axis) and the lever arm of a wrist pivot 8 cm below and
    /// 2 cm behind the IMU (`α×r + ω×(ω×r)`, up to ~10 m/s² in flicks).
    Handheld,
    /// `Handheld` motion (holds, pans, flicks, tremor, sway, lever arm), but every hold is at a
    /// uniformly random attitude (Haar measure on SO(3)): a camera handled at any angle, upside
    /// down or pointing at the floor or the sky, e.g. an inspection camera or a phone being
    /// turned over. For training an image branch on views beyond how people hold phones.
    AnyPose,
    /// Walking while looking at the phone: portrait tilted back 20–60° (landscape 15 %), cadence
    /// 1.7–2.1 steps/s. Vertical bounce 1.5–2.5 m/s² at the step frequency, heel-strike impacts
    /// (Gaussian pulses, σ 20–30 ms, peak 3–6 m/s² up and 40 % of that backwards; zero-mean
    /// overall), forward surge 0.5–1.2 m/s² at the step frequency, lateral sway 0.4–1 m/s² at
    /// half of it, gait rotation (0.08–0.2 rad/s per axis), tremor as in `Handheld`. Turns of
    /// up to ±90° (peak 0.6–1.5 rad/s) or pose changes every 4–12 s, with the centripetal
    /// acceleration of a 1.3 m/s walk.
    Walking,
    /// Multirotor hover with position wander. The accelerometer sees thrust along body Z minus
    /// linear rotor drag `d·v_body` (d = 0.3 s⁻¹), *not* the gravity direction. Velocity
    /// setpoints change every 2–6 s (speed 0–0.6 m/s, drift direction turning ±0.5 rad/s,
    /// climb ±0.3 m/s, yaw rate ±0.3 rad/s), smoothed by a critically damped filter (0.8 rad/s).
    /// Velocity loop gain 1.2 s⁻¹, attitude loop 6 s⁻¹ with a 40 ms rate lag, rates ≤ 2.5 rad/s,
    /// thrust 0.2–2 g. Tilts stay within a few degrees.
    MavHover,
    /// Multirotor cruise, nose along the velocity: segments of 3–10 s at 3–8 m/s, half of them
    /// turning at 0.15–0.5 rad/s, 40 % climbing or descending at 0.3–1.5 m/s; setpoint filter
    /// 1 rad/s; controller and drag as in `MavHover`. Turns and speed changes tilt the thrust
    /// away from the vertical by 5–20°, which the accelerometer does not see.
    MavCruise,
    /// FPV racing: 15–25 m/s, turns of 0.8–1.8 rad/s (75 % of 0.6–2.5 s segments), climbs and
    /// dives up to ±6 m/s, banked 60–80° in turns, thrust 2–5 g in turns (mean specific force
    /// ≈ 2 g, max 6 g); drag 0.35 s⁻¹;
    /// attitude loop 14 s⁻¹ with a 20 ms rate lag, rates ≤ 15 rad/s; every 4–10 s a flip or
    /// roll (360° about body X or Y, minimum-jerk, peak 10–15 rad/s, throttle cut to 0.3 g).
    Fpv,
    /// A phone's day: alternates segments of `Handheld` (20–60 s), `Walking` (20–60 s) and lying
    /// on a table (5–20 s, flat face up or, 25 %, face down), with smooth transitions.
    Mixed,
    /// A still device (initial orientation) with linear-acceleration bursts; see [`BurstConfig`].
    Bursts(BurstConfig),
}

impl Profile {
    /// The names [`Profile::from_name`] accepts, for CLI help.
    pub const NAMES: [&'static str; 9] = [
        "static",
        "handheld",
        "any-pose",
        "walking",
        "mav-hover",
        "mav-cruise",
        "fpv",
        "mixed",
        "bursts",
    ];

    /// Parses a CLI name (ASCII case-insensitive, `_` accepted for `-`); `bursts` gets
    /// [`BurstConfig::default`]. `None` for unknown names.
    pub fn from_name(name: &str) -> Option<Profile> {
        let is = |a: &str| {
            name.len() == a.len()
                && name
                    .bytes()
                    .zip(a.bytes())
                    .all(|(x, y)| x.to_ascii_lowercase() == y || (x == b'_' && y == b'-'))
        };
        let p = if is("static") {
            Profile::Static
        } else if is("handheld") {
            Profile::Handheld
        } else if is("any-pose") {
            Profile::AnyPose
        } else if is("walking") {
            Profile::Walking
        } else if is("mav-hover") {
            Profile::MavHover
        } else if is("mav-cruise") {
            Profile::MavCruise
        } else if is("fpv") {
            Profile::Fpv
        } else if is("mixed") {
            Profile::Mixed
        } else if is("bursts") {
            Profile::Bursts(BurstConfig::default())
        } else {
            return None;
        };
        Some(p)
    }

    /// The CLI name of this profile (inverse of [`Profile::from_name`]).
    pub fn name(&self) -> &'static str {
        match self {
            Profile::Static => "static",
            Profile::Handheld => "handheld",
            Profile::AnyPose => "any-pose",
            Profile::Walking => "walking",
            Profile::MavHover => "mav-hover",
            Profile::MavCruise => "mav-cruise",
            Profile::Fpv => "fpv",
            Profile::Mixed => "mixed",
            Profile::Bursts(_) => "bursts",
        }
    }
}

/// The IMU error model. Every field is named after its physical meaning and unit; one set per
/// sensor (`gyro_*`, `accel_*`), plus accelerometer disturbances (vibration, impacts).
///
/// Measurement: `y = sat((I + diag(scale_factor_error) + misalignment) x + bias(t) + noise)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SensorModel {
    /// Gyro white noise density (angle random walk), rad/s/√Hz. Per-sample std = density·√rate.
    pub gyro_noise_density_rad_s_sqrt_hz: f32,
    /// Gyro initial (constant part of the) bias, rad/s, body frame.
    pub gyro_bias_rad_s: Vector3<f32>,
    /// Gyro bias random walk density, rad/s²/√Hz (= rad/s/√s). Per-step std = density·√dt.
    pub gyro_bias_random_walk_rad_s2_sqrt_hz: f32,
    /// Gyro scale-factor error per axis, dimensionless (0.01 = +1 %).
    pub gyro_scale_factor_error: Vector3<f32>,
    /// Gyro axis misalignment / cross-axis sensitivity, dimensionless small-angle matrix added
    /// to the identity (off-diagonal entries; a diagonal entry acts as extra scale error).
    pub gyro_misalignment: Matrix3<f32>,
    /// Gyro saturation range, rad/s per axis (`f32::INFINITY`: none).
    pub gyro_range_rad_s: f32,
    /// Accelerometer white noise density (velocity random walk), m/s²/√Hz.
    pub accel_noise_density_m_s2_sqrt_hz: f32,
    /// Accelerometer initial bias, m/s², body frame.
    pub accel_bias_m_s2: Vector3<f32>,
    /// Accelerometer bias random walk density, m/s³/√Hz.
    pub accel_bias_random_walk_m_s3_sqrt_hz: f32,
    /// Accelerometer scale-factor error per axis, dimensionless.
    pub accel_scale_factor_error: Vector3<f32>,
    /// Accelerometer axis misalignment / cross-axis sensitivity, dimensionless, as for the gyro.
    pub accel_misalignment: Matrix3<f32>,
    /// Accelerometer saturation range, m/s² per axis (`f32::INFINITY`: none).
    pub accel_range_m_s2: f32,
    /// Vibration peak amplitude per accelerometer axis, m/s² (sinusoid, random phase per axis).
    pub vibration_amplitude_m_s2: f32,
    /// Vibration frequency, Hz (aliases if above rate_hz/2, as an unfiltered sensor would).
    pub vibration_frequency_hz: f32,
    /// Mean rate of random impacts (bumps, taps), per second (Poisson).
    pub impact_rate_per_s: f32,
    /// Peak specific force of an impact, m/s² (each impact draws 50–100 % of it, random
    /// direction, half-sine pulse).
    pub impact_peak_m_s2: f32,
    /// Duration of one impact pulse, s.
    pub impact_duration_s: f32,
}

impl SensorModel {
    /// A perfect IMU: no noise, bias, scale, misalignment, saturation, vibration or impacts.
    pub fn ideal() -> Self {
        Self {
            gyro_noise_density_rad_s_sqrt_hz: 0.0,
            gyro_bias_rad_s: Vector3::zeros(),
            gyro_bias_random_walk_rad_s2_sqrt_hz: 0.0,
            gyro_scale_factor_error: Vector3::zeros(),
            gyro_misalignment: Matrix3::zeros(),
            gyro_range_rad_s: f32::INFINITY,
            accel_noise_density_m_s2_sqrt_hz: 0.0,
            accel_bias_m_s2: Vector3::zeros(),
            accel_bias_random_walk_m_s3_sqrt_hz: 0.0,
            accel_scale_factor_error: Vector3::zeros(),
            accel_misalignment: Matrix3::zeros(),
            accel_range_m_s2: f32::INFINITY,
            vibration_amplitude_m_s2: 0.0,
            vibration_frequency_hz: 0.0,
            impact_rate_per_s: 0.0,
            impact_peak_m_s2: 0.0,
            impact_duration_s: 0.0,
        }
    }

    /// An iPhone-class consumer MEMS IMU (Bosch BMI160 / ST LSM6DS3 class), as seen by an app
    /// after the phone's factory calibration.
    ///
    /// - Noise: BMI160 datasheet typical output noise density, gyro 0.007 °/s/√Hz
    ///   (1.22e-4 rad/s/√Hz), accel 180 µg/√Hz (1.77e-3 m/s²/√Hz).
    /// - Bias: datasheet zero-rate offsets (±3 °/s, ±40 mg) shrink after the phone's
    ///   calibration; we keep residuals of ~0.2 °/s (3–4e-3 rad/s) and ~5–10 mg.
    /// - Bias random walk (not on datasheets; Allan-variance order of magnitude for consumer
    ///   MEMS, cf. the Kalibr IMU noise model): 3e-5 rad/s²/√Hz, 5e-4 m/s³/√Hz.
    /// - Scale-factor errors 0.2–0.4 %, cross-axis 0.1–0.3 % (datasheet ±1 % before trim).
    /// - Ranges: ±2000 °/s (34.9 rad/s), ±8 g (78.5 m/s²), Core Motion's usual setting.
    pub fn phone() -> Self {
        Self {
            gyro_noise_density_rad_s_sqrt_hz: 1.22e-4,
            gyro_bias_rad_s: Vector3::new(3.5e-3, -2.5e-3, 4.0e-3),
            gyro_bias_random_walk_rad_s2_sqrt_hz: 3.0e-5,
            gyro_scale_factor_error: Vector3::new(3.0e-3, -2.0e-3, 4.0e-3),
            gyro_misalignment: Matrix3::new(
                0.0, 1.5e-3, -1.0e-3, -2.0e-3, 0.0, 2.5e-3, 1.0e-3, -3.0e-3, 0.0,
            ),
            gyro_range_rad_s: 34.9,
            accel_noise_density_m_s2_sqrt_hz: 1.77e-3,
            accel_bias_m_s2: Vector3::new(0.05, -0.08, 0.1),
            accel_bias_random_walk_m_s3_sqrt_hz: 5.0e-4,
            accel_scale_factor_error: Vector3::new(2.0e-3, -3.0e-3, 1.0e-3),
            accel_misalignment: Matrix3::new(
                0.0, 2.0e-3, 1.0e-3, -1.0e-3, 0.0, -2.0e-3, 3.0e-3, 1.0e-3, 0.0,
            ),
            accel_range_m_s2: 78.45,
            vibration_amplitude_m_s2: 0.0,
            vibration_frequency_hz: 0.0,
            impact_rate_per_s: 0.0,
            impact_peak_m_s2: 0.0,
            impact_duration_s: 0.0,
        }
    }

    /// A multirotor flight-controller IMU (TDK InvenSense ICM-42688-P class, soft-mounted).
    ///
    /// - Noise: ICM-42688-P datasheet, gyro 0.0028 °/s/√Hz (4.9e-5 rad/s/√Hz), accel 70 µg/√Hz
    ///   (6.9e-4 m/s²/√Hz).
    /// - Bias: zero-rate offset ±0.5 °/s, zero-g offset ±20 mg (datasheet typical): we use
    ///   ~0.3 °/s and ~10–15 mg. Bias random walk 2e-5 rad/s²/√Hz, 4e-4 m/s³/√Hz.
    /// - Scale-factor ±0.5 %, cross-axis ±1 % (datasheet): 0.2–0.5 % used.
    /// - Ranges ±2000 °/s, ±16 g (156.9 m/s²).
    /// - Propeller vibration left after soft mounting: 1.5 m/s² at 140 Hz (~8400 rpm,
    ///   two-blade props); at 200 Hz sampling it aliases to 60 Hz, as in unfiltered logs.
    pub fn mav() -> Self {
        Self {
            gyro_noise_density_rad_s_sqrt_hz: 4.9e-5,
            gyro_bias_rad_s: Vector3::new(5.0e-3, -4.0e-3, 3.0e-3),
            gyro_bias_random_walk_rad_s2_sqrt_hz: 2.0e-5,
            gyro_scale_factor_error: Vector3::new(4.0e-3, -3.0e-3, 5.0e-3),
            gyro_misalignment: Matrix3::new(
                0.0, 2.0e-3, -2.0e-3, 3.0e-3, 0.0, 1.0e-3, -1.0e-3, 2.0e-3, 0.0,
            ),
            gyro_range_rad_s: 34.9,
            accel_noise_density_m_s2_sqrt_hz: 6.9e-4,
            accel_bias_m_s2: Vector3::new(0.1, -0.08, 0.15),
            accel_bias_random_walk_m_s3_sqrt_hz: 4.0e-4,
            accel_scale_factor_error: Vector3::new(-2.0e-3, 4.0e-3, 3.0e-3),
            accel_misalignment: Matrix3::new(
                0.0, -2.0e-3, 3.0e-3, 1.0e-3, 0.0, -1.0e-3, 2.0e-3, 2.0e-3, 0.0,
            ),
            accel_range_m_s2: 156.9,
            vibration_amplitude_m_s2: 1.5,
            vibration_frequency_hz: 140.0,
            impact_rate_per_s: 0.0,
            impact_peak_m_s2: 0.0,
            impact_duration_s: 0.0,
        }
    }

    /// The Analog Devices ADIS16448 of the EuRoC MAV dataset, with the noise values of the
    /// dataset's `sensor.yaml` (gyro 1.6968e-4 rad/s/√Hz, random walk 1.9393e-5 rad/s²/√Hz,
    /// accel 2.0e-3 m/s²/√Hz, random walk 3.0e-3 m/s³/√Hz) and the datasheet ranges
    /// (±1000 °/s, ±18 g). Biases, scale and misalignment: small, datasheet order.
    pub fn adis16448() -> Self {
        Self {
            gyro_noise_density_rad_s_sqrt_hz: 1.6968e-4,
            gyro_bias_rad_s: Vector3::new(-2.0e-3, 2.5e-3, 1.0e-3),
            gyro_bias_random_walk_rad_s2_sqrt_hz: 1.9393e-5,
            gyro_scale_factor_error: Vector3::new(1.0e-3, -1.0e-3, 5.0e-4),
            gyro_misalignment: Matrix3::new(
                0.0, 5.0e-4, -3.0e-4, -4.0e-4, 0.0, 5.0e-4, 2.0e-4, -5.0e-4, 0.0,
            ),
            gyro_range_rad_s: 17.45,
            accel_noise_density_m_s2_sqrt_hz: 2.0e-3,
            accel_bias_m_s2: Vector3::new(-0.02, 0.03, 0.05),
            accel_bias_random_walk_m_s3_sqrt_hz: 3.0e-3,
            accel_scale_factor_error: Vector3::new(5.0e-4, -1.0e-3, 8.0e-4),
            accel_misalignment: Matrix3::new(
                0.0, 3.0e-4, 2.0e-4, -2.0e-4, 0.0, 4.0e-4, 1.0e-4, -3.0e-4, 0.0,
            ),
            accel_range_m_s2: 176.5,
            vibration_amplitude_m_s2: 0.0,
            vibration_frequency_hz: 0.0,
            impact_rate_per_s: 0.0,
            impact_peak_m_s2: 0.0,
            impact_duration_s: 0.0,
        }
    }

    /// This model with a constant gyro bias `bias_rad_s` (random walk and other errors kept).
    pub fn with_gyro_bias_rad_s(mut self, bias_rad_s: Vector3<f32>) -> Self {
        self.gyro_bias_rad_s = bias_rad_s;
        self
    }

    /// This model with a constant accelerometer bias `bias_m_s2`.
    pub fn with_accel_bias_m_s2(mut self, bias_m_s2: Vector3<f32>) -> Self {
        self.accel_bias_m_s2 = bias_m_s2;
        self
    }

    /// This model without white noise and bias random walk (biases stay constant).
    pub fn noiseless(mut self) -> Self {
        self.gyro_noise_density_rad_s_sqrt_hz = 0.0;
        self.gyro_bias_random_walk_rad_s2_sqrt_hz = 0.0;
        self.accel_noise_density_m_s2_sqrt_hz = 0.0;
        self.accel_bias_random_walk_m_s3_sqrt_hz = 0.0;
        self
    }

    /// This model with accelerometer vibration of `amplitude_m_s2` (peak, per axis) at
    /// `frequency_hz`.
    pub fn with_vibration(mut self, amplitude_m_s2: f32, frequency_hz: f32) -> Self {
        self.vibration_amplitude_m_s2 = amplitude_m_s2;
        self.vibration_frequency_hz = frequency_hz;
        self
    }

    /// This model with random impacts: `rate_per_s` (Poisson), `peak_m_s2`, `duration_s`.
    pub fn with_impacts(mut self, rate_per_s: f32, peak_m_s2: f32, duration_s: f32) -> Self {
        self.impact_rate_per_s = rate_per_s;
        self.impact_peak_m_s2 = peak_m_s2;
        self.impact_duration_s = duration_s;
        self
    }

    fn validate(&self) -> Result<(), SimConfigError> {
        let bad = SimConfigError::InvalidSensorModel;
        let nonneg = |x: f32| x.is_finite() && x >= 0.0;
        let fin3 = |v: &Vector3<f32>| v.iter().all(|x| x.is_finite());
        let fin33 = |m: &Matrix3<f32>| m.iter().all(|x| x.is_finite());
        let checks: [(bool, &'static str); 17] = [
            (
                nonneg(self.gyro_noise_density_rad_s_sqrt_hz),
                "gyro_noise_density_rad_s_sqrt_hz",
            ),
            (fin3(&self.gyro_bias_rad_s), "gyro_bias_rad_s"),
            (
                nonneg(self.gyro_bias_random_walk_rad_s2_sqrt_hz),
                "gyro_bias_random_walk_rad_s2_sqrt_hz",
            ),
            (
                fin3(&self.gyro_scale_factor_error),
                "gyro_scale_factor_error",
            ),
            (fin33(&self.gyro_misalignment), "gyro_misalignment"),
            (self.gyro_range_rad_s > 0.0, "gyro_range_rad_s"),
            (
                nonneg(self.accel_noise_density_m_s2_sqrt_hz),
                "accel_noise_density_m_s2_sqrt_hz",
            ),
            (fin3(&self.accel_bias_m_s2), "accel_bias_m_s2"),
            (
                nonneg(self.accel_bias_random_walk_m_s3_sqrt_hz),
                "accel_bias_random_walk_m_s3_sqrt_hz",
            ),
            (
                fin3(&self.accel_scale_factor_error),
                "accel_scale_factor_error",
            ),
            (fin33(&self.accel_misalignment), "accel_misalignment"),
            (self.accel_range_m_s2 > 0.0, "accel_range_m_s2"),
            (
                nonneg(self.vibration_amplitude_m_s2),
                "vibration_amplitude_m_s2",
            ),
            (
                nonneg(self.vibration_frequency_hz),
                "vibration_frequency_hz",
            ),
            (nonneg(self.impact_rate_per_s), "impact_rate_per_s"),
            (nonneg(self.impact_peak_m_s2), "impact_peak_m_s2"),
            (nonneg(self.impact_duration_s), "impact_duration_s"),
        ];
        for (ok, name) in checks {
            if !ok {
                return Err(bad(name));
            }
        }
        Ok(())
    }
}

/// Everything an [`ImuSimulator`] needs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SimConfig {
    /// The motion.
    pub profile: Profile,
    /// The sensor error model.
    pub sensor: SensorModel,
    /// Sample rate, Hz (0 < rate ≤ 100 kHz).
    pub rate_hz: f64,
    /// Seed of every random process of the stream.
    pub seed: u64,
    /// Orientation at `t = 0` (body → world); `None`: the profile's default (flat for `Static`
    /// and `Bursts`, portrait tilted back 30° for the phone profiles, level heading +X for
    /// vehicles).
    pub initial_orientation: Option<UnitQuaternion<f32>>,
}

impl SimConfig {
    /// `profile` and `sensor` at 100 Hz, seed 0, the profile's default initial orientation.
    pub fn new(profile: Profile, sensor: SensorModel) -> Self {
        Self {
            profile,
            sensor,
            rate_hz: 100.0,
            seed: 0,
            initial_orientation: None,
        }
    }

    /// With sample rate `rate_hz`.
    pub fn with_rate_hz(mut self, rate_hz: f64) -> Self {
        self.rate_hz = rate_hz;
        self
    }

    /// With `seed`.
    pub fn with_seed(mut self, seed: u64) -> Self {
        self.seed = seed;
        self
    }

    /// With initial orientation `q_body_to_world`.
    pub fn with_initial_orientation(mut self, q_body_to_world: UnitQuaternion<f32>) -> Self {
        self.initial_orientation = Some(q_body_to_world);
        self
    }
}

/// Why a configuration was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SimConfigError {
    /// `rate_hz` is not finite, not positive, or above 100 kHz.
    InvalidRate,
    /// A sensor-model field (named) is non-finite or negative, or a range is not positive.
    InvalidSensorModel(&'static str),
    /// The burst parameters are non-finite, negative, or the period is shorter than a burst.
    InvalidBursts,
    /// The initial orientation is not finite.
    InvalidOrientation,
}

impl fmt::Display for SimConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SimConfigError::InvalidRate => write!(f, "rate_hz must be finite, > 0 and <= 100000"),
            SimConfigError::InvalidSensorModel(name) => {
                write!(
                    f,
                    "sensor model field `{name}` must be finite and non-negative"
                )
            }
            SimConfigError::InvalidBursts => write!(
                f,
                "burst parameters must be finite, non-negative, with period_s >= duration_s > 0"
            ),
            SimConfigError::InvalidOrientation => write!(f, "initial orientation must be finite"),
        }
    }
}

impl core::error::Error for SimConfigError {}

// ---------------------------------------------------------------------------------------------
// Trajectories
// ---------------------------------------------------------------------------------------------

/// How a trajectory states its translational motion.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum LinearMotion {
    /// World-frame linear acceleration (gravity excluded), m/s². The simulator derives the
    /// specific force `Rᵀ(a + g e_z)`.
    WorldAccel(Vector3<f64>),
    /// Body-frame specific force (what a perfect accelerometer reads), m/s², for thrust-driven
    /// vehicles. The simulator derives `a_world = R f − g e_z`.
    SpecificForceBody(Vector3<f64>),
}

/// The true state of a trajectory at one instant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrajectoryState {
    /// True orientation, body → world (world Z up).
    pub q_body_to_world: UnitQuaternion<f64>,
    /// True body-frame angular velocity, rad/s. Should be consistent with the orientation
    /// (see [`body_rate_from_orientation`]).
    pub omega_body_rad_s: Vector3<f64>,
    /// Translational motion.
    pub linear: LinearMotion,
}

/// A motion the simulator can sample. Implement it for arbitrary user trajectories.
///
/// [`ImuSimulator`] calls `state_at` once per sample at `t_k = k / rate_hz`, `k = 0, 1, …`, so
/// stateful implementations may rely on strictly increasing times on that grid.
pub trait Trajectory {
    /// The true state at `t_s` seconds.
    fn state_at(&mut self, t_s: f64) -> TrajectoryState;
}

/// A [`Trajectory`] from a closure `FnMut(t_s) -> TrajectoryState`.
#[derive(Clone, Copy, Debug)]
pub struct FnTrajectory<F>(pub F);

impl<F: FnMut(f64) -> TrajectoryState> Trajectory for FnTrajectory<F> {
    fn state_at(&mut self, t_s: f64) -> TrajectoryState {
        (self.0)(t_s)
    }
}

/// Sum of three sinusoids per axis: `Σ aᵢ sin(wᵢ t + φᵢ)`.
#[derive(Clone, Debug)]
struct Sines3 {
    amp: [[f64; 3]; 3],
    w: [[f64; 3]; 3],
    ph: [[f64; 3]; 3],
}

impl Sines3 {
    /// Amplitudes uniform in `[a_lo, a_hi)`, frequencies in `[f_lo_hz, f_hi_hz)`.
    fn random(rng: &mut SimRng, a_lo: f64, a_hi: f64, f_lo_hz: f64, f_hi_hz: f64) -> Self {
        let mut s = Self {
            amp: [[0.0; 3]; 3],
            w: [[0.0; 3]; 3],
            ph: [[0.0; 3]; 3],
        };
        for axis in 0..3 {
            for i in 0..3 {
                s.amp[axis][i] = rng.range(a_lo, a_hi);
                s.w[axis][i] = TAU * rng.range(f_lo_hz, f_hi_hz);
                s.ph[axis][i] = rng.range(0.0, TAU);
            }
        }
        s
    }

    /// Value and time derivative at `t`.
    fn eval(&self, t: f64) -> (Vector3<f64>, Vector3<f64>) {
        let mut v = Vector3::zeros();
        let mut d = Vector3::zeros();
        for axis in 0..3 {
            for i in 0..3 {
                let (s, c) = libm::sincos(self.w[axis][i] * t + self.ph[axis][i]);
                v[axis] += self.amp[axis][i] * s;
                d[axis] += self.amp[axis][i] * self.w[axis][i] * c;
            }
        }
        (v, d)
    }
}

/// A minimum-jerk rotation by the body-frame rotation vector `delta` over `dur` seconds.
#[derive(Clone, Copy, Debug)]
struct Move {
    t0: f64,
    dur: f64,
    delta: Vector3<f64>,
}

impl Move {
    fn with_peak_rate(t0: f64, delta: Vector3<f64>, peak_rad_s: f64, min_dur: f64) -> Self {
        let dur = (1.875 * delta.norm() / peak_rad_s).max(min_dur);
        Self { t0, dur, delta }
    }

    fn end(&self) -> f64 {
        self.t0 + self.dur
    }

    /// Body rate and its derivative at `t`.
    fn rate(&self, t: f64) -> (Vector3<f64>, Vector3<f64>) {
        let (sd, sdd) = min_jerk((t - self.t0) / self.dur);
        (
            self.delta * (sd / self.dur),
            self.delta * (sdd / (self.dur * self.dur)),
        )
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum HumanMode {
    Handheld,
    Walking,
    Table,
}

/// Phone held by a person: handheld, walking, table, or a mix.
#[derive(Clone, Debug)]
struct HumanGen {
    dt: f64,
    mixed: bool,
    /// Every handheld hold at a uniformly random attitude ([`Profile::AnyPose`]).
    any_pose: bool,
    mode: HumanMode,
    mode_until: f64,
    mv: Option<Move>,
    hold_until: f64,
    pending_return: Option<Vector3<f64>>,
    heading: f64,
    tremor: Sines3,
    sway_rot: Sines3,
    sway_lin: Sines3,
    env_hand: f64,
    env_walk: f64,
    step_hz: f64,
    /// Vertical bounce, forward surge, lateral sway, impact peak (m/s²), impact σ (s).
    gait_lin: [f64; 5],
    /// Gait rotation amplitudes about body X, Y, Z (rad/s).
    gait_rot: [f64; 3],
    alpha: Vector3<f64>,
}

/// Wrist pivot → IMU, body frame, m.
const LEVER_ARM_M: Vector3<f64> = Vector3::new(0.0, 0.08, 0.02);
/// Walking speed used for the centripetal acceleration of turns, m/s.
const WALK_SPEED_M_S: f64 = 1.3;

fn portrait(heading: f64, tilt_back: f64) -> UnitQuaternion<f64> {
    rot_z(heading) * rot_x(FRAC_PI_2 - tilt_back)
}

impl HumanGen {
    fn new(dt: f64, mode: HumanMode, mixed: bool, any_pose: bool, rng: &mut SimRng) -> Self {
        let mut g = Self {
            dt,
            mixed,
            any_pose,
            mode,
            mode_until: f64::INFINITY,
            mv: None,
            hold_until: 0.0,
            pending_return: None,
            heading: 0.0,
            tremor: Sines3::random(rng, 0.01, 0.03, 8.0, 12.0),
            sway_rot: Sines3::random(rng, 0.02, 0.08, 0.2, 1.5),
            sway_lin: Sines3::random(rng, 0.05, 0.3, 0.2, 1.5),
            env_hand: 1.0,
            env_walk: if mode == HumanMode::Walking { 1.0 } else { 0.0 },
            step_hz: 1.9,
            gait_lin: [2.0, 0.8, 0.7, 4.5, 0.025],
            gait_rot: [0.15, 0.12, 0.1],
            alpha: Vector3::zeros(),
        };
        g.new_gait(rng);
        if mixed {
            g.mode_until = g.mode_duration(rng);
        }
        g
    }

    fn new_gait(&mut self, rng: &mut SimRng) {
        self.step_hz = rng.range(1.7, 2.1);
        self.gait_lin = [
            rng.range(1.5, 2.5),
            rng.range(0.5, 1.2),
            rng.range(0.4, 1.0),
            rng.range(3.0, 6.0),
            rng.range(0.02, 0.03),
        ];
        self.gait_rot = [
            rng.range(0.08, 0.2),
            rng.range(0.08, 0.2),
            rng.range(0.08, 0.2),
        ];
    }

    fn mode_duration(&self, rng: &mut SimRng) -> f64 {
        match self.mode {
            HumanMode::Handheld | HumanMode::Walking => rng.range(20.0, 60.0),
            HumanMode::Table => rng.range(5.0, 20.0),
        }
    }

    fn gait_rate(&self, t: f64) -> (Vector3<f64>, Vector3<f64>) {
        let w = TAU * self.step_hz;
        let a = &self.gait_rot;
        let (s1, c1) = libm::sincos(w * t + 0.3);
        let (s2, c2) = libm::sincos(0.5 * w * t);
        let (s3, c3) = libm::sincos(0.5 * w * t + 1.0);
        (
            Vector3::new(a[0] * s1, a[1] * s2, a[2] * s3),
            Vector3::new(a[0] * w * c1, a[1] * 0.5 * w * c2, a[2] * 0.5 * w * c3),
        )
    }

    fn gait_accel_world(&self, t: f64) -> Vector3<f64> {
        let [a_v, a_f, a_l, peak, sigma] = self.gait_lin;
        let phi = TAU * self.step_hz * t;
        let p = self.step_hz * t - libm::floor(self.step_hz * t);
        let d = if p < 0.5 { p } else { p - 1.0 } / self.step_hz;
        let pulse = libm::exp(-0.5 * (d / sigma) * (d / sigma));
        let pulse = pulse - sigma * libm::sqrt(TAU) * self.step_hz; // zero mean over a step
        let (s, c) = libm::sincos(phi);
        let vertical = a_v * c + peak * pulse;
        let forward = a_f * s - 0.4 * peak * pulse;
        let lateral = a_l * libm::sin(0.5 * phi);
        let (sh, ch) = libm::sincos(self.heading);
        let fwd = Vector3::new(-sh, ch, 0.0);
        let right = Vector3::new(ch, sh, 0.0);
        fwd * forward + right * lateral + E_Z * vertical
    }

    /// Picks the next move (from orientation `q` at time `t`).
    fn plan_move(&mut self, t: f64, q: &UnitQuaternion<f64>, rng: &mut SimRng) {
        let to = |target: UnitQuaternion<f64>| log_rq(&(q.inverse() * target));
        match self.mode {
            HumanMode::Handheld => {
                if let Some(back) = self.pending_return.take() {
                    self.mv = Some(Move::with_peak_rate(t, back, rng.range(5.0, 10.0), 0.1));
                    return;
                }
                let r = rng.uniform();
                if r < 0.15 {
                    let delta = rng.unit_vector() * rng.range(0.4, 1.2);
                    self.mv = Some(Move::with_peak_rate(t, delta, rng.range(7.0, 13.0), 0.1));
                    self.pending_return = Some(-delta);
                    return;
                }
                if self.any_pose {
                    let delta = to(rng.rotation());
                    self.mv = Some(Move::with_peak_rate(t, delta, rng.range(0.8, 2.5), 0.5));
                    return;
                }
                self.heading += rng.range(-0.7, 0.7);
                let beta = rng.range(10f64.to_radians(), 60f64.to_radians());
                let r = rng.uniform();
                let target = if r < 0.30 {
                    portrait(self.heading, beta)
                } else if r < 0.50 {
                    portrait(self.heading, beta) * rot_z(rng.sign() * FRAC_PI_2)
                } else if r < 0.62 {
                    rot_z(self.heading) * rot_x(rng.range(-0.15, 0.15))
                } else if r < 0.70 {
                    rot_z(self.heading) * rot_x(PI + rng.range(-0.15, 0.15))
                } else if r < 0.80 {
                    portrait(self.heading, beta) * rot_z(PI)
                } else {
                    rng.rotation()
                };
                let delta = to(target);
                let flick = delta.norm() < 2.0 && rng.uniform() < 0.35;
                self.mv = Some(if flick {
                    Move::with_peak_rate(t, delta, rng.range(6.0, 12.0), 0.12)
                } else {
                    Move::with_peak_rate(t, delta, rng.range(0.8, 2.5), 0.5)
                });
            }
            HumanMode::Walking => {
                if rng.uniform() < 0.6 {
                    self.heading += rng.range(-FRAC_PI_2, FRAC_PI_2);
                }
                let beta = rng.range(20f64.to_radians(), 60f64.to_radians());
                let mut target = portrait(self.heading, beta);
                if rng.uniform() < 0.15 {
                    target *= rot_z(rng.sign() * FRAC_PI_2);
                }
                self.mv = Some(Move::with_peak_rate(
                    t,
                    to(target),
                    rng.range(0.6, 1.5),
                    0.5,
                ));
            }
            HumanMode::Table => {
                let flip = if rng.uniform() < 0.25 { PI } else { 0.0 };
                let target = rot_z(self.heading) * rot_x(flip + rng.range(-0.02, 0.02));
                self.mv = Some(Move::with_peak_rate(
                    t,
                    to(target),
                    rng.range(1.0, 2.0),
                    0.8,
                ));
            }
        }
    }

    fn hold_duration(&self, rng: &mut SimRng) -> f64 {
        match self.mode {
            HumanMode::Handheld if self.pending_return.is_some() => rng.range(0.1, 0.4),
            HumanMode::Handheld => rng.range(1.0, 6.0),
            HumanMode::Walking => rng.range(4.0, 12.0),
            HumanMode::Table => f64::INFINITY,
        }
    }

    /// Advances the schedule to `t` and returns the body rate at `t`.
    fn plan(&mut self, t: f64, q: &UnitQuaternion<f64>, rng: &mut SimRng) -> Vector3<f64> {
        if self.mixed && t >= self.mode_until {
            let r = rng.uniform();
            self.mode = match self.mode {
                HumanMode::Handheld if r < 0.6 => HumanMode::Walking,
                HumanMode::Handheld => HumanMode::Table,
                HumanMode::Walking if r < 0.7 => HumanMode::Handheld,
                HumanMode::Walking => HumanMode::Table,
                HumanMode::Table if r < 0.7 => HumanMode::Handheld,
                HumanMode::Table => HumanMode::Walking,
            };
            if self.mode == HumanMode::Walking {
                self.new_gait(rng);
            }
            self.mode_until = t + self.mode_duration(rng);
            self.pending_return = None;
            self.hold_until = t;
        }
        if let Some(m) = self.mv
            && t >= m.end()
        {
            self.mv = None;
            self.hold_until = t + self.hold_duration(rng);
        }
        if self.mv.is_none() && t >= self.hold_until {
            self.plan_move(t, q, rng);
        }
        let still = self.mode == HumanMode::Table && self.mv.is_none();
        let target_hand = if still { 0.0 } else { 1.0 };
        let target_walk = if self.mode == HumanMode::Walking {
            1.0
        } else {
            0.0
        };
        let k = 1.0 - libm::exp(-self.dt / 0.4);
        self.env_hand += (target_hand - self.env_hand) * k;
        self.env_walk += (target_walk - self.env_walk) * k;
        // Snap a faded envelope to exactly zero: a phone on the table is perfectly still.
        if target_hand == 0.0 && self.env_hand < 1e-9 {
            self.env_hand = 0.0;
        }
        if target_walk == 0.0 && self.env_walk < 1e-9 {
            self.env_walk = 0.0;
        }

        let (mut w, mut a) = match &self.mv {
            Some(m) => m.rate(t),
            None => (Vector3::zeros(), Vector3::zeros()),
        };
        let (tw, ta) = self.tremor.eval(t);
        let (sw, sa) = self.sway_rot.eval(t);
        let (gw, ga) = self.gait_rate(t);
        w += (tw + sw) * self.env_hand + gw * self.env_walk;
        a += (ta + sa) * self.env_hand + ga * self.env_walk;
        self.alpha = a;
        w
    }

    fn linear(&self, t: f64, q: &UnitQuaternion<f64>, w: &Vector3<f64>) -> Vector3<f64> {
        let r = LEVER_ARM_M;
        let lever = self.alpha.cross(&r) + w.cross(&w.cross(&r));
        let (sway, _) = self.sway_lin.eval(t);
        let yaw_rate = q.transform_vector(w).z;
        let (sh, ch) = libm::sincos(self.heading);
        let left = Vector3::new(-ch, -sh, 0.0);
        let walk = self.gait_accel_world(t) + left * (WALK_SPEED_M_S * yaw_rate);
        (sway + q.transform_vector(&lever)) * self.env_hand + walk * self.env_walk
    }
}

/// Critically damped second-order setpoint filter.
#[derive(Clone, Copy, Debug)]
struct Filt2 {
    x: f64,
    xd: f64,
    target: f64,
}

impl Filt2 {
    fn at(x: f64) -> Self {
        Self {
            x,
            xd: 0.0,
            target: x,
        }
    }

    fn step(&mut self, dt: f64, w: f64) {
        let xdd = w * w * (self.target - self.x) - 2.0 * w * self.xd;
        self.xd += xdd * dt;
        self.x += self.xd * dt;
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum VehicleKind {
    Hover,
    Cruise,
    Fpv,
}

/// Multirotor: velocity-setpoint schedule → velocity loop → thrust vector → attitude loop.
#[derive(Clone, Debug)]
struct VehicleGen {
    dt: f64,
    kind: VehicleKind,
    drag_per_s: f64,
    k_att: f64,
    tau_rate_s: f64,
    omega_max: f64,
    k_vel: f64,
    thrust_min: f64,
    thrust_max: f64,
    w_setpoint: f64,
    v: Vector3<f64>,
    a_prev: Vector3<f64>,
    thrust: f64,
    speed: Filt2,
    turn: Filt2,
    climb: Filt2,
    yaw_rate: Filt2,
    course: f64,
    yaw: f64,
    seg_until: f64,
    flip: Option<Move>,
    next_flip: f64,
}

impl VehicleGen {
    fn new(dt: f64, kind: VehicleKind, q0: &UnitQuaternion<f64>, rng: &mut SimRng) -> Self {
        let x_b = q0.transform_vector(&Vector3::x());
        let yaw = libm::atan2(x_b.y, x_b.x);
        let (drag, k_att, tau, wmax, kv, tmin, tmax, wsp) = match kind {
            VehicleKind::Hover => (0.3, 6.0, 0.04, 2.5, 1.2, 0.2, 2.0, 0.8),
            VehicleKind::Cruise => (0.3, 6.0, 0.04, 2.5, 1.2, 0.2, 2.0, 1.0),
            VehicleKind::Fpv => (0.35, 14.0, 0.02, 15.0, 2.5, 0.1, 6.0, 3.0),
        };
        let mut g = Self {
            dt,
            kind,
            drag_per_s: drag,
            k_att,
            tau_rate_s: tau,
            omega_max: wmax,
            k_vel: kv,
            thrust_min: tmin * G,
            thrust_max: tmax * G,
            w_setpoint: wsp,
            v: Vector3::zeros(),
            a_prev: Vector3::zeros(),
            thrust: G,
            speed: Filt2::at(0.0),
            turn: Filt2::at(0.0),
            climb: Filt2::at(0.0),
            yaw_rate: Filt2::at(0.0),
            course: yaw,
            yaw,
            seg_until: 0.0,
            flip: None,
            next_flip: f64::INFINITY,
        };
        g.new_segment(0.0, rng);
        g.speed = Filt2::at(g.speed.target);
        g.v = g.v_des().0;
        g.thrust = (E_Z * G + g.v * g.drag_per_s).norm();
        if kind == VehicleKind::Fpv {
            g.next_flip = rng.range(4.0, 10.0);
        }
        g
    }

    fn new_segment(&mut self, t: f64, rng: &mut SimRng) {
        match self.kind {
            VehicleKind::Hover => {
                self.seg_until = t + rng.range(2.0, 6.0);
                self.speed.target = rng.range(0.0, 0.6);
                self.turn.target = rng.range(-0.5, 0.5);
                self.climb.target = rng.range(-0.3, 0.3);
                self.yaw_rate.target = rng.range(-0.3, 0.3);
            }
            VehicleKind::Cruise => {
                self.seg_until = t + rng.range(3.0, 10.0);
                self.speed.target = rng.range(3.0, 8.0);
                self.turn.target = if rng.uniform() < 0.5 {
                    0.0
                } else {
                    rng.sign() * rng.range(0.15, 0.5)
                };
                self.climb.target = if rng.uniform() < 0.6 {
                    0.0
                } else {
                    rng.sign() * rng.range(0.3, 1.5)
                };
            }
            VehicleKind::Fpv => {
                self.seg_until = t + rng.range(0.6, 2.5);
                self.speed.target = rng.range(15.0, 25.0);
                self.turn.target = if rng.uniform() < 0.75 {
                    rng.sign() * rng.range(0.8, 1.8)
                } else {
                    0.0
                };
                self.climb.target = rng.range(-6.0, 6.0);
            }
        }
    }

    /// Desired world velocity and its derivative.
    fn v_des(&self) -> (Vector3<f64>, Vector3<f64>) {
        let (s, c) = libm::sincos(self.course);
        let (v, vd, r) = (self.speed.x, self.speed.xd, self.turn.x);
        (
            Vector3::new(v * c, v * s, self.climb.x),
            Vector3::new(vd * c - v * r * s, vd * s + v * r * c, self.climb.xd),
        )
    }

    /// Runs the controller on the state at `t_next − dt` and returns the rate at `t_next`.
    fn plan(
        &mut self,
        t_next: f64,
        q: &UnitQuaternion<f64>,
        w: &Vector3<f64>,
        rng: &mut SimRng,
    ) -> Vector3<f64> {
        let dt = self.dt;
        let t = t_next - dt;
        if t >= self.seg_until {
            self.new_segment(t, rng);
        }
        let wsp = self.w_setpoint;
        self.speed.step(dt, wsp);
        self.turn.step(dt, wsp);
        self.climb.step(dt, wsp);
        self.yaw_rate.step(dt, wsp);
        self.course += self.turn.x * dt;
        self.yaw = match self.kind {
            VehicleKind::Hover => self.yaw + self.yaw_rate.x * dt,
            _ => self.course,
        };

        let (v_des, vd_des) = self.v_des();
        let a_cmd = vd_des + (v_des - self.v) * self.k_vel;
        let mut t_w = a_cmd + E_Z * G + self.v * self.drag_per_s;
        t_w.z = t_w.z.max(0.1 * G);
        let n = t_w.norm();
        if n > self.thrust_max {
            t_w *= self.thrust_max / n;
        }
        let z_des = t_w / t_w.norm();
        let (sy, cy) = libm::sincos(self.yaw);
        let x_c = Vector3::new(cy, sy, 0.0);
        let y_b = z_des.cross(&x_c);
        let y_b = y_b / y_b.norm().max(1e-9);
        let x_b = y_b.cross(&z_des);
        let r_des = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x_b, y_b, z_des]));
        let q_des = UnitQuaternion::from_rotation_matrix(&r_des);
        let mut w_cmd = log_rq(&(q.inverse() * q_des)) * self.k_att;
        let wn = w_cmd.norm();
        if wn > self.omega_max {
            w_cmd *= self.omega_max / wn;
        }
        let mut thrust_cmd = t_w
            .dot(&q.transform_vector(&E_Z))
            .clamp(self.thrust_min, self.thrust_max);

        if self.kind == VehicleKind::Fpv {
            if self.flip.is_none() && t >= self.next_flip {
                let axis = if rng.uniform() < 0.5 {
                    Vector3::x()
                } else {
                    Vector3::y()
                };
                let delta = axis * (rng.sign() * TAU);
                self.flip = Some(Move::with_peak_rate(t, delta, rng.range(10.0, 15.0), 0.3));
            }
            if let Some(f) = self.flip {
                if t >= f.end() {
                    self.flip = None;
                    self.next_flip = t + rng.range(4.0, 10.0);
                } else {
                    w_cmd = f.rate(t_next).0;
                    thrust_cmd = 0.3 * G;
                }
            }
        }

        let lam = 1.0 - libm::exp(-dt / self.tau_rate_s);
        let w_next = w + (w_cmd - w) * lam;
        self.thrust += (thrust_cmd - self.thrust) * lam;
        self.v += self.a_prev * dt;
        w_next
    }

    /// Body specific force and world acceleration at the current state.
    fn linear(&mut self, q: &UnitQuaternion<f64>) -> Vector3<f64> {
        let f = E_Z * self.thrust - q.inverse_transform_vector(&self.v) * self.drag_per_s;
        self.a_prev = q.transform_vector(&f) - E_Z * G;
        f
    }
}

/// Still device, optionally with linear-acceleration bursts.
#[derive(Clone, Debug)]
struct StillGen {
    bursts: Option<BurstConfig>,
    burst_index: i64,
    burst_dir: Vector3<f64>,
}

impl StillGen {
    fn linear(&mut self, t: f64, rng: &mut SimRng) -> Vector3<f64> {
        let Some(b) = self.bursts else {
            return Vector3::zeros();
        };
        if t < b.first_s {
            return Vector3::zeros();
        }
        let n = libm::floor((t - b.first_s) / b.period_s);
        let tau = t - b.first_s - n * b.period_s;
        let n = n as i64;
        while self.burst_index < n {
            self.burst_dir = rng.unit_vector();
            self.burst_index += 1;
        }
        if tau >= b.duration_s {
            return Vector3::zeros();
        }
        self.burst_dir * (b.peak_m_s2 * libm::sin(TAU * tau / b.duration_s))
    }
}

// No allocation, so no boxing: the enum is as large as its largest variant (under 1 KiB).
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug)]
enum Generator {
    Still(StillGen),
    Human(HumanGen),
    Vehicle(VehicleGen),
}

/// A built-in [`Profile`] as a [`Trajectory`], integrated on the grid `k / rate_hz`.
///
/// The body rate is produced at each grid point and interpolated linearly in between; the
/// orientation is the (4th-order Magnus, `O(dt⁵)` per step) integral of that rate.
/// `state_at(t)` advances to the grid point nearest `t` (never backwards).
#[derive(Clone, Debug)]
pub struct ProfileTrajectory {
    dt: f64,
    rate_hz: f64,
    k: u64,
    q: UnitQuaternion<f64>,
    w: Vector3<f64>,
    linear: LinearMotion,
    rng: SimRng,
    gen_: Generator,
}

impl ProfileTrajectory {
    /// The trajectory of `config` (its profile, rate, seed and initial orientation).
    pub fn new(config: &SimConfig) -> Result<Self, SimConfigError> {
        let rate = config.rate_hz;
        if !(rate.is_finite() && rate > 0.0 && rate <= MAX_RATE_HZ) {
            return Err(SimConfigError::InvalidRate);
        }
        let dt = 1.0 / rate;
        let mut rng = SimRng::new(config.seed, STREAM_MOTION);
        let q_user = match config.initial_orientation {
            Some(q) => {
                let c = q.quaternion().coords;
                if !c.iter().all(|x| x.is_finite()) || c.norm() < 1e-6 {
                    return Err(SimConfigError::InvalidOrientation);
                }
                Some(UnitQuaternion::new_normalize(Quaternion::new(
                    c.w as f64, c.x as f64, c.y as f64, c.z as f64,
                )))
            }
            None => None,
        };
        let human_default = portrait(0.0, 30f64.to_radians());
        let (q0, gen_) = match config.profile {
            Profile::Static | Profile::Bursts(_) => {
                let bursts = match config.profile {
                    Profile::Bursts(b) => {
                        let ok = [b.first_s, b.period_s, b.duration_s, b.peak_m_s2]
                            .iter()
                            .all(|x| x.is_finite() && *x >= 0.0)
                            && b.duration_s > 0.0
                            && b.period_s >= b.duration_s;
                        if !ok {
                            return Err(SimConfigError::InvalidBursts);
                        }
                        Some(b)
                    }
                    _ => None,
                };
                let still = StillGen {
                    bursts,
                    burst_index: -1,
                    burst_dir: Vector3::x(),
                };
                (
                    q_user.unwrap_or_else(UnitQuaternion::identity),
                    Generator::Still(still),
                )
            }
            Profile::Handheld | Profile::AnyPose | Profile::Walking | Profile::Mixed => {
                let (mode, mixed) = match config.profile {
                    Profile::Walking => (HumanMode::Walking, false),
                    Profile::Mixed => (HumanMode::Handheld, true),
                    _ => (HumanMode::Handheld, false),
                };
                let any_pose = config.profile == Profile::AnyPose;
                let h = HumanGen::new(dt, mode, mixed, any_pose, &mut rng);
                (q_user.unwrap_or(human_default), Generator::Human(h))
            }
            Profile::MavHover | Profile::MavCruise | Profile::Fpv => {
                let kind = match config.profile {
                    Profile::MavHover => VehicleKind::Hover,
                    Profile::MavCruise => VehicleKind::Cruise,
                    _ => VehicleKind::Fpv,
                };
                let q0 = q_user.unwrap_or_else(UnitQuaternion::identity);
                (
                    q0,
                    Generator::Vehicle(VehicleGen::new(dt, kind, &q0, &mut rng)),
                )
            }
        };
        let mut s = Self {
            dt,
            rate_hz: rate,
            k: 0,
            q: q0,
            w: Vector3::zeros(),
            linear: LinearMotion::WorldAccel(Vector3::zeros()),
            rng,
            gen_,
        };
        if let Generator::Human(h) = &mut s.gen_ {
            s.w = h.plan(0.0, &s.q, &mut s.rng);
        }
        s.update_linear(0.0);
        Ok(s)
    }

    fn update_linear(&mut self, t: f64) {
        self.linear = match &mut self.gen_ {
            Generator::Still(g) => LinearMotion::WorldAccel(g.linear(t, &mut self.rng)),
            Generator::Human(g) => LinearMotion::WorldAccel(g.linear(t, &self.q, &self.w)),
            Generator::Vehicle(g) => LinearMotion::SpecificForceBody(g.linear(&self.q)),
        };
    }

    fn step(&mut self) {
        let t_next = (self.k + 1) as f64 / self.rate_hz;
        let w_next = match &mut self.gen_ {
            Generator::Still(_) => Vector3::zeros(),
            Generator::Human(g) => g.plan(t_next, &self.q, &mut self.rng),
            Generator::Vehicle(g) => g.plan(t_next, &self.q, &self.w, &mut self.rng),
        };
        let theta = magnus_step(&self.w, &w_next, self.dt);
        self.q = UnitQuaternion::new_normalize((self.q * exp_rv(&theta)).into_inner());
        self.w = w_next;
        self.k += 1;
        self.update_linear(t_next);
    }

    /// The current state (at `k / rate_hz`).
    pub fn current(&self) -> TrajectoryState {
        TrajectoryState {
            q_body_to_world: self.q,
            omega_body_rad_s: self.w,
            linear: self.linear,
        }
    }
}

impl Trajectory for ProfileTrajectory {
    fn state_at(&mut self, t_s: f64) -> TrajectoryState {
        let n = libm::round(t_s * self.rate_hz);
        if n.is_finite() && n > 0.0 {
            let n = n as u64;
            while self.k < n {
                self.step();
            }
        }
        self.current()
    }
}

// ---------------------------------------------------------------------------------------------
// Sensor and simulator
// ---------------------------------------------------------------------------------------------

/// One simulated IMU sample. Body-frame quantities unless named `world`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImuSample {
    /// Time, s (`k / rate_hz`).
    pub t_s: f64,
    /// True orientation, body → world (world Z up).
    pub q_body_to_world: UnitQuaternion<f32>,
    /// Measured angular velocity, rad/s.
    pub gyro_rad_s: Vector3<f32>,
    /// Measured specific force, m/s² (at rest: +9.80665 on the up axis).
    pub accel_m_s2: Vector3<f32>,
    /// True gravity direction in the body frame, `−Rᵀ e_z`.
    pub g_body: Unit<Vector3<f32>>,
    /// True angular velocity, rad/s.
    pub omega_true_rad_s: Vector3<f32>,
    /// True rigid-body specific force `Rᵀ(a_world + g e_z)`, m/s² (no vibration or impacts).
    pub specific_force_true_m_s2: Vector3<f32>,
    /// True linear acceleration in the world frame (gravity excluded), m/s².
    pub accel_world_true_m_s2: Vector3<f32>,
    /// Vibration + impact specific force the accelerometer also felt, m/s².
    pub accel_disturbance_m_s2: Vector3<f32>,
    /// True gyro bias at this sample, rad/s.
    pub gyro_bias_true_rad_s: Vector3<f32>,
    /// True accelerometer bias at this sample, m/s².
    pub accel_bias_true_m_s2: Vector3<f32>,
}

#[derive(Clone, Debug)]
struct SensorState {
    gyro_m: Matrix3<f64>,
    accel_m: Matrix3<f64>,
    gyro_white: f64,
    gyro_rw: f64,
    accel_white: f64,
    accel_rw: f64,
    gyro_range: f64,
    accel_range: f64,
    gyro_bias: Vector3<f64>,
    accel_bias: Vector3<f64>,
    vib_amp: f64,
    vib_w: f64,
    vib_phase: Vector3<f64>,
    impact_p: f64,
    impact_peak: f64,
    impact_dur: f64,
    impact: Option<(f64, Vector3<f64>)>,
    rng: SimRng,
}

fn error_matrix(scale: &Vector3<f32>, mis: &Matrix3<f32>) -> Matrix3<f64> {
    let mut m = Matrix3::identity();
    for r in 0..3 {
        for c in 0..3 {
            m[(r, c)] += mis[(r, c)] as f64;
        }
        m[(r, r)] += scale[r] as f64;
    }
    m
}

fn saturate(v: Vector3<f64>, range: f64) -> Vector3<f64> {
    v.map(|x| x.clamp(-range, range))
}

impl SensorState {
    fn new(m: &SensorModel, rate_hz: f64, seed: u64) -> Self {
        let mut rng = SimRng::new(seed, STREAM_SENSOR);
        let vib_phase = Vector3::new(
            rng.range(0.0, TAU),
            rng.range(0.0, TAU),
            rng.range(0.0, TAU),
        );
        let dt = 1.0 / rate_hz;
        let sq_rate = libm::sqrt(rate_hz);
        let sq_dt = libm::sqrt(dt);
        Self {
            gyro_m: error_matrix(&m.gyro_scale_factor_error, &m.gyro_misalignment),
            accel_m: error_matrix(&m.accel_scale_factor_error, &m.accel_misalignment),
            gyro_white: m.gyro_noise_density_rad_s_sqrt_hz as f64 * sq_rate,
            gyro_rw: m.gyro_bias_random_walk_rad_s2_sqrt_hz as f64 * sq_dt,
            accel_white: m.accel_noise_density_m_s2_sqrt_hz as f64 * sq_rate,
            accel_rw: m.accel_bias_random_walk_m_s3_sqrt_hz as f64 * sq_dt,
            gyro_range: m.gyro_range_rad_s as f64,
            accel_range: m.accel_range_m_s2 as f64,
            gyro_bias: to_f64(&m.gyro_bias_rad_s),
            accel_bias: to_f64(&m.accel_bias_m_s2),
            vib_amp: m.vibration_amplitude_m_s2 as f64,
            vib_w: TAU * m.vibration_frequency_hz as f64,
            vib_phase,
            impact_p: (m.impact_rate_per_s as f64 * dt).min(1.0),
            impact_peak: m.impact_peak_m_s2 as f64,
            impact_dur: m.impact_duration_s as f64,
            impact: None,
            rng,
        }
    }

    /// Measures `(gyro, accel, disturbance, gyro_bias, accel_bias)`, then advances the biases.
    #[allow(clippy::type_complexity)]
    fn measure(
        &mut self,
        t: f64,
        w: &Vector3<f64>,
        f: &Vector3<f64>,
    ) -> (
        Vector3<f64>,
        Vector3<f64>,
        Vector3<f64>,
        Vector3<f64>,
        Vector3<f64>,
    ) {
        let mut dist = Vector3::zeros();
        if self.vib_amp > 0.0 {
            for i in 0..3 {
                dist[i] = self.vib_amp * libm::sin(self.vib_w * t + self.vib_phase[i]);
            }
        }
        let u = self.rng.uniform();
        if self.impact.is_none() && u < self.impact_p && self.impact_dur > 0.0 {
            let peak = self.impact_peak * self.rng.range(0.5, 1.0);
            self.impact = Some((t, self.rng.unit_vector() * peak));
        }
        if let Some((t0, peak)) = self.impact {
            let tau = (t - t0) / self.impact_dur;
            if tau < 1.0 {
                dist += peak * libm::sin(PI * tau);
            } else {
                self.impact = None;
            }
        }
        let (bg, ba) = (self.gyro_bias, self.accel_bias);
        let ng = self.rng.gaussian3();
        let na = self.rng.gaussian3();
        let gyro = saturate(self.gyro_m * w + bg + ng * self.gyro_white, self.gyro_range);
        let accel = saturate(
            self.accel_m * (f + dist) + ba + na * self.accel_white,
            self.accel_range,
        );
        self.gyro_bias += self.rng.gaussian3() * self.gyro_rw;
        self.accel_bias += self.rng.gaussian3() * self.accel_rw;
        (gyro, accel, dist, bg, ba)
    }
}

/// The seeded IMU stream: an infinite iterator of [`ImuSample`]s (use `take(n)`).
///
/// `T` is the motion: [`ProfileTrajectory`] for the built-in profiles ([`ImuSimulator::new`]),
/// or any user [`Trajectory`] ([`ImuSimulator::with_trajectory`]).
#[derive(Clone, Debug)]
pub struct ImuSimulator<T: Trajectory = ProfileTrajectory> {
    trajectory: T,
    sensor: SensorState,
    rate_hz: f64,
    k: u64,
}

impl ImuSimulator<ProfileTrajectory> {
    /// The simulator of `config`.
    ///
    /// # Panics
    /// If the configuration is invalid (see [`ImuSimulator::try_new`], which returns the error
    /// instead).
    pub fn new(config: SimConfig) -> Self {
        match Self::try_new(config) {
            Ok(s) => s,
            Err(e) => panic!("invalid SimConfig: {e}"),
        }
    }

    /// The simulator of `config`, or why the configuration is invalid.
    pub fn try_new(config: SimConfig) -> Result<Self, SimConfigError> {
        config.sensor.validate()?;
        let trajectory = ProfileTrajectory::new(&config)?;
        Ok(Self {
            trajectory,
            sensor: SensorState::new(&config.sensor, config.rate_hz, config.seed),
            rate_hz: config.rate_hz,
            k: 0,
        })
    }
}

impl<T: Trajectory> ImuSimulator<T> {
    /// A simulator of a user trajectory, sampled at `rate_hz` through `sensor`, with `seed` for
    /// the sensor errors.
    pub fn with_trajectory(
        trajectory: T,
        sensor: SensorModel,
        rate_hz: f64,
        seed: u64,
    ) -> Result<Self, SimConfigError> {
        if !(rate_hz.is_finite() && rate_hz > 0.0 && rate_hz <= MAX_RATE_HZ) {
            return Err(SimConfigError::InvalidRate);
        }
        sensor.validate()?;
        Ok(Self {
            trajectory,
            sensor: SensorState::new(&sensor, rate_hz, seed),
            rate_hz,
            k: 0,
        })
    }

    /// The sample rate, Hz.
    pub fn rate_hz(&self) -> f64 {
        self.rate_hz
    }

    /// The motion being sampled.
    pub fn trajectory(&self) -> &T {
        &self.trajectory
    }

    /// The next sample (the iterator never ends).
    pub fn next_sample(&mut self) -> ImuSample {
        let t = self.k as f64 / self.rate_hz;
        self.k += 1;
        let st = self.trajectory.state_at(t);
        let q = st.q_body_to_world;
        let w = st.omega_body_rad_s;
        let (f, a) = match st.linear {
            LinearMotion::WorldAccel(a) => (q.inverse_transform_vector(&(a + E_Z * G)), a),
            LinearMotion::SpecificForceBody(f) => (f, q.transform_vector(&f) - E_Z * G),
        };
        let (gyro, accel, dist, bg, ba) = self.sensor.measure(t, &w, &f);
        let q32 = UnitQuaternion::new_normalize(Quaternion::new(
            q.w as f32, q.i as f32, q.j as f32, q.k as f32,
        ));
        let g_body = -q.inverse_transform_vector(&E_Z);
        ImuSample {
            t_s: t,
            q_body_to_world: q32,
            gyro_rad_s: to_f32(&gyro),
            accel_m_s2: to_f32(&accel),
            g_body: Unit::new_normalize(to_f32(&g_body)),
            omega_true_rad_s: to_f32(&w),
            specific_force_true_m_s2: to_f32(&f),
            accel_world_true_m_s2: to_f32(&a),
            accel_disturbance_m_s2: to_f32(&dist),
            gyro_bias_true_rad_s: to_f32(&bg),
            accel_bias_true_m_s2: to_f32(&ba),
        }
    }
}

impl<T: Trajectory> Iterator for ImuSimulator<T> {
    type Item = ImuSample;

    fn next(&mut self) -> Option<ImuSample> {
        Some(self.next_sample())
    }

    fn size_hint(&self) -> (usize, Option<usize>) {
        (usize::MAX, None)
    }
}

impl<T: Trajectory> core::iter::FusedIterator for ImuSimulator<T> {}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;

    const GF: f32 = STANDARD_GRAVITY_M_S2 as f32;

    fn sim(profile: Profile, sensor: SensorModel, rate: f64, seed: u64) -> ImuSimulator {
        ImuSimulator::new(
            SimConfig::new(profile, sensor)
                .with_rate_hz(rate)
                .with_seed(seed),
        )
    }

    fn q64(q: &UnitQuaternion<f32>) -> UnitQuaternion<f64> {
        UnitQuaternion::new_normalize(Quaternion::new(
            q.w as f64, q.i as f64, q.j as f64, q.k as f64,
        ))
    }

    fn tilt_deg(q: &UnitQuaternion<f32>, axis: Vector3<f32>) -> f32 {
        crate::geometry::angle_deg(&q.transform_vector(&axis), &Vector3::z())
    }

    fn bits(s: &ImuSample) -> [u32; 20] {
        let q = s.q_body_to_world;
        [
            s.t_s.to_bits() as u32,
            q.w.to_bits(),
            q.i.to_bits(),
            q.j.to_bits(),
            q.k.to_bits(),
            s.gyro_rad_s.x.to_bits(),
            s.gyro_rad_s.y.to_bits(),
            s.gyro_rad_s.z.to_bits(),
            s.accel_m_s2.x.to_bits(),
            s.accel_m_s2.y.to_bits(),
            s.accel_m_s2.z.to_bits(),
            s.g_body.x.to_bits(),
            s.g_body.y.to_bits(),
            s.g_body.z.to_bits(),
            s.omega_true_rad_s.x.to_bits(),
            s.omega_true_rad_s.y.to_bits(),
            s.omega_true_rad_s.z.to_bits(),
            s.specific_force_true_m_s2.x.to_bits(),
            s.specific_force_true_m_s2.y.to_bits(),
            s.specific_force_true_m_s2.z.to_bits(),
        ]
    }

    const ALL: [Profile; 9] = [
        Profile::Static,
        Profile::Handheld,
        Profile::AnyPose,
        Profile::Walking,
        Profile::MavHover,
        Profile::MavCruise,
        Profile::Fpv,
        Profile::Mixed,
        Profile::Bursts(BurstConfig {
            first_s: 0.5,
            period_s: 2.0,
            duration_s: 0.5,
            peak_m_s2: 4.0,
        }),
    ];

    #[test]
    fn magnus_step_matches_fine_integration() {
        // Rate varying linearly with a changing axis: compare one Magnus step with 4096
        // midpoint substeps of the same linear rate.
        let w0 = Vector3::new(3.0, -1.0, 2.0);
        let h = 0.01;
        let w1 = w0 + Vector3::new(-200.0, 300.0, 100.0) * h;
        let q1 = exp_rv(&magnus_step(&w0, &w1, h));
        let n = 4096;
        let mut q = UnitQuaternion::identity();
        for i in 0..n {
            let tau = (i as f64 + 0.5) / n as f64;
            q *= exp_rv(&((w0 + (w1 - w0) * tau) * (h / n as f64)));
        }
        let err = q.angle_to(&q1);
        // Without the commutator term the error would be |w0×w1| h²/12 ≈ 1e-4; the Magnus
        // step's is O(h⁵) (1.9e-7 here, 6e-9 at h/2).
        let naive = exp_rv(&((w0 + w1) * (0.5 * h)));
        assert!(q.angle_to(&naive) > 5e-5);
        assert!(err < 3e-7, "magnus error {err}");
        // Log/exp round trip, including near π.
        for v in [
            Vector3::new(0.1, -0.2, 0.3),
            Vector3::new(0.0, 3.1, 0.0),
            Vector3::new(1e-12, 0.0, 0.0),
        ] {
            assert!((log_rq(&exp_rv(&v)) - v).norm() < 1e-9);
        }
    }

    #[test]
    fn rng_is_deterministic_and_gaussian() {
        let mut a = SimRng::new(42, 1);
        let mut b = SimRng::new(42, 1);
        let mut c = SimRng::new(42, 2);
        let mut differ = false;
        for _ in 0..100 {
            let x = a.next_u64();
            assert_eq!(x, b.next_u64());
            differ |= x != c.next_u64();
        }
        assert!(differ);
        let n = 20000;
        let (mut m, mut m2) = (0.0, 0.0);
        for _ in 0..n {
            let z = a.gaussian();
            m += z;
            m2 += z * z;
        }
        m /= n as f64;
        let var = m2 / n as f64 - m * m;
        assert!(
            m.abs() < 0.03 && (var - 1.0).abs() < 0.05,
            "mean {m} var {var}"
        );
    }

    #[test]
    fn profile_names_round_trip() {
        for name in Profile::NAMES {
            let p = Profile::from_name(name).unwrap();
            assert_eq!(p.name(), name);
        }
        assert_eq!(Profile::from_name("MAV_Hover"), Some(Profile::MavHover));
        assert_eq!(Profile::from_name("FPV"), Some(Profile::Fpv));
        assert_eq!(Profile::from_name("hover"), None);
        assert_eq!(Profile::from_name(""), None);
    }

    #[test]
    fn same_seed_same_stream_different_seed_different_stream() {
        for p in [Profile::Mixed, Profile::Fpv] {
            let a: [u32; 20] = sim(p, SensorModel::phone(), 100.0, 5)
                .nth(1000)
                .map(|s| bits(&s))
                .unwrap();
            let mut s1 = sim(p, SensorModel::phone(), 100.0, 5);
            let mut s2 = sim(p, SensorModel::phone(), 100.0, 5);
            let mut s3 = sim(p, SensorModel::phone(), 100.0, 6);
            let mut differ = 0;
            for _ in 0..1000 {
                let (x, y, z) = (s1.next_sample(), s2.next_sample(), s3.next_sample());
                assert_eq!(bits(&x), bits(&y));
                differ += (bits(&x) != bits(&z)) as usize;
            }
            assert_eq!(bits(&s1.next_sample()), a);
            assert!(differ > 950, "{p:?}: only {differ} samples differ");
        }
    }

    #[test]
    fn sensor_model_does_not_change_the_motion() {
        let a = sim(Profile::Handheld, SensorModel::ideal(), 100.0, 3)
            .nth(700)
            .unwrap();
        let b = sim(
            Profile::Handheld,
            SensorModel::mav().with_impacts(2.0, 20.0, 0.05),
            100.0,
            3,
        )
        .nth(700)
        .unwrap();
        assert_eq!(a.q_body_to_world, b.q_body_to_world);
        assert_eq!(a.omega_true_rad_s, b.omega_true_rad_s);
        assert_ne!(a.accel_m_s2, b.accel_m_s2);
    }

    #[test]
    fn static_reads_gravity_and_bias() {
        let bias = Vector3::new(0.02, -0.01, 0.015);
        let sensor = SensorModel::ideal().with_gyro_bias_rad_s(bias);
        for s in sim(Profile::Static, sensor, 100.0, 1).take(200) {
            assert_eq!(s.gyro_rad_s, bias);
            assert_eq!(s.accel_m_s2, Vector3::new(0.0, 0.0, GF));
            assert_eq!(s.g_body.into_inner(), Vector3::new(0.0, 0.0, -1.0));
            assert_eq!(s.q_body_to_world, UnitQuaternion::identity());
        }
        // Tilted, noisy: |accel| ≈ g, mean gyro ≈ bias, gravity label = −accel direction.
        let q0 = UnitQuaternion::from_euler_angles(0.4f32, -1.2, 2.0);
        let cfg = SimConfig::new(Profile::Static, SensorModel::phone())
            .with_initial_orientation(q0)
            .with_seed(9);
        let n = 2000;
        let (mut gm, mut am) = (Vector3::<f32>::zeros(), 0.0f32);
        for s in ImuSimulator::new(cfg).take(n) {
            assert!(s.q_body_to_world.angle_to(&q0) < 1e-6);
            assert!((s.accel_m_s2.norm() - GF).abs() < 0.25);
            assert!(crate::geometry::angle_deg(&-s.accel_m_s2, &s.g_body) < 2.0);
            gm += s.gyro_rad_s;
            am += s.accel_m_s2.norm();
        }
        gm /= n as f32;
        am /= n as f32;
        let b = SensorModel::phone().gyro_bias_rad_s;
        assert!((gm - b).norm() < 1e-3, "mean gyro {gm:?} vs bias {b:?}");
        assert!((am - GF).abs() < 0.1);
    }

    #[test]
    fn white_noise_has_the_documented_std() {
        let mut sensor = SensorModel::ideal();
        sensor.gyro_noise_density_rad_s_sqrt_hz = 1e-3;
        sensor.accel_noise_density_m_s2_sqrt_hz = 2e-3;
        let rate = 400.0;
        let n = 4000;
        let (mut g2, mut a2) = (0.0f64, 0.0f64);
        for s in sim(Profile::Static, sensor, rate, 2).take(n) {
            g2 += (s.gyro_rad_s.x as f64).powi(2);
            a2 += (s.accel_m_s2.y as f64).powi(2);
        }
        let gs = libm::sqrt(g2 / n as f64);
        let as_ = libm::sqrt(a2 / n as f64);
        assert!((gs / (1e-3 * 20.0) - 1.0).abs() < 0.06, "gyro std {gs}");
        assert!((as_ / (2e-3 * 20.0) - 1.0).abs() < 0.06, "accel std {as_}");
    }

    #[test]
    fn bias_random_walk_grows_like_sqrt_time() {
        let mut sensor = SensorModel::ideal();
        sensor.gyro_bias_random_walk_rad_s2_sqrt_hz = 1e-3;
        // After T seconds each axis has std 1e-3·√T; average the squared drift over seeds.
        let (t_end, rate, seeds) = (4.0, 25.0, 40);
        let mut m2 = 0.0f64;
        for seed in 0..seeds {
            let s = sim(Profile::Static, sensor, rate, seed)
                .nth((t_end * rate) as usize)
                .unwrap();
            m2 += s.gyro_bias_true_rad_s.norm_squared() as f64 / 3.0;
            assert_eq!(s.gyro_rad_s, s.gyro_bias_true_rad_s);
        }
        let std = libm::sqrt(m2 / seeds as f64);
        let want = 1e-3 * libm::sqrt(t_end);
        assert!((std / want - 1.0).abs() < 0.3, "rw std {std} want {want}");
    }

    #[test]
    fn scale_misalignment_and_saturation() {
        let mut sensor = SensorModel::ideal();
        sensor.accel_scale_factor_error = Vector3::new(0.0, 0.0, 0.01);
        sensor.accel_misalignment[(0, 2)] = 0.002;
        let s = sim(Profile::Static, sensor, 100.0, 0).next().unwrap();
        assert!((s.accel_m_s2 - Vector3::new(0.002 * GF, 0.0, 1.01 * GF)).norm() < 1e-5);
        sensor.accel_range_m_s2 = 5.0;
        sensor.gyro_range_rad_s = 1.0;
        let mut max_true = 0.0f32;
        for s in sim(Profile::Handheld, sensor, 100.0, 4).take(3000) {
            assert!(s.accel_m_s2.amax() <= 5.0 && s.gyro_rad_s.amax() <= 1.0);
            max_true = max_true.max(s.omega_true_rad_s.amax());
        }
        assert!(max_true > 1.0);
    }

    #[test]
    fn vibration_and_impacts_disturb_the_accelerometer_only() {
        let sensor = SensorModel::ideal()
            .with_vibration(2.0, 37.0)
            .with_impacts(1.0, 30.0, 0.02);
        let mut peak = 0.0f32;
        for s in sim(Profile::Static, sensor, 500.0, 8).take(5000) {
            assert_eq!(s.gyro_rad_s, Vector3::zeros());
            assert!(
                (s.accel_m_s2 - s.specific_force_true_m_s2 - s.accel_disturbance_m_s2).norm()
                    < 1e-4
            );
            peak = peak.max(s.accel_disturbance_m_s2.norm());
        }
        assert!(peak > 16.0, "impacts must show: {peak}");
    }

    #[test]
    fn specific_force_is_consistent_with_world_acceleration() {
        for p in ALL {
            for s in sim(p, SensorModel::ideal(), 100.0, 11).take(800) {
                let r = s.q_body_to_world;
                let f = r.inverse_transform_vector(&(s.accel_world_true_m_s2 + Vector3::z() * GF));
                let tol = 1e-5 * (1.0 + s.specific_force_true_m_s2.norm());
                assert!(
                    (f - s.specific_force_true_m_s2).norm() < tol,
                    "{p:?} at {}",
                    s.t_s
                );
                assert_eq!(s.accel_m_s2, s.specific_force_true_m_s2);
                assert_eq!(s.gyro_rad_s, s.omega_true_rad_s);
                let g = crate::geometry::gravity_in_body(&r);
                assert!((g.into_inner() - s.g_body.into_inner()).norm() < 1e-5);
            }
        }
    }

    /// Classical RK4 on `q̇ = ½ q ⊗ (0, ω)`, `ω` linear from `w0` to `w1` over `h`, in `n`
    /// substeps: an integrator independent of the simulator's Magnus step.
    fn rk4_step(
        q: &UnitQuaternion<f64>,
        w0: &Vector3<f64>,
        w1: &Vector3<f64>,
        h: f64,
        n: usize,
    ) -> UnitQuaternion<f64> {
        let f = |q: &Quaternion<f64>, tau: f64| {
            let w = w0 + (w1 - w0) * tau;
            q * Quaternion::new(0.0, w.x, w.y, w.z) * 0.5
        };
        let mut y = *q.quaternion();
        let hs = h / n as f64;
        for i in 0..n {
            let (t0, tm, t1) = (
                i as f64 / n as f64,
                (i as f64 + 0.5) / n as f64,
                (i + 1) as f64 / n as f64,
            );
            let k1 = f(&y, t0);
            let k2 = f(&(y + k1 * (0.5 * hs)), tm);
            let k3 = f(&(y + k2 * (0.5 * hs)), tm);
            let k4 = f(&(y + k3 * hs), t1);
            y += (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (hs / 6.0);
        }
        UnitQuaternion::new_normalize(y)
    }

    #[test]
    fn integrating_true_rates_reproduces_the_orientation() {
        // 10 s: integrate the sampled true rates independently (RK4, 4 substeps per sample, of
        // the linearly interpolated rate) and compare with the true orientation.
        for p in [
            Profile::Handheld,
            Profile::AnyPose,
            Profile::Walking,
            Profile::Fpv,
            Profile::MavCruise,
        ] {
            let rate = 100.0;
            let mut it = sim(p, SensorModel::ideal(), rate, 21);
            let first = it.next_sample();
            let mut q = q64(&first.q_body_to_world);
            let mut w_prev = to_f64(&first.omega_true_rad_s);
            let mut worst = 0.0f64;
            let mut turned = 0.0;
            for _ in 0..(10.0 * rate) as usize {
                let s = it.next_sample();
                let w = to_f64(&s.omega_true_rad_s);
                q = rk4_step(&q, &w_prev, &w, 1.0 / rate, 4);
                turned += w.norm() / rate;
                w_prev = w;
                worst = worst.max(q.angle_to(&q64(&s.q_body_to_world)));
            }
            let min_turn = if p == Profile::MavCruise { 0.2 } else { 2.0 };
            assert!(turned > min_turn, "{p:?} barely moved: {turned} rad");
            assert!(
                worst < 1e-6,
                "{p:?}: orientation drift {worst} rad after {turned} rad"
            );
        }
    }

    #[test]
    fn handheld_visits_large_tilts() {
        let rate = 25.0;
        let n = (240.0 * rate) as usize;
        let mut bins = [0usize; 6]; // body-Z tilt from world up, 30° bins
        let mut y_down = 0usize;
        let mut max_rate = 0.0f32;
        for s in sim(Profile::Handheld, SensorModel::phone(), rate, 13).take(n) {
            let tz = tilt_deg(&s.q_body_to_world, Vector3::z());
            bins[((tz / 30.0) as usize).min(5)] += 1;
            y_down += (tilt_deg(&s.q_body_to_world, Vector3::y()) > 135.0) as usize;
            max_rate = max_rate.max(s.omega_true_rad_s.norm());
            assert!(s.specific_force_true_m_s2.norm() < 4.0 * GF);
        }
        for (i, b) in bins.iter().enumerate() {
            assert!(*b as f32 > 0.02 * n as f32, "tilt bin {i}: {bins:?}");
        }
        assert!(
            y_down as f32 > 0.03 * n as f32,
            "upside-down holds: {y_down}"
        );
        assert!(max_rate > 5.0 && max_rate < 20.0, "flicks: {max_rate}");
    }

    #[test]
    fn any_pose_holds_cover_the_sphere_uniformly() {
        // Under the Haar measure the cosine of the angle between any body axis and world up is
        // uniform on [-1, 1]: count it in four bins for body Z (the camera axis) and body Y
        // (the image's up), over 20 minutes (~300 holds). Handheld, for contrast, points its
        // long axis steeply down (cos < -0.5) about half as often.
        let rate = 25.0;
        let n = (1200.0 * rate) as usize;
        let bins = |p: Profile| {
            let mut z = [0usize; 4];
            let mut y = [0usize; 4];
            for s in sim(p, SensorModel::phone(), rate, 31).take(n) {
                for (axis, b) in [(Vector3::z(), &mut z), (Vector3::y(), &mut y)] {
                    let c = libm::cosf(tilt_deg(&s.q_body_to_world, axis).to_radians());
                    b[(((c + 1.0) * 2.0) as usize).min(3)] += 1;
                }
            }
            (z, y)
        };
        let (z, y) = bins(Profile::AnyPose);
        for b in z.iter().chain(y.iter()) {
            let f = *b as f32 / n as f32;
            assert!((0.17..0.33).contains(&f), "cos bins: Z {z:?}, Y {y:?}");
        }
        let (_, y_hand) = bins(Profile::Handheld);
        assert!(
            y_hand[0] * 3 < y[0] * 2,
            "handheld points down {y_hand:?} vs any-pose {y:?}"
        );
    }

    #[test]
    fn walking_shows_step_impacts() {
        let rate = 100.0;
        let (mut steps, mut armed) = (0, true);
        let mut tilt_sum = 0.0;
        let n = (20.0 * rate) as usize;
        for s in sim(Profile::Walking, SensorModel::ideal(), rate, 17).take(n) {
            let a = s.accel_m_s2.norm();
            if armed && a > GF + 3.0 {
                steps += 1;
                armed = false;
            } else if a < GF {
                armed = true;
            }
            tilt_sum += tilt_deg(&s.q_body_to_world, Vector3::y());
        }
        assert!((30..=45).contains(&steps), "{steps} steps in 20 s");
        let mean_tilt = tilt_sum / n as f32;
        assert!(
            mean_tilt > 15.0 && mean_tilt < 85.0,
            "reading pose: {mean_tilt}"
        );
    }

    #[test]
    fn multirotor_accelerometer_sees_thrust_not_gravity() {
        for (p, min_dev) in [(Profile::MavHover, 0.3f32), (Profile::MavCruise, 3.0)] {
            let mut max_tilt = 0.0f32;
            let mut max_dev = 0.0f32;
            for s in sim(p, SensorModel::ideal(), 50.0, 23).take(3000) {
                let f = s.specific_force_true_m_s2;
                assert!(f.z > 0.5 * GF && f.xy().norm() < 0.3 * f.z, "{p:?}: {f:?}");
                max_tilt = max_tilt.max(tilt_deg(&s.q_body_to_world, Vector3::z()));
                max_dev = max_dev.max(crate::geometry::angle_deg(&f, &-s.g_body.into_inner()));
            }
            match p {
                Profile::MavHover => assert!(max_tilt < 10.0, "hover tilt {max_tilt}"),
                _ => assert!(max_tilt > 5.0 && max_tilt < 40.0, "cruise tilt {max_tilt}"),
            }
            assert!(
                max_dev > min_dev,
                "{p:?}: accel direction never left gravity: {max_dev}"
            );
        }
    }

    #[test]
    fn fpv_sustains_high_thrust_and_rates() {
        let rate = 100.0;
        let n = (60.0 * rate) as usize;
        let (mut sum, mut max_w, mut flipped) = (0.0f32, 0.0f32, false);
        for s in sim(Profile::Fpv, SensorModel::mav(), rate, 31).take(n) {
            sum += s.specific_force_true_m_s2.norm();
            max_w = max_w.max(s.omega_true_rad_s.norm());
            flipped |= tilt_deg(&s.q_body_to_world, Vector3::z()) > 150.0;
        }
        let mean_g = sum / n as f32 / GF;
        assert!(mean_g > 1.5, "mean specific force {mean_g} g");
        assert!(max_w > 10.0 && max_w < 16.0, "max rate {max_w}");
        assert!(flipped);
    }

    #[test]
    fn bursts_are_pure_translation() {
        let b = BurstConfig {
            first_s: 1.0,
            period_s: 3.0,
            duration_s: 0.8,
            peak_m_s2: 6.0,
        };
        let (mut inside, mut peak) = (0, 0.0f32);
        for s in sim(Profile::Bursts(b), SensorModel::ideal(), 100.0, 2).take(1000) {
            assert_eq!(s.gyro_rad_s, Vector3::zeros());
            assert_eq!(s.g_body.into_inner(), Vector3::new(0.0, 0.0, -1.0));
            let a = s.accel_world_true_m_s2.norm();
            let tau = (s.t_s - 1.0).rem_euclid(3.0);
            if s.t_s < 1.0 || tau > 0.8 + 1e-9 {
                assert!(a < 1e-6, "no burst at {}", s.t_s);
            } else if a > 1.0 {
                inside += 1;
            }
            peak = peak.max(a);
        }
        assert!(inside > 100 && (peak - 6.0).abs() < 0.05, "{inside} {peak}");
    }

    #[test]
    fn mixed_switches_between_activities() {
        // Over 3 minutes: walking steps, still spells on the table and handheld motion all show.
        let rate = 25.0;
        let (mut still, mut hard) = (0, 0);
        for s in sim(Profile::Mixed, SensorModel::ideal(), rate, 3).take((180.0 * rate) as usize) {
            still += (s.omega_true_rad_s == Vector3::zeros()) as usize;
            hard += (s.specific_force_true_m_s2.norm() > GF + 3.0) as usize;
        }
        assert!(still > 50 && hard > 50, "still {still} hard {hard}");
    }

    #[test]
    fn user_trajectory_with_world_accel_or_specific_force() {
        // Constant spin about world Z at 1 rad/s, circular motion of radius 0.5 m.
        let traj = FnTrajectory(|t: f64| {
            let q = rot_z(t);
            let (s, c) = libm::sincos(t);
            TrajectoryState {
                q_body_to_world: q,
                omega_body_rad_s: body_rate_from_orientation(rot_z, t, 1e-4),
                linear: LinearMotion::WorldAccel(Vector3::new(-0.5 * c, -0.5 * s, 0.0)),
            }
        });
        let sim = ImuSimulator::with_trajectory(traj, SensorModel::ideal(), 50.0, 0).unwrap();
        for s in sim.take(200) {
            assert!((s.gyro_rad_s - Vector3::z()).norm() < 1e-6);
            // Centripetal acceleration is −0.5 along body X (the body spins with the radius).
            assert!(
                (s.accel_m_s2 - Vector3::new(-0.5, 0.0, GF)).norm() < 1e-5,
                "{:?}",
                s.accel_m_s2
            );
        }
        let thrust = FnTrajectory(|_t: f64| TrajectoryState {
            q_body_to_world: UnitQuaternion::identity(),
            omega_body_rad_s: Vector3::zeros(),
            linear: LinearMotion::SpecificForceBody(Vector3::new(0.0, 0.0, 2.0 * G)),
        });
        let s = ImuSimulator::with_trajectory(thrust, SensorModel::ideal(), 50.0, 0)
            .unwrap()
            .next()
            .unwrap();
        assert!((s.accel_world_true_m_s2 - Vector3::new(0.0, 0.0, GF)).norm() < 1e-5);
        assert!((s.accel_m_s2.z - 2.0 * GF).abs() < 1e-5);
    }

    #[test]
    fn invalid_configs_are_refused() {
        let base = SimConfig::new(Profile::Static, SensorModel::phone());
        assert_eq!(
            ImuSimulator::try_new(base.with_rate_hz(0.0)).err(),
            Some(SimConfigError::InvalidRate)
        );
        assert_eq!(
            ImuSimulator::try_new(base.with_rate_hz(f64::NAN)).err(),
            Some(SimConfigError::InvalidRate)
        );
        let mut bad = SensorModel::phone();
        bad.accel_noise_density_m_s2_sqrt_hz = -1.0;
        assert!(matches!(
            ImuSimulator::try_new(SimConfig::new(Profile::Static, bad)),
            Err(SimConfigError::InvalidSensorModel(
                "accel_noise_density_m_s2_sqrt_hz"
            ))
        ));
        let b = BurstConfig {
            period_s: 0.5,
            ..BurstConfig::default()
        };
        assert_eq!(
            ImuSimulator::try_new(SimConfig::new(Profile::Bursts(b), SensorModel::ideal())).err(),
            Some(SimConfigError::InvalidBursts)
        );
        let nan_q = UnitQuaternion::new_unchecked(Quaternion::new(f32::NAN, 0.0, 0.0, 0.0));
        assert_eq!(
            ImuSimulator::try_new(base.with_initial_orientation(nan_q)).err(),
            Some(SimConfigError::InvalidOrientation)
        );
        assert!(
            ImuSimulator::with_trajectory(
                FnTrajectory(|_t: f64| unreachable!()),
                SensorModel::ideal(),
                -1.0,
                0
            )
            .is_err()
        );
    }

    #[test]
    fn state_is_small() {
        assert!(
            core::mem::size_of::<ImuSimulator>() < 2048,
            "{}",
            core::mem::size_of::<ImuSimulator>()
        );
        assert!(core::mem::size_of::<ImuSample>() <= 160);
    }
}
