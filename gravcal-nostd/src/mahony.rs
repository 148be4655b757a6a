//! The Mahony explicit complementary filter (Mahony, Hamel, Pflimlin, "Nonlinear complementary
//! filters on the special orthogonal group", IEEE TAC 2008), as the GravCal paper uses it for its
//! IMU gravity prior (section 3.3), with the acceleration rejection of x-io Fusion on top.
//!
//! State: a unit quaternion `q` (IMU body → Z-up world) and a gyro-bias estimate `b̂`. Per sample,
//! with `v̂ = Rᵀ e_z` the estimated up direction in the body frame and `v = a/|a|` the measured one
//! (an accelerometer at rest reads +g on the up axis):
//!
//! ```text
//! ω_mes = v × v̂                       (the attitude error, rad)
//! ḃ̂    = −k_I ω_mes                   (integral action: bias estimate)
//! q̇    = ½ q ⊗ (ω_gyro − b̂ + k_P ω_mes)
//! ```
//!
//! integrated with a first-order step and renormalisation at each sample's own `dt`.
//!
//! Beyond the paper:
//! - **Initialisation**: `q` is set from the first valid accelerometer sample (yaw 0), then for
//!   `init_period_s` the proportional gain ramps down from `init_kp` to `kp` so a wrong start
//!   converges in a fraction of a second (flag `initialising`).
//! - **Acceleration rejection** (x-io Fusion): when the measured direction disagrees with the
//!   estimate by more than `accel_rejection_deg`, the accelerometer is ignored for that sample
//!   (flag `accel_ignored`) and only the gyro propagates. A recovery trigger counts rejected
//!   time up and accepted time down nine times faster (as Fusion does); when it reaches
//!   `recovery_timeout_s` the filter assumes its own estimate is the wrong one and uses the
//!   accelerometer whatever it says until the trigger has drained (flag `recovering`).
//!
//! Robustness: every sample is validated before it can touch the state. A non-finite, zero-norm
//! or out-of-range sample, or a `dt` that is not in `(0, max_dt_s]`, returns a [`SampleError`] and
//! leaves the state exactly as it was, so the state can never become NaN.
//!
//! Settings were tuned on real data; see [`MahonySettings`] for the values and why.

use nalgebra::{Quaternion, Unit, UnitQuaternion, Vector3};

use crate::geometry::{UnitVec3, Vec3};
use crate::math::sqrtf;

/// `x` limited to `[lo, hi]`. On 32-bit Arm (the Cortex-M4F's FPU has no min/max instruction,
/// so `f32::clamp` becomes `fminf`/`fmaxf` library calls) with plain comparisons; elsewhere with
/// `f32::clamp`, which compiled to fewer instructions on x86-64 (valgrind: 276 against 296 per
/// update). Inputs here are validated finite, so both give the same bits.
#[inline(always)]
fn clamp(x: f32, lo: f32, hi: f32) -> f32 {
    #[cfg(target_arch = "arm")]
    {
        if x < lo {
            lo
        } else if x > hi {
            hi
        } else {
            x
        }
    }
    #[cfg(not(target_arch = "arm"))]
    {
        x.clamp(lo, hi)
    }
}

/// Standard gravity, m/s².
pub const STANDARD_GRAVITY: f32 = 9.80665;

/// Filter settings. All rates in rad/s, angles in degrees, times in seconds.
///
/// | setting | default | why |
/// |---|---|---|
/// | `kp` | 0.5 | chosen by `gravcal tune-prior` on real validation trials (BROAD 02, 07, 10, 24; Tyrex AR, texting, phoning, front pocket of both iPhones; README "Choosing the defaults"): 0.25 drifts with the phone gyros, 2 follows linear acceleration |
/// | `ki` | 0.1 | same search; the bias loop's slow pole is ≈ `ki/kp` = 0.2 s⁻¹ with damping ≈ 0.8, so a constant bias is learnt in well under a minute |
/// | `accel_rejection_deg` | 0 (off) | on the validation trials rejection at 20° or 40° changed the error by < 0.01°, so the simpler filter is the default; turn it on (20° is a good value) for vehicles with sustained accelerations (see the burst test) |
/// | `rejection_lpf_s` | 0.2 | the rejection test looks at the accelerometer direction low-passed in the world frame, so vibration (BROAD trial 27) and impacts do not starve the filter of its correction |
/// | `recovery_timeout_s` | 5 | after 5 s (net) of continuous disagreement the estimate is more likely wrong than the accelerometer |
/// | `init_period_s` | 1 | with `init_kp` = 10 the start converges within a second |
/// | `init_kp` | 10 | |
/// | `gravity_m_s2` | 9.80665 | only used for the non-gravity ratio |
/// | `max_gyro_rad_s` | 70 | 4000 °/s, the largest range of common MEMS gyros; anything larger is a corrupt sample |
/// | `max_accel_m_s2` | 2000 | about 200 g (high-g parts); anything larger is a corrupt sample |
/// | `min_accel_m_s2` | 0.01 | below this (free fall, a zeroed sample) the accelerometer has no direction |
/// | `max_dt_s` | 1 | a longer gap cannot be bridged by one integration step |
/// | `max_bias_rad_s` | 0.2 | anti-windup: no healthy MEMS gyro has a larger bias (≈ 11 °/s) |
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MahonySettings {
    /// Proportional gain `k_P`, rad/s per rad of attitude error.
    pub kp: f32,
    /// Integral gain `k_I`, rad/s² per rad of attitude error; 0 disables bias estimation.
    pub ki: f32,
    /// Acceleration-rejection threshold in degrees; 0 disables rejection.
    pub accel_rejection_deg: f32,
    /// Time constant of the low-pass filter on the world-frame accelerometer direction that the
    /// rejection test looks at, seconds; 0 tests each raw sample.
    pub rejection_lpf_s: f32,
    /// Net time of rejection after which the filter trusts the accelerometer again, seconds.
    pub recovery_timeout_s: f32,
    /// Length of the high-gain start, seconds; 0 disables it.
    pub init_period_s: f32,
    /// Proportional gain at the very start of the initialisation ramp.
    pub init_kp: f32,
    /// Gravity magnitude for the non-gravity ratio, m/s².
    pub gravity_m_s2: f32,
    /// Largest plausible gyro magnitude, rad/s.
    pub max_gyro_rad_s: f32,
    /// Largest plausible accelerometer magnitude, m/s².
    pub max_accel_m_s2: f32,
    /// Smallest accelerometer magnitude that still has a direction, m/s².
    pub min_accel_m_s2: f32,
    /// Largest accepted time step, seconds.
    pub max_dt_s: f32,
    /// Bound on each component of the bias estimate, rad/s.
    pub max_bias_rad_s: f32,
}

impl Default for MahonySettings {
    fn default() -> Self {
        Self {
            kp: 0.5,
            ki: 0.1,
            accel_rejection_deg: 0.0,
            rejection_lpf_s: 0.2,
            recovery_timeout_s: 5.0,
            init_period_s: 1.0,
            init_kp: 10.0,
            gravity_m_s2: STANDARD_GRAVITY,
            max_gyro_rad_s: 70.0,
            max_accel_m_s2: 2000.0,
            min_accel_m_s2: 0.01,
            max_dt_s: 1.0,
            max_bias_rad_s: 0.2,
        }
    }
}

/// Why a sample was rejected. The filter state is unchanged after any of these.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SampleError {
    /// A gyro component is NaN or infinite.
    NonFiniteGyro,
    /// An accelerometer component is NaN or infinite.
    NonFiniteAccel,
    /// The accelerometer magnitude is below `min_accel_m_s2`: no direction to correct with.
    ZeroNormAccel,
    /// The gyro magnitude exceeds `max_gyro_rad_s`.
    GyroOutOfRange,
    /// The accelerometer magnitude exceeds `max_accel_m_s2`.
    AccelOutOfRange,
    /// `dt` is NaN, ≤ 0 or above `max_dt_s`.
    BadDt,
    /// The settings themselves are invalid (non-finite or negative gains, ...).
    BadSettings,
    /// A state given to [`Mahony::set_state`] is not finite, not a rotation, or has a bias
    /// component beyond `max_bias_rad_s`.
    BadState,
}

impl core::fmt::Display for SampleError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            Self::NonFiniteGyro => "gyro sample is not finite",
            Self::NonFiniteAccel => "accelerometer sample is not finite",
            Self::ZeroNormAccel => "accelerometer sample has (near) zero norm",
            Self::GyroOutOfRange => "gyro magnitude above the plausible range",
            Self::AccelOutOfRange => "accelerometer magnitude above the plausible range",
            Self::BadDt => "time step is not in (0, max_dt_s]",
            Self::BadSettings => "filter settings are invalid",
            Self::BadState => "state is not finite, not a rotation, or its bias is out of range",
        })
    }
}

impl core::error::Error for SampleError {}

/// What the filter is doing, per update.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct MahonyFlags {
    /// Within the high-gain initialisation period.
    pub initialising: bool,
    /// The accelerometer was ignored in this update (acceleration rejection).
    pub accel_ignored: bool,
    /// Rejection lasted past the timeout: the accelerometer is trusted until it agrees again.
    pub recovering: bool,
}

impl MahonyFlags {
    /// The flags as a bit set: 1 = initialising, 2 = accelerometer ignored, 4 = recovering.
    pub fn bits(&self) -> u8 {
        (self.initialising as u8)
            | ((self.accel_ignored as u8) << 1)
            | ((self.recovering as u8) << 2)
    }
}

/// The filter's answer after one accepted sample.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MahonyOutput {
    /// Orientation estimate, IMU body → Z-up world.
    pub q_body_to_world: UnitQuaternion<f32>,
    /// Gyro-bias estimate, rad/s, body frame.
    pub gyro_bias_rad_s: Vec3,
    /// Non-gravity ratio `r = |a| / g − 1` of this sample (signed).
    pub nongravity_ratio: f32,
    /// What the filter did.
    pub flags: MahonyFlags,
}

impl MahonyOutput {
    /// Every field as raw bits (quaternion w, i, j, k; bias x, y, z; non-gravity ratio;
    /// flags), for bit-for-bit comparisons of two filters (tests, firmware self-checks).
    pub fn to_bits(&self) -> [u32; 9] {
        let q = self.q_body_to_world.quaternion();
        let b = self.gyro_bias_rad_s;
        let f = [q.w, q.i, q.j, q.k, b.x, b.y, b.z, self.nongravity_ratio].map(f32::to_bits);
        [
            f[0],
            f[1],
            f[2],
            f[3],
            f[4],
            f[5],
            f[6],
            f[7],
            self.flags.bits() as u32,
        ]
    }

    /// Gravity direction in the body frame, `g_imu = −v̂_up = −Rᵀ e_z` (unit): the third row of
    /// `R(q)`, negated. Computed on demand rather than in every `update`, because a flight
    /// controller runs the filter at the IMU rate and needs the gravity direction only at the
    /// camera rate (it is 15 of the update's instructions on a Cortex-M4F).
    #[inline]
    pub fn g_body(&self) -> UnitVec3 {
        let q = self.q_body_to_world.quaternion();
        let (qw, qx, qy, qz) = (q.w, q.i, q.j, q.k);
        let up = Vector3::new(
            2.0 * (qx * qz - qw * qy),
            2.0 * (qy * qz + qw * qx),
            qw * qw - qx * qx - qy * qy + qz * qz,
        );
        // The third row of a rotation matrix built from a unit quaternion is unit length to
        // rounding, so no renormalisation is needed.
        Unit::new_unchecked(-up)
    }
}

/// The Mahony filter. `Copy`, about 130 bytes, no allocation.
///
/// Two ways to feed it, with the same arithmetic (one per-sample step, `Config::step`) and
/// therefore the same bits: [`update`](Self::update) per sample, or
/// [`update_batch`](Self::update_batch) per FIFO burst of samples at one rate.
#[derive(Clone, Copy, Debug)]
pub struct Mahony {
    cfg: Config,
    st: State,
}

/// The settings and what [`Mahony::new`] caches from them: read-only while filtering.
#[derive(Clone, Copy, Debug)]
struct Config {
    settings: MahonySettings,
    /// cos of the rejection threshold, cached (`-2` when rejection is off: never rejects).
    cos_reject: f32,
    /// Acceleration rejection is on (`accel_rejection_deg > 0`).
    rejection_on: bool,
    /// Squared bounds and 1/g, cached from the settings for the hot path. `max_g2` is −1 when
    /// the settings are invalid, so the one range test of the step refuses every sample then.
    max_g2: f32,
    max_a2: f32,
    min_a2: f32,
    max_b2: f32,
    inv_gravity: f32,
    /// `settings.validate()` passed.
    settings_ok: bool,
    /// Bias estimation is on (`ki > 0`).
    bias_on: bool,
}

/// What a sample changes. Kept apart from [`Config`] so that the batch path can work on a
/// local copy (in registers) and write it back once per batch.
#[derive(Clone, Copy, Debug, PartialEq)]
struct State {
    /// Quaternion components (w, x, y, z), body → world. Always unit and finite.
    q: [f32; 4],
    bias: [f32; 3],
    initialised: bool,
    /// Time since initialisation, saturates at `init_period_s`.
    t_init_s: f32,
    /// The initialisation ramp is running (`t_init_s < init_period_s`), cached as a flag so the
    /// hot path tests one byte instead of comparing two floats.
    ramping: bool,
    /// Low-passed accelerometer direction in the world frame (for the rejection test only).
    f_world: [f32; 3],
    /// Recovery trigger, s: grows by dt while rejecting, shrinks by 9·dt while accepting.
    rejected_s: f32,
    recovering: bool,
}

/// [`Config::step`] modes: any state, or steady mode (initialised, ramp over, rejection off)
/// with bias estimation on or off.
const GENERAL: u8 = 0;
const STEADY_BIAS: u8 = 1;
const STEADY_NO_BIAS: u8 = 2;

/// What one accepted sample reports beyond the state (the rest of [`MahonyOutput`]).
#[derive(Clone, Copy, Debug)]
struct Step {
    nongravity_ratio: f32,
    accel_ignored: bool,
}

/// One sample of a burst for [`Mahony::update_batch`]: what an IMU FIFO holds per sample
/// (the MPU-6050's FIFO has no timestamps; the batch has one `dt`).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct MahonySample {
    /// Angular velocity, rad/s.
    pub gyro_rad_s: Vec3,
    /// Specific force, m/s².
    pub accel_m_s2: Vec3,
}

/// A rejected sample of a batch: its index in the batch and why ([`SampleError`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BatchError {
    /// Index of the sample in the slice given to [`Mahony::update_batch`].
    pub index: usize,
    /// Why it was rejected (the error [`Mahony::update`] returns for it).
    pub error: SampleError,
}

impl core::fmt::Display for BatchError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "sample {} of the batch: {}", self.index, self.error)
    }
}

impl core::error::Error for BatchError {}

/// What [`Mahony::update_batch`] did with a burst.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MahonyBatch {
    /// The output of the last accepted sample, exactly what [`Mahony::update`] would have
    /// returned for it; `None` when no sample was accepted (an empty batch, or all rejected).
    pub last: Option<MahonyOutput>,
    /// Samples accepted (they changed the state, in order).
    pub accepted: usize,
    /// Samples rejected (each left the state untouched, as a rejected [`Mahony::update`] does).
    pub rejected: usize,
    /// The first rejected sample, if any: its index and reason.
    pub first_rejected: Option<BatchError>,
}

impl MahonyBatch {
    /// `Ok(last)` when no sample was rejected (`Ok(None)` for an empty batch), else `Err` with
    /// the first rejected sample: for callers that treat any corrupt sample in a burst as a
    /// fault (e.g. to reset the FIFO). The samples after it were still used either way.
    pub fn all_accepted(&self) -> Result<Option<MahonyOutput>, BatchError> {
        match self.first_rejected {
            Some(e) => Err(e),
            None => Ok(self.last),
        }
    }
}

/// The rejected samples of a batch so far: a value, so that the batch loop keeps it in
/// registers.
#[derive(Clone, Copy, Debug, Default)]
struct Rejections {
    count: usize,
    first: Option<BatchError>,
}

impl Rejections {
    #[inline(always)]
    fn note(&mut self, index: usize, error: SampleError) {
        self.count += 1;
        if self.first.is_none() {
            self.first = Some(BatchError { index, error });
        }
    }

    /// A batch with an invalid `dt`: every sample is rejected, each for the reason `update`
    /// would give it.
    #[cold]
    #[inline(never)]
    fn all(cfg: &Config, samples: &[MahonySample]) -> Self {
        let mut rej = Self::default();
        for (index, s) in samples.iter().enumerate() {
            rej.note(index, cfg.classify(&s.gyro_rad_s, &s.accel_m_s2));
        }
        rej
    }

    #[inline(always)]
    fn report(self, n: usize, last: Option<MahonyOutput>) -> MahonyBatch {
        MahonyBatch {
            last,
            accepted: n - self.count,
            rejected: self.count,
            first_rejected: self.first,
        }
    }
}

impl Default for Mahony {
    fn default() -> Self {
        Self::new(MahonySettings::default())
    }
}

impl Mahony {
    /// A filter with `settings`; it initialises itself from the first valid sample.
    ///
    /// Invalid settings (non-finite or negative values) make every update return
    /// [`SampleError::BadSettings`]; check them up front with [`MahonySettings::validate`].
    pub fn new(settings: MahonySettings) -> Self {
        let cos_reject = if settings.accel_rejection_deg > 0.0 {
            libm::cosf(settings.accel_rejection_deg.to_radians())
        } else {
            -2.0
        };
        let settings_ok = settings.validate().is_ok();
        Self {
            cfg: Config {
                settings,
                cos_reject,
                rejection_on: settings.accel_rejection_deg > 0.0,
                max_g2: if settings_ok {
                    settings.max_gyro_rad_s * settings.max_gyro_rad_s
                } else {
                    -1.0
                },
                max_a2: settings.max_accel_m_s2 * settings.max_accel_m_s2,
                min_a2: settings.min_accel_m_s2 * settings.min_accel_m_s2,
                max_b2: settings.max_bias_rad_s * settings.max_bias_rad_s,
                inv_gravity: 1.0 / settings.gravity_m_s2,
                settings_ok,
                bias_on: settings.ki > 0.0,
            },
            st: State {
                q: [1.0, 0.0, 0.0, 0.0],
                bias: [0.0; 3],
                initialised: false,
                t_init_s: 0.0,
                ramping: false,
                f_world: [0.0, 0.0, 1.0],
                rejected_s: 0.0,
                recovering: false,
            },
        }
    }

    /// The settings in use.
    pub fn settings(&self) -> &MahonySettings {
        &self.cfg.settings
    }

    /// Forgets the state; the next valid sample initialises the filter again.
    pub fn reset(&mut self) {
        *self = Self::new(self.cfg.settings);
    }

    /// Whether a valid sample has initialised the filter.
    pub fn is_initialised(&self) -> bool {
        self.st.initialised
    }

    /// Current orientation estimate, body → world.
    pub fn quaternion(&self) -> UnitQuaternion<f32> {
        self.st.quaternion()
    }

    /// Current gyro-bias estimate, rad/s.
    pub fn gyro_bias(&self) -> Vec3 {
        self.st.gyro_bias()
    }

    /// Starts from a known orientation and bias instead of the first accelerometer sample
    /// (skips the initialisation ramp). Rejected ([`SampleError::BadState`], state unchanged)
    /// if not finite, if the quaternion is far from unit, or if a bias component exceeds
    /// `max_bias_rad_s` (the bound `update` keeps the bias in: a larger one could overflow the
    /// integration).
    pub fn set_state(
        &mut self,
        q_body_to_world: &UnitQuaternion<f32>,
        gyro_bias_rad_s: &Vec3,
    ) -> Result<(), SampleError> {
        let q = [
            q_body_to_world.w,
            q_body_to_world.i,
            q_body_to_world.j,
            q_body_to_world.k,
        ];
        let n = sqrtf(q.iter().map(|v| v * v).sum::<f32>());
        let bmax = self.cfg.settings.max_bias_rad_s;
        if !n.is_finite()
            || n < 0.5
            || gyro_bias_rad_s
                .iter()
                .any(|v| !v.is_finite() || v.abs() > bmax)
        {
            return Err(SampleError::BadState);
        }
        let st = &mut self.st;
        st.q = q.map(|v| v / n);
        st.bias = [gyro_bias_rad_s.x, gyro_bias_rad_s.y, gyro_bias_rad_s.z];
        st.initialised = true;
        st.t_init_s = self.cfg.settings.init_period_s;
        st.ramping = false;
        st.f_world = [0.0, 0.0, 1.0];
        st.rejected_s = 0.0;
        st.recovering = false;
        Ok(())
    }

    /// One filter step with a gyro sample (rad/s), an accelerometer sample (specific force,
    /// m/s²) and the time since the previous sample (s).
    ///
    /// The first accepted sample initialises the orientation from the accelerometer (its `dt` is
    /// not integrated). On `Err` the state is untouched.
    pub fn update(
        &mut self,
        gyro_rad_s: &Vec3,
        accel_m_s2: &Vec3,
        dt_s: f32,
    ) -> Result<MahonyOutput, SampleError> {
        // One general step (a steady-mode dispatch here, as in `update_batch`, measured 10
        // instructions slower on the Cortex-M4F: both copies then share one register budget).
        let (cfg, st) = (&self.cfg, &mut self.st);
        let step = cfg.step::<GENERAL>(st, gyro_rad_s, accel_m_s2, dt_s, cfg.dt_ok(dt_s))?;
        Ok(st.output(step))
    }

    /// A burst of samples taken `dt_s` apart (an IMU FIFO read at a fixed output data rate),
    /// in order; `dt_s` is also the step of the first sample from the previous one.
    ///
    /// **Same bits as [`update`](Self::update) per sample**: afterwards the state is exactly
    /// what `for s in samples { let _ = f.update(&s.gyro_rad_s, &s.accel_m_s2, dt_s); }`
    /// leaves, and [`MahonyBatch::last`] is that loop's last `Ok` output. Both run the same
    /// per-sample step; the batch only keeps the state in registers across samples and builds
    /// one output record instead of one per sample, which is what saves instructions.
    ///
    /// A rejected sample (the same [`SampleError`] `update` would give) leaves the state
    /// untouched and the rest of the burst is still used (one bad sample must not throw away a
    /// FIFO); it is counted, and the first one is reported by index. Never panics, never
    /// writes NaN into the state.
    ///
    /// Why only the last output: the attitude controller (100-500 Hz) and the camera-rate
    /// GravCal heads want the newest attitude, and the bias, which the rate loop subtracts
    /// from the raw gyro, changes by at most `ki·dt·π` rad/s per sample. Writing every
    /// sample's record would cost the stores the batch saves. A caller that needs every
    /// sample's output calls `update` per sample (same bits).
    pub fn update_batch(&mut self, samples: &[MahonySample], dt_s: f32) -> MahonyBatch {
        let n = samples.len();
        if !self.cfg.dt_ok(dt_s) {
            let rej = Rejections::all(&self.cfg, samples);
            return rej.report(n, None);
        }
        // The general step, on the state in place, until the filter is in its steady mode
        // (initialised, ramp over, rejection off), which it never leaves: a separate function,
        // so that what it needs (the rejection low-pass, the ramp) is not set up for the
        // steady loop.
        let (mut i, mut last, mut rej) = (0, None, Rejections::default());
        if !self.cfg.is_steady(&self.st) {
            (i, last, rej) = self.batch_until_steady(samples, dt_s);
        }
        if i == n {
            return rej.report(n, last.map(|step| self.st.output(step)));
        }
        // Steady from here on: the loop compiled for bias estimation on or off.
        let (last, rej) = if self.cfg.bias_on {
            self.batch_steady::<STEADY_BIAS>(samples, i, dt_s, rej, last)
        } else {
            self.batch_steady::<STEADY_NO_BIAS>(samples, i, dt_s, rej, last)
        };
        rej.report(n, last)
    }

    /// The rest of a batch from sample `i` on, in steady mode (`MODE`: [`STEADY_BIAS`] or
    /// [`STEADY_NO_BIAS`], as `bias_on`): the same step with the branches that can no longer be
    /// taken removed at compile time, on a local copy of the state that nothing else can see,
    /// so that it stays in registers across samples. Returns the last accepted sample's step.
    #[inline(always)]
    fn batch_steady<const MODE: u8>(
        &mut self,
        samples: &[MahonySample],
        mut i: usize,
        dt_s: f32,
        mut rej: Rejections,
        mut last: Option<Step>,
    ) -> (Option<MahonyOutput>, Rejections) {
        let cfg = &self.cfg;
        let mut st = self.st;
        while i < samples.len() {
            let s = &samples[i];
            match cfg.step::<MODE>(&mut st, &s.gyro_rad_s, &s.accel_m_s2, dt_s, true) {
                Ok(step) => last = Some(step),
                Err(e) => rej.note(i, e),
            }
            i += 1;
        }
        // The steady step changes only q and the bias: write back those.
        debug_assert_eq!(
            State {
                q: st.q,
                bias: st.bias,
                ..self.st
            },
            st
        );
        (self.st.q, self.st.bias) = (st.q, st.bias);
        (last.map(|step| st.output(step)), rej)
    }

    /// The start of a batch while the filter is not in steady mode: general steps on the state
    /// in place until it is (or the batch ends). Returns the index reached, the last accepted
    /// sample's step and the rejections so far.
    #[inline(never)]
    fn batch_until_steady(
        &mut self,
        samples: &[MahonySample],
        dt_s: f32,
    ) -> (usize, Option<Step>, Rejections) {
        let (mut i, mut last, mut rej) = (0, None, Rejections::default());
        while i < samples.len() && !self.cfg.is_steady(&self.st) {
            let s = &samples[i];
            match self
                .cfg
                .step::<GENERAL>(&mut self.st, &s.gyro_rad_s, &s.accel_m_s2, dt_s, true)
            {
                Ok(step) => last = Some(step),
                Err(e) => rej.note(i, e),
            }
            i += 1;
        }
        (i, last, rej)
    }

    /// Propagates with the gyro alone (e.g. in free fall, where the accelerometer reads ~0).
    pub fn update_gyro_only(
        &mut self,
        gyro_rad_s: &Vec3,
        dt_s: f32,
    ) -> Result<MahonyOutput, SampleError> {
        // Reuse the validated path with rejection forced: an "accelerometer" equal to the
        // current up estimate produces zero correction and leaves the bias alone.
        if !self.st.initialised {
            return Err(SampleError::ZeroNormAccel);
        }
        let up = crate::geometry::up_in_body(&self.quaternion()) * self.cfg.settings.gravity_m_s2;
        let saved = self.st;
        let out = self.update(gyro_rad_s, &up, dt_s);
        let st = &mut self.st;
        (
            st.t_init_s,
            st.ramping,
            st.f_world,
            st.rejected_s,
            st.recovering,
        ) = (
            saved.t_init_s,
            saved.ramping,
            saved.f_world,
            saved.rejected_s,
            saved.recovering,
        );
        out.map(|mut o| {
            o.flags.accel_ignored = true;
            // Free fall: |a| = 0, so r = 0/g − 1.
            o.nongravity_ratio = -1.0;
            o
        })
    }
}

impl Config {
    /// The filter step for one sample (`dt_ok`: [`dt_ok`](Self::dt_ok) of `dt_s`, computed
    /// by the caller so a batch tests its one `dt` once): validation, then initialisation or correction and
    /// integration, on `st`. The only copy of the update arithmetic: [`Mahony::update`] runs
    /// it on the filter's state, [`Mahony::update_batch`] on a local copy across a burst.
    /// On `Err`, `st` is untouched.
    ///
    /// `MODE`: [`GENERAL`] for any state; [`STEADY_BIAS`] / [`STEADY_NO_BIAS`] when the
    /// caller has checked [`is_steady`](Self::is_steady) (a state in steady mode stays in it)
    /// and `bias_on` is on / off, so the initialisation, ramp, rejection and bias-flag branches
    /// are compiled out.
    #[inline(always)]
    fn step<const MODE: u8>(
        &self,
        st: &mut State,
        gyro_rad_s: &Vec3,
        accel_m_s2: &Vec3,
        dt_s: f32,
        dt_ok: bool,
    ) -> Result<Step, SampleError> {
        let s = &self.settings;
        let (gx, gy, gz) = (gyro_rad_s.x, gyro_rad_s.y, gyro_rad_s.z);
        let (ax, ay, az) = (accel_m_s2.x, accel_m_s2.y, accel_m_s2.z);
        // Fast path: one comparison per vector accepts every valid sample, because a NaN or
        // infinite component makes the squared norm NaN or infinite, which fails `<=`. Only a
        // rejected sample pays for finding out why (`classify`).
        let g2 = gx * gx + gy * gy + gz * gz;
        let a2 = ax * ax + ay * ay + az * az;
        // `max_g2` < 0 with invalid settings: no sample passes.
        if !(g2 <= self.max_g2 && a2 <= self.max_a2 && a2 >= self.min_a2 && dt_ok) {
            return Err(self.classify(gyro_rad_s, accel_m_s2));
        }
        let inv_a = 1.0 / sqrtf(a2);
        let (vx, vy, vz) = (ax * inv_a, ay * inv_a, az * inv_a);
        let nongravity_ratio = a2 * inv_a * self.inv_gravity - 1.0;

        let steady = MODE != GENERAL;
        let bias_on = match MODE {
            GENERAL => self.bias_on,
            STEADY_BIAS => true,
            _ => false,
        };
        debug_assert!(!steady || (self.is_steady(st) && bias_on == self.bias_on));
        if !steady && !st.initialised {
            self.init_from_up(st, vx, vy, vz);
            return Ok(Step {
                nongravity_ratio,
                accel_ignored: false,
            });
        }

        let [qw, qx, qy, qz] = st.q;
        // Estimated up direction in the body frame: third row of R(q).
        let ux = 2.0 * (qx * qz - qw * qy);
        let uy = 2.0 * (qy * qz + qw * qx);
        let uz = qw * qw - qx * qx - qy * qy + qz * qz;

        let initialising = !steady && st.ramping;
        // With rejection off (the default) the accelerometer is always used and the recovery
        // trigger would stay at zero, so the hot path skips both.
        let use_accel = if steady || initialising || !self.rejection_on {
            true
        } else {
            self.accept_accel(st, [qw, qx, qy, qz], [vx, vy, vz], [ux, uy, uz], dt_s)
        };

        let (mut wx, mut wy, mut wz) = (gx - st.bias[0], gy - st.bias[1], gz - st.bias[2]);
        if use_accel {
            // ω_mes = v × v̂
            let ex = vy * uz - vz * uy;
            let ey = vz * ux - vx * uz;
            let ez = vx * uy - vy * ux;
            let kp = if initialising {
                let frac = st.t_init_s / s.init_period_s;
                s.init_kp + (s.kp - s.init_kp) * frac
            } else {
                s.kp
            };
            if !initialising && bias_on {
                let k = s.ki * dt_s;
                let b = [
                    st.bias[0] - k * ex,
                    st.bias[1] - k * ey,
                    st.bias[2] - k * ez,
                ];
                // Anti-windup: each component within ±max_bias. Inside the ball of that radius
                // every component already is, so the clamps run only outside it (rarely).
                st.bias = if b[0] * b[0] + b[1] * b[1] + b[2] * b[2] <= self.max_b2 {
                    b
                } else {
                    let bmax = s.max_bias_rad_s;
                    b.map(|c| clamp(c, -bmax, bmax))
                };
            }
            wx += kp * ex;
            wy += kp * ey;
            wz += kp * ez;
        }
        if initialising {
            st.t_init_s = clamp(st.t_init_s + dt_s, 0.0, s.init_period_s);
            st.ramping = st.t_init_s < s.init_period_s;
        }

        // q ← normalize(q + ½ dt q ⊗ (0, ω)). The norm is ≥ 1 before normalising, so this cannot
        // divide by zero; all inputs are bounded, so it cannot overflow.
        let h = 0.5 * dt_s;
        let (hx, hy, hz) = (wx * h, wy * h, wz * h);
        let nw = qw - qx * hx - qy * hy - qz * hz;
        let nx = qx + qw * hx + qy * hz - qz * hy;
        let ny = qy + qw * hy - qx * hz + qz * hx;
        let nz = qz + qw * hz + qx * hy - qy * hx;
        let inv_n = 1.0 / sqrtf(nw * nw + nx * nx + ny * ny + nz * nz);
        st.q = [nw * inv_n, nx * inv_n, ny * inv_n, nz * inv_n];
        Ok(Step {
            nongravity_ratio,
            accel_ignored: !use_accel,
        })
    }

    /// `dt` in `(0, max_dt_s]` (false for NaN too); the step's `dt_ok` argument.
    #[inline(always)]
    fn dt_ok(&self, dt_s: f32) -> bool {
        dt_s > 0.0 && dt_s <= self.settings.max_dt_s
    }

    /// Initialised, the ramp over and rejection off: the state `step::<true>` is for. A step
    /// never leaves it (only `init_from_up` starts a ramp, and it runs once).
    #[inline(always)]
    fn is_steady(&self, st: &State) -> bool {
        st.initialised && !st.ramping && !self.rejection_on
    }

    /// The acceleration-rejection test and recovery trigger (only with rejection on, after the
    /// initialisation period): whether this sample's accelerometer corrects the estimate.
    /// `q` is the state quaternion, `v` the measured and `u` the estimated up direction (body).
    /// Inlined into the step, so that the batch's state copy never has its address taken.
    #[inline(always)]
    fn accept_accel(
        &self,
        st: &mut State,
        q: [f32; 4],
        v: [f32; 3],
        u: [f32; 3],
        dt_s: f32,
    ) -> bool {
        let s = &self.settings;
        let [qw, qx, qy, qz] = q;
        let [vx, vy, vz] = v;
        // Does the measured up direction, low-passed in the world frame, agree with world up?
        // Low-passing in the world frame averages out vibration and short impacts without
        // lagging behind rotation (which a body-frame low-pass would).
        // World components of v: rows of R(q) times v; the z row is the estimated up.
        let wx = (1.0 - 2.0 * (qy * qy + qz * qz)) * vx
            + 2.0 * (qx * qy - qw * qz) * vy
            + 2.0 * (qx * qz + qw * qy) * vz;
        let wy = 2.0 * (qx * qy + qw * qz) * vx
            + (1.0 - 2.0 * (qx * qx + qz * qz)) * vy
            + 2.0 * (qy * qz - qw * qx) * vz;
        let wz = u[0] * vx + u[1] * vy + u[2] * vz;
        let alpha = dt_s / (s.rejection_lpf_s + dt_s);
        let f = &mut st.f_world;
        f[0] += alpha * (wx - f[0]);
        f[1] += alpha * (wy - f[1]);
        f[2] += alpha * (wz - f[2]);
        let n = sqrtf(f[0] * f[0] + f[1] * f[1] + f[2] * f[2]);
        let agrees = f[2] >= self.cos_reject * n;
        let timeout = s.recovery_timeout_s;
        st.rejected_s = if agrees {
            clamp(st.rejected_s - 9.0 * dt_s, 0.0, timeout)
        } else {
            clamp(st.rejected_s + dt_s, 0.0, timeout)
        };
        if st.rejected_s >= timeout && !agrees {
            st.recovering = true;
        } else if st.rejected_s <= 0.0 {
            st.recovering = false;
        }
        agrees || st.recovering
    }

    /// Why the step refused a sample (the slow path; the order gives the most specific reason).
    /// Components are finite by the time the norms are compared, so the comparisons are exact
    /// (an overflowing square is +∞, which is out of range, as it should be).
    #[cold]
    #[inline(never)]
    fn classify(&self, gyro: &Vec3, accel: &Vec3) -> SampleError {
        let s = &self.settings;
        if !self.settings_ok {
            SampleError::BadSettings
        } else if !gyro.iter().all(|v| v.is_finite()) {
            SampleError::NonFiniteGyro
        } else if !accel.iter().all(|v| v.is_finite()) {
            SampleError::NonFiniteAccel
        } else if gyro.iter().any(|v| v.abs() > s.max_gyro_rad_s)
            || gyro.norm_squared() > self.max_g2
        {
            SampleError::GyroOutOfRange
        } else if accel.iter().any(|v| v.abs() > s.max_accel_m_s2)
            || accel.norm_squared() > self.max_a2
        {
            SampleError::AccelOutOfRange
        } else if accel.norm_squared() < self.min_a2 {
            SampleError::ZeroNormAccel
        } else {
            SampleError::BadDt
        }
    }

    fn init_from_up(&self, st: &mut State, vx: f32, vy: f32, vz: f32) {
        // The rotation taking the measured up (body) onto world +Z, yaw left at zero: the
        // shortest-arc quaternion q = normalize(1 + v·z, v × z), with v × z = (vy, −vx, 0).
        let w = 1.0 + vz;
        if w > 1e-6 {
            let n = sqrtf(w * w + vx * vx + vy * vy);
            st.q = [w / n, vy / n, -vx / n, 0.0];
        } else {
            // Upside down: half a turn about X.
            st.q = [0.0, 1.0, 0.0, 0.0];
        }
        st.bias = [0.0; 3];
        st.initialised = true;
        st.t_init_s = 0.0;
        st.ramping = self.settings.init_period_s > 0.0;
        st.f_world = [0.0, 0.0, 1.0];
        st.rejected_s = 0.0;
        st.recovering = false;
    }
}

impl State {
    fn quaternion(&self) -> UnitQuaternion<f32> {
        let [w, x, y, z] = self.q;
        UnitQuaternion::new_unchecked(Quaternion::new(w, x, y, z))
    }

    fn gyro_bias(&self) -> Vec3 {
        Vector3::new(self.bias[0], self.bias[1], self.bias[2])
    }

    /// The output record of the sample that left this state.
    #[inline(always)]
    fn output(&self, step: Step) -> MahonyOutput {
        MahonyOutput {
            q_body_to_world: self.quaternion(),
            gyro_bias_rad_s: self.gyro_bias(),
            nongravity_ratio: step.nongravity_ratio,
            flags: MahonyFlags {
                initialising: self.ramping,
                accel_ignored: step.accel_ignored,
                recovering: self.recovering,
            },
        }
    }
}

/// Largest value any setting may take. Far above every plausible value, and low enough that
/// no product of settings and accepted samples in `update` can overflow `f32`.
pub const MAX_SETTING: f32 = 1e6;

/// Smallest `min_accel_m_s2` and `gravity_m_s2`: their squares and inverses stay normal `f32`.
pub const MIN_ACCEL_SETTING: f32 = 1e-6;

impl MahonySettings {
    /// Checks that every setting is finite and in range: gains, times and bounds in
    /// `[0,` [`MAX_SETTING`]`]` (the positive ones `> 0`), `accel_rejection_deg ≤ 180`,
    /// `min_accel_m_s2` and `gravity_m_s2` at least [`MIN_ACCEL_SETTING`], and
    /// `min_accel_m_s2 < max_accel_m_s2`.
    pub fn validate(&self) -> Result<(), SampleError> {
        let nonneg = [
            self.kp,
            self.ki,
            self.accel_rejection_deg,
            self.rejection_lpf_s,
            self.recovery_timeout_s,
            self.init_period_s,
            self.init_kp,
            self.max_bias_rad_s,
        ];
        let pos = [
            self.gravity_m_s2,
            self.max_gyro_rad_s,
            self.max_accel_m_s2,
            self.min_accel_m_s2,
            self.max_dt_s,
        ];
        let in_range = |v: &f32| *v <= MAX_SETTING; // false for NaN
        if nonneg.iter().all(|v| *v >= 0.0 && in_range(v))
            && pos.iter().all(|v| *v > 0.0 && in_range(v))
            && self.accel_rejection_deg <= 180.0
            && self.min_accel_m_s2 >= MIN_ACCEL_SETTING
            && self.gravity_m_s2 >= MIN_ACCEL_SETTING
            && self.min_accel_m_s2 < self.max_accel_m_s2
        {
            Ok(())
        } else {
            Err(SampleError::BadSettings)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::angle_deg;

    fn v(x: f32, y: f32, z: f32) -> Vec3 {
        Vector3::new(x, y, z)
    }

    #[test]
    fn initialises_from_first_accel_sample() {
        for up in [
            v(0.0, 0.0, 1.0),
            v(1.0, 0.0, 0.0),
            v(0.0, -0.6, 0.8),
            v(0.0, 0.0, -1.0),
        ] {
            let mut f = Mahony::default();
            let out = f.update(&v(0.0, 0.0, 0.0), &(up * 9.81), 0.01).unwrap();
            assert!(out.flags.initialising);
            assert!(angle_deg(&out.g_body(), &-up) < 1e-3, "up {up:?}");
        }
    }

    #[test]
    fn rejects_bad_samples_without_touching_state() {
        let mut f = Mahony::default();
        f.update(&v(0.1, 0.0, 0.0), &v(0.0, 0.0, 9.81), 0.01)
            .unwrap();
        f.update(&v(0.1, 0.0, 0.0), &v(0.0, 0.0, 9.81), 0.01)
            .unwrap();
        let before = (f.st.q, f.st.bias, f.st.t_init_s);
        let z = v(0.0, 0.0, 0.0);
        let a = v(0.0, 0.0, 9.81);
        assert_eq!(
            f.update(&v(f32::NAN, 0.0, 0.0), &a, 0.01),
            Err(SampleError::NonFiniteGyro)
        );
        assert_eq!(
            f.update(&z, &v(0.0, f32::INFINITY, 0.0), 0.01),
            Err(SampleError::NonFiniteAccel)
        );
        assert_eq!(f.update(&z, &z, 0.01), Err(SampleError::ZeroNormAccel));
        assert_eq!(
            f.update(&v(1e9, 0.0, 0.0), &a, 0.01),
            Err(SampleError::GyroOutOfRange)
        );
        assert_eq!(
            f.update(&z, &v(3e38, 3e38, 0.0), 0.01),
            Err(SampleError::AccelOutOfRange)
        );
        assert_eq!(f.update(&z, &a, 0.0), Err(SampleError::BadDt));
        assert_eq!(f.update(&z, &a, -1.0), Err(SampleError::BadDt));
        assert_eq!(f.update(&z, &a, f32::NAN), Err(SampleError::BadDt));
        assert_eq!(f.update(&z, &a, 10.0), Err(SampleError::BadDt));
        assert_eq!(before, (f.st.q, f.st.bias, f.st.t_init_s));
    }

    /// Anti-windup: a gyro that reads a constant 2 rad/s about two axes (far beyond any real
    /// bias) drives the bias estimate to the bound, where each component stops at exactly
    /// ±`max_bias_rad_s` (the clamps run only outside the ball of that radius); the update
    /// stays unit and the ramp flag clears after `init_period_s`.
    #[test]
    fn bias_estimate_stops_at_its_bound_per_component() {
        let mut f = Mahony::default();
        let bmax = f.settings().max_bias_rad_s;
        let (mut last, mut ramp_end) = (None, None);
        for i in 0..20_000 {
            let out = f
                .update(&v(2.0, -2.0, 0.0), &v(0.0, 0.0, 9.81), 0.005)
                .unwrap();
            match (out.flags.initialising, ramp_end) {
                (false, None) => ramp_end = Some(i),
                (true, Some(_)) => panic!("ramp flag back on at sample {i}"),
                _ => {}
            }
            assert!((out.q_body_to_world.norm() - 1.0).abs() < 1e-5);
            last = Some(out);
        }
        // 1 s of 5 ms steps after the initialising sample (float sums may need one more).
        assert!(matches!(ramp_end, Some(200..=201)), "{ramp_end:?}");
        let b = last.unwrap().gyro_bias_rad_s;
        assert_eq!((b.x, b.y), (bmax, -bmax), "bias {b:?}");
        assert!(b.z.abs() <= bmax);
        assert_eq!(f.gyro_bias(), b);
        // Just inside the ball no clamp applies: a bias of 0.1 rad/s is learnt, not clipped.
        let mut f = Mahony::default();
        for _ in 0..40_000 {
            f.update(&v(0.1, 0.0, 0.0), &v(0.0, 0.0, 9.81), 0.005)
                .unwrap();
        }
        assert!((f.gyro_bias().x - 0.1).abs() < 2e-3, "{:?}", f.gyro_bias());
    }

    #[test]
    fn gyro_only_propagates_without_correction() {
        let mut f = Mahony::default();
        assert!(f.update_gyro_only(&v(0.0, 0.0, 1.0), 0.01).is_err());
        f.update(&v(0.0, 0.0, 0.0), &v(0.0, 0.0, 9.81), 0.01)
            .unwrap();
        for _ in 0..100 {
            let o = f.update_gyro_only(&v(0.1, 0.0, 0.0), 0.01).unwrap();
            assert!(o.flags.accel_ignored);
        }
        // 0.1 rad/s about X for 1 s tilts the body by ~5.7°.
        let tilt = angle_deg(
            &f.quaternion().inverse_transform_vector(&Vector3::z()),
            &Vector3::z(),
        );
        assert!((tilt - 5.73).abs() < 0.05, "tilt {tilt}");
    }

    /// Fuzz finding (target `mahony`): `set_state` accepted any finite bias, and a bias of
    /// 1e30 rad/s overflowed the next integration step to a zero quaternion.
    #[test]
    fn set_state_rejects_out_of_range_bias() {
        let mut f = Mahony::default();
        f.update(&v(0.0, 0.0, 0.0), &v(0.0, 0.0, 9.81), 0.01)
            .unwrap();
        let q0 = f.quaternion();
        for b in [1e30, 0.21, f32::NAN, f32::INFINITY] {
            assert_eq!(
                f.set_state(&UnitQuaternion::identity(), &v(0.0, b, 0.0)),
                Err(SampleError::BadState)
            );
            assert_eq!(f.quaternion(), q0);
        }
        let q = UnitQuaternion::new_unchecked(Quaternion::new(0.0, 0.0, 0.0, 0.0));
        assert_eq!(
            f.set_state(&q, &v(0.0, 0.0, 0.0)),
            Err(SampleError::BadState)
        );
        f.set_state(&UnitQuaternion::identity(), &v(0.2, -0.2, 0.0))
            .unwrap();
        let out = f
            .update(&v(0.0, 0.0, 0.0), &v(0.0, 0.0, 9.81), 1.0)
            .unwrap();
        assert!((out.q_body_to_world.norm() - 1.0).abs() < 1e-5);
    }

    #[test]
    fn validates_settings() {
        assert!(MahonySettings::default().validate().is_ok());
        let bad = MahonySettings {
            kp: f32::NAN,
            ..Default::default()
        };
        assert!(bad.validate().is_err());
        let mut f = Mahony::new(MahonySettings {
            ki: -1.0,
            ..Default::default()
        });
        assert_eq!(
            f.update(&v(0.0, 0.0, 0.0), &v(0.0, 0.0, 9.81), 0.01),
            Err(SampleError::BadSettings)
        );
    }

    /// Fuzz finding (target `mahony`): settings that passed `validate` could still break the
    /// state. `min_accel_m_s2 = 2.8e-29` squares to 0 in f32, so a zero accelerometer sample
    /// was accepted and normalised to NaN; huge gains or bounds overflow the integration.
    #[test]
    fn validate_rejects_settings_that_break_the_arithmetic() {
        let tiny = f32::from_bits(0x1010_1010); // 2.8e-29, the fuzzer's value
        for s in [
            MahonySettings {
                min_accel_m_s2: tiny,
                max_accel_m_s2: 2.0 * tiny,
                ..Default::default()
            },
            MahonySettings {
                min_accel_m_s2: tiny,
                ..Default::default()
            },
            MahonySettings {
                gravity_m_s2: tiny,
                ..Default::default()
            },
            MahonySettings {
                kp: 1e30,
                ..Default::default()
            },
            MahonySettings {
                max_gyro_rad_s: 1e20,
                ..Default::default()
            },
            MahonySettings {
                max_dt_s: 1e30,
                ..Default::default()
            },
        ] {
            assert_eq!(s.validate(), Err(SampleError::BadSettings), "{s:?}");
            let mut f = Mahony::new(s);
            assert_eq!(
                f.update(&v(0.0, 0.0, 0.0), &v(0.0, 0.0, 0.0), 0.01),
                Err(SampleError::BadSettings)
            );
        }
        // The extremes that remain allowed keep the state finite and unit.
        let s = MahonySettings {
            kp: MAX_SETTING,
            ki: MAX_SETTING,
            init_kp: MAX_SETTING,
            max_gyro_rad_s: MAX_SETTING,
            max_accel_m_s2: MAX_SETTING,
            min_accel_m_s2: MIN_ACCEL_SETTING,
            max_dt_s: MAX_SETTING,
            max_bias_rad_s: MAX_SETTING,
            ..Default::default()
        };
        assert!(s.validate().is_ok());
        let mut f = Mahony::new(s);
        for (g, a, dt) in [
            (v(0.0, 0.0, 0.0), v(0.0, 0.0, 9.81), 0.01),
            (v(5e5, -5e5, 5e5), v(1e-6, 0.0, 1e-6), MAX_SETTING),
            (v(-5e5, 5e5, 0.0), v(-5e5, 5e5, 1.0), MAX_SETTING),
        ] {
            let out = f.update(&g, &a, dt).unwrap();
            let q = out.q_body_to_world;
            assert!((q.norm() - 1.0).abs() < 1e-4, "{q:?}");
            assert!((out.g_body().norm() - 1.0).abs() < 1e-4);
        }
    }

    /// Bits of the whole state (every field, the rejection machinery's too).
    fn state_bits(f: &Mahony) -> ([u32; 12], [bool; 4]) {
        let st = &f.st;
        let mut v = [0u32; 12];
        for (d, x) in v.iter_mut().zip(
            st.q.iter()
                .chain(&st.bias)
                .chain(&st.f_world)
                .chain([&st.t_init_s, &st.rejected_s]),
        ) {
            *d = x.to_bits();
        }
        (
            v,
            [st.initialised, st.ramping, st.recovering, f.cfg.bias_on],
        )
    }

    /// Feeds `samples` to one filter per sample and to another in batches of `chunk`, and
    /// checks after every batch: same state bits, `last` = the last `Ok` output, the counts
    /// and the first rejected index and reason.
    fn check_batch_equals_sequential(
        settings: MahonySettings,
        samples: &[MahonySample],
        dt: f32,
        chunk: usize,
    ) {
        let (mut single, mut batch) = (Mahony::new(settings), Mahony::new(settings));
        for (c, part) in samples.chunks(chunk).enumerate() {
            let (mut last, mut first, mut rejected) = (None, None, 0);
            for (i, s) in part.iter().enumerate() {
                match single.update(&s.gyro_rad_s, &s.accel_m_s2, dt) {
                    Ok(o) => last = Some(o),
                    Err(error) => {
                        rejected += 1;
                        first = first.or(Some(BatchError { index: i, error }));
                    }
                }
            }
            let r = batch.update_batch(part, dt);
            let at = c * chunk;
            assert_eq!(
                state_bits(&batch),
                state_bits(&single),
                "state after batch at {at}"
            );
            assert_eq!(
                r.last.map(|o| o.to_bits()),
                last.map(|o| o.to_bits()),
                "last at {at}"
            );
            assert_eq!(
                (r.rejected, r.accepted, r.first_rejected),
                (rejected, part.len() - rejected, first)
            );
            assert_eq!(r.all_accepted().is_ok(), first.is_none());
        }
    }

    /// A simulator-like stream: rotation about changing axes, gravity plus motion, a gyro
    /// bias, and every `bad_every`-th sample corrupted in one of the ways `update` rejects.
    fn stream(n: usize, bad_every: usize) -> [MahonySample; 1200] {
        assert!(n <= 1200);
        let mut out = [MahonySample::default(); 1200];
        let (mut q, dt) = (UnitQuaternion::<f32>::identity(), 0.005f32);
        for (k, o) in out.iter_mut().enumerate().take(n) {
            let t = k as f32 * dt;
            let w = v(
                libm::sinf(1.3 * t),
                0.7 * libm::cosf(0.9 * t),
                0.4 * libm::sinf(2.1 * t),
            );
            q = UnitQuaternion::new_normalize(
                q.into_inner()
                    * Quaternion::new(1.0, 0.5 * w.x * dt, 0.5 * w.y * dt, 0.5 * w.z * dt),
            );
            let up = q.inverse_transform_vector(&Vector3::z());
            // A burst of linear acceleration now and then, for the rejection path.
            let burst = if (k / 150) % 3 == 2 {
                v(6.0, -4.0, 2.0)
            } else {
                v(0.0, 0.0, 0.0)
            };
            o.gyro_rad_s = w + v(0.02, -0.015, 0.01);
            o.accel_m_s2 = up * STANDARD_GRAVITY + burst;
            if bad_every > 0 && k % bad_every == bad_every - 1 {
                match (k / bad_every) % 5 {
                    0 => o.gyro_rad_s.y = f32::NAN,
                    1 => o.accel_m_s2.z = f32::INFINITY,
                    2 => o.accel_m_s2 = v(0.0, 0.0, 0.0),
                    3 => o.gyro_rad_s.x = 1e4,
                    _ => o.accel_m_s2.x = 1e5,
                }
            }
        }
        out
    }

    #[test]
    fn batch_is_bit_identical_to_sequential_updates() {
        let base = MahonySettings::default();
        let variants = [
            base,
            MahonySettings { ki: 0.0, ..base },
            MahonySettings {
                accel_rejection_deg: 10.0,
                recovery_timeout_s: 0.3,
                ..base
            },
            MahonySettings {
                accel_rejection_deg: 10.0,
                ki: 0.0,
                ..base
            },
            MahonySettings {
                init_period_s: 0.0,
                ..base
            },
            // A bias bound the estimate reaches, so the per-component clamps run.
            MahonySettings {
                ki: 5.0,
                max_bias_rad_s: 0.01,
                ..base
            },
            MahonySettings { kp: -1.0, ..base }, // invalid: every sample rejected
        ];
        for s in variants {
            for bad_every in [0, 7, 97] {
                let samples = stream(1200, bad_every);
                for chunk in [1, 3, 4, 8, 64, 1200] {
                    check_batch_equals_sequential(s, &samples, 0.005, chunk);
                }
            }
        }
        // The first samples of a stream all invalid: the batch initialises later, as update.
        let mut samples = stream(200, 0);
        for s in samples.iter_mut().take(5) {
            s.accel_m_s2 = v(0.0, 0.0, 0.0);
        }
        check_batch_equals_sequential(base, &samples[..200], 0.005, 8);
    }

    #[test]
    fn batch_with_bad_dt_or_no_samples_leaves_the_state_alone() {
        let samples = stream(16, 5);
        for dt in [0.0, -0.005, f32::NAN, f32::INFINITY, 2.0] {
            let mut f = Mahony::default();
            f.update_batch(&samples[..8], 0.005);
            let before = state_bits(&f);
            let r = f.update_batch(&samples[..16], dt);
            assert_eq!(state_bits(&f), before);
            assert_eq!((r.accepted, r.rejected, r.last), (0, 16, None));
            // Each sample gets the reason `update` gives: the corrupt sample 4 its own.
            let e = r.first_rejected.unwrap();
            assert_eq!((e.index, e.error), (0, SampleError::BadDt));
            let mut g = f;
            assert_eq!(
                g.update(&samples[4].gyro_rad_s, &samples[4].accel_m_s2, dt),
                Err(SampleError::NonFiniteGyro)
            );
            check_batch_equals_sequential(MahonySettings::default(), &samples[..16], dt, 16);
        }
        let mut f = Mahony::default();
        let r = f.update_batch(&[], 0.005);
        assert_eq!(
            (r.accepted, r.rejected, r.last, r.first_rejected),
            (0, 0, None, None)
        );
        assert_eq!(r.all_accepted(), Ok(None));
        assert!(!f.is_initialised());
    }

    #[test]
    fn flags_bits() {
        let fl = MahonyFlags {
            initialising: true,
            accel_ignored: false,
            recovering: true,
        };
        assert_eq!(fl.bits(), 5);
    }
}
