//! GravCal on a Cortex-M4F (STM32F405, run in QEMU's `netduinoplus2`).
//!
//! At the IMU rate: the seeded gravcal-nostd simulator drives a simulated MPU-6050 on an
//! `embedded-hal` I2C bus (a phone in the hand, or with the `mav` feature a multirotor in
//! cruise); the real driver reads it back (identity check, configuration,
//! 14-byte burst, SI scaling); a Mahony filter runs on those readings, and a second one on the
//! simulator's float samples directly. At each camera frame: the int8 EfficientNet-Lite0
//! features of a frame the host rendered from a held-out panorama at the simulator's true
//! orientation go through the **trained** int8 heads of the shipped model
//! (`models/default/heads_int8.gchd`, or `models/mav/heads_int8.gchd` in the `mav` build,
//! embedded as it is) and the gate fusion, and through
//! small synthetic f32 heads (an arithmetic check), and everything is checked against what the
//! host computed with the same gravcal-nostd code (`assets/`, written by
//! `gravcal-firmware-assets`):
//! - int8 heads + fusion on the host's prior: **bit-exact**;
//! - f32 heads + fusion on the host's prior: within [`F32_TOL`] (bit-exactness is reported);
//! - Mahony on the simulator's float samples vs the host's: within [`MAHONY_TOL_DEG`]
//!   (bit-exactness is reported);
//! - the whole chain on the driver's quantized readings vs the host's float chain: within
//!   [`LIVE_TOL_DEG`] (the MPU-6050's LSB quantization is the only difference).
//!
//! Per camera frame the live chain's corrected attitude, τ and gravity also leave as MAVLink v2
//! messages on USART2 ([`telemetry`]; `telemetry-check/` decodes them on the host).
//!
//! Exits through semihosting: 0 when every check passed, 1 with a message otherwise, and the
//! panic handler exits 1 too (no hang).
#![no_std]
#![no_main]

mod batch;
mod golden;
mod imu_source;
mod measure;
mod out;
mod sqrt_check;
mod telemetry;

use core::cell::RefCell;
use cortex_m_rt::entry;
use cortex_m_semihosting::debug;
use embedded_hal::i2c::{ErrorType, I2c, Operation};
use golden::{Expected, Golden};
use gravcal_imu_driver::sim_device::{SimBusError, SimulatedMpu6050};
use gravcal_imu_driver::{Address, Config, Mpu6050};
use gravcal_nostd::blob::HeadsBlob;
use gravcal_nostd::fusion::{self, Fused};
use gravcal_nostd::geometry::{angle_deg, try_normalize};
use gravcal_nostd::heads::{Features, Scratch};
use gravcal_nostd::mahony::{Mahony, MahonySample, MahonySettings};
use gravcal_nostd::nalgebra::{Matrix3, Vector3};

/// The shipped model's trained int8 heads: `models/default` (hand-held phone stream), or with
/// the `mav` feature `models/mav` (multirotor stream, `assets-mav/`).
#[cfg(not(feature = "mav"))]
static HEADS_INT8: &[u8] = include_bytes!("../../models/default/heads_int8.gchd");
#[cfg(not(feature = "mav"))]
static HEADS_F32: &[u8] = include_bytes!("../assets/heads_f32.bin");
#[cfg(not(any(feature = "mav", feature = "inject-wrong-platform")))]
static FRAMES: &[u8] = include_bytes!("../assets/frames.bin");
/// Negative test: the phone build given the drone build's frames must refuse them.
#[cfg(all(not(feature = "mav"), feature = "inject-wrong-platform"))]
static FRAMES: &[u8] = include_bytes!("../assets-mav/frames.bin");
#[cfg(feature = "mav")]
static HEADS_INT8: &[u8] = include_bytes!("../../models/mav/heads_int8.gchd");
#[cfg(feature = "mav")]
static HEADS_F32: &[u8] = include_bytes!("../assets-mav/heads_f32.bin");
#[cfg(feature = "mav")]
static FRAMES: &[u8] = include_bytes!("../assets-mav/frames.bin");
/// The model folder the embedded heads come from (printed).
const MODEL: &str = if cfg!(feature = "mav") {
    "models/mav"
} else {
    "models/default"
};

/// Absolute tolerance on every f32-heads output against the host.
const F32_TOL: f32 = 1e-5;
/// Mahony on float samples vs the host, degrees.
const MAHONY_TOL_DEG: f32 = 1e-3;
/// Driver-quantized chain vs the host's float chain, degrees.
const LIVE_TOL_DEG: f32 = 2.0;
/// Scratch maxima: the firmware accepts blobs up to C = 1280, hidden widths up to 256.
const MAX_C: usize = 1280;
const MAX_H: usize = 256;

/// The simulated part shared between the "hardware" side (latching samples) and the driver.
struct SimBus<'a>(&'a RefCell<SimulatedMpu6050>);

impl ErrorType for SimBus<'_> {
    type Error = SimBusError;
}

impl I2c for SimBus<'_> {
    fn transaction(&mut self, address: u8, ops: &mut [Operation<'_>]) -> Result<(), SimBusError> {
        self.0.borrow_mut().transaction(address, ops)
    }
}

fn fail(msg: core::fmt::Arguments<'_>) -> ! {
    out::line(format_args!("FAIL: {msg}"));
    debug::exit(debug::EXIT_FAILURE);
    loop {
        cortex_m::asm::bkpt();
    }
}

#[panic_handler]
fn panic(info: &core::panic::PanicInfo<'_>) -> ! {
    fail(format_args!("panic: {info}"))
}

fn bits_match(a: &Fused, e: &Expected, h: &gravcal_nostd::heads::HeadsOutput) -> bool {
    fused_values(a, h)
        .iter()
        .zip(e.values().iter())
        .all(|(x, y)| x.to_bits() == y.to_bits())
}

fn fused_values(a: &Fused, h: &gravcal_nostd::heads::HeadsOutput) -> [f32; golden::EXPECTED_LEN] {
    let mut v = [0.0; golden::EXPECTED_LEN];
    v[0..3].copy_from_slice(&h.corr_logits);
    v[3..6].copy_from_slice(&h.img_raw);
    v[6] = a.delta_x_rad;
    v[7] = a.delta_y_rad;
    v[8] = a.tau;
    v[9..12].copy_from_slice(a.g_img.as_slice());
    v[12..15].copy_from_slice(a.g_corr.as_slice());
    v[15..18].copy_from_slice(a.g_cam.as_slice());
    v
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).fold(0.0, |m, (x, y)| m.max((x - y).abs()))
}

#[entry]
fn main() -> ! {
    measure::paint_stack();
    let cp = cortex_m::Peripherals::take().unwrap_or_else(|| fail(format_args!("peripherals")));
    let mut counter = measure::InstrCounter::new(cp.SYST);
    let dp = stm32f4::stm32f405::Peripherals::take()
        .unwrap_or_else(|| fail(format_args!("device peripherals")));
    let mut telemetry =
        telemetry::Telemetry::new(telemetry::Usart2::new(dp.USART2, &dp.RCC, &dp.GPIOA));
    let (ipt, overhead) = counter.calibrate();
    out::line(format_args!(
        "gravcal-firmware-example on STM32F405 (QEMU netduinoplus2)"
    ));
    out::line(format_args!(
        "measure systick: {ipt:.4} instructions/tick (168 MHz core clock, -icount shift=0 gives 5.9524), overhead {overhead} ticks"
    ));
    let [text, rodata, data, bss] = measure::section_sizes();
    out::line(format_args!(
        "measure sizes: .text {text} B, .rodata {rodata} B, .data {data} B, .bss {bss} B, stack region {} B",
        measure::stack_size()
    ));

    sqrt_check::run(&counter);

    let golden = Golden::parse(FRAMES).unwrap_or_else(|e| fail(format_args!("frames.bin: {e}")));
    let h = golden.header;
    if h.platform != imu_source::Platform::BUILT {
        fail(format_args!(
            "frames.bin is the {} stream, this build is for {}",
            h.platform.name(),
            imu_source::Platform::BUILT.name()
        ));
    }
    out::line(format_args!(
        "platform: {} ({MODEL}/heads_int8.gchd)",
        h.platform.name()
    ));
    let blob_q =
        HeadsBlob::parse(HEADS_INT8).unwrap_or_else(|e| fail(format_args!("heads_int8.gchd: {e}")));
    let blob_f =
        HeadsBlob::parse(HEADS_F32).unwrap_or_else(|e| fail(format_args!("heads_f32.bin: {e}")));
    let (dq, df) = (blob_q.dims(), blob_f.dims());
    if dq.features != h.features || df.features != h.features_small {
        fail(format_args!("blob dims do not match frames.bin"));
    }
    out::line(format_args!(
        "heads int8: C={} H_p={} H_c={} H_i={} ({} MACs, {} B); heads f32: C={} H_p={} H_c={} H_i={} ({} B)",
        dq.features,
        dq.prior_hidden,
        dq.corr_hidden,
        dq.img_hidden,
        dq.macs(),
        HEADS_INT8.len(),
        df.features,
        df.prior_hidden,
        df.corr_hidden,
        df.img_hidden,
        HEADS_F32.len()
    ));
    let r_imu_to_cam = Matrix3::from_row_slice(&h.r_imu_to_cam);

    // The simulated MPU-6050 and the real driver on top of it.
    let part = RefCell::new(SimulatedMpu6050::new(Address::Ad0Low as u8));
    let mut imu = match Mpu6050::new(SimBus(&part), Address::Ad0Low, Config::default()) {
        Ok(d) => d,
        Err((_, e)) => fail(format_args!("MPU-6050 init: {e:?}")),
    };
    // One injected NACK: the driver must report it and the next read must work.
    part.borrow_mut().fail_next(1);
    if imu.read().is_ok() {
        fail(format_args!("injected bus error not reported"));
    }
    out::line(format_args!(
        "imu: MPU-6050 identified, configured (+-8 g, +-2000 dps), injected NACK reported"
    ));

    let mut mahony_float = Mahony::new(MahonySettings::default());
    let mut mahony_bus = Mahony::new(MahonySettings::default());
    // The same filter fed in FIFO bursts of 4 and of 8 samples (`batch`), checked bit for bit
    // against `mahony_float` after every burst. The stream's dt is the FIFO's one dt.
    let fifo_dt = (1.0 / imu_source::RATE_HZ) as f32;
    let mut batch4 = batch::BatchRun::<4>::new(Mahony::new(MahonySettings::default()), fifo_dt);
    let mut batch8 = batch::BatchRun::<8>::new(Mahony::new(MahonySettings::default()), fifo_dt);
    let mut scratch = Scratch::<MAX_C, MAX_H>::new();

    let mut failures = 0u32;
    let mut frame = 0usize;
    let mut prev_t: Option<f64> = None;
    let (mut mahony_instr, mut mahony_calls) = (0.0f32, 0u32);
    // The same, split by whether the initialisation ramp was running before the update.
    let (mut ramp_instr, mut ramp_calls, mut ramping) = (0.0f32, 0u32, true);
    let (mut heads_instr_max, mut heads_f32_instr_max) = (0.0f32, 0.0f32);
    let (mut mahony_max_deg, mut mahony_bitexact) = (0.0f32, 0u32);
    let (mut f32_max_diff, mut f32_bitexact) = (0.0f32, 0u32);
    let mut live_max_deg = 0.0f32;
    let mut int8_bitexact = 0u32;
    // Angle to the true gravity of the prior and of the fused output, degrees: sum and worst.
    let (mut prior_err, mut fused_err) = ((0.0f32, 0.0f32), (0.0f32, 0.0f32));

    for (i, s) in imu_source::imu_samples(h.platform, h.seed, h.duration_s).enumerate() {
        let dt = match prev_t {
            Some(p) => (s.t_s - p) as f32,
            None => (1.0 / imu_source::RATE_HZ) as f32,
        };
        prev_t = Some(s.t_s);
        part.borrow_mut()
            .set_sample(s.accel_m_s2.into(), s.gyro_rad_s.into(), 25.0);
        let reading = imu
            .read()
            .unwrap_or_else(|e| fail(format_args!("imu read: {e:?}")));

        let (r_float, n) =
            counter.instructions(|| mahony_float.update(&s.gyro_rad_s, &s.accel_m_s2, dt));
        mahony_instr += n;
        mahony_calls += 1;
        if ramping {
            ramp_instr += n;
            ramp_calls += 1;
        }
        let out_float = r_float.unwrap_or_else(|e| fail(format_args!("mahony: {e}")));
        ramping = out_float.flags.initialising;
        let sample = MahonySample {
            gyro_rad_s: s.gyro_rad_s,
            accel_m_s2: s.accel_m_s2,
        };
        batch4.push(sample, dt, &mahony_float, &out_float, &counter);
        batch8.push(sample, dt, &mahony_float, &out_float, &counter);
        let out_bus = mahony_bus
            .update(&reading.gyro_rad_s.into(), &reading.accel_m_s2.into(), dt)
            .unwrap_or_else(|e| fail(format_args!("mahony (bus): {e}")));

        if frame >= h.n_frames || (i + 1) % h.samples_per_frame != 0 {
            continue;
        }
        let f = golden.frame(frame);
        if f.imu_index != i {
            fail(format_args!(
                "frame {frame}: imu index {} != {i}",
                f.imu_index
            ));
        }
        // Mahony parity on float samples.
        let g_host = Vector3::from(f.g_imu);
        let e = angle_deg(&out_float.g_body(), &g_host);
        mahony_max_deg = mahony_max_deg.max(e);
        if out_float
            .g_body()
            .as_slice()
            .iter()
            .zip(&f.g_imu)
            .all(|(a, b)| a.to_bits() == b.to_bits())
        {
            mahony_bitexact += 1;
        }
        if e > MAHONY_TOL_DEG {
            failures += 1;
            out::line(format_args!(
                "MISMATCH frame {frame}: Mahony {e} deg from host"
            ));
        }

        // int8 heads + fusion on the host's prior: bit-exact.
        let g_prior = try_normalize(&Vector3::from(f.g_prior_cam))
            .unwrap_or_else(|| fail(format_args!("frame {frame}: bad prior")));
        let values: &[i8] = bytes_as_i8(f.features);
        let feats = Features::Int8 {
            values,
            scale: h.feature_scale,
        };
        let (res, n) = counter
            .instructions(|| gravcal_nostd::heads::infer(&blob_q, &g_prior, feats, &mut scratch));
        heads_instr_max = heads_instr_max.max(n);
        let ho = res.unwrap_or_else(|e| fail(format_args!("frame {frame}: heads: {e}")));
        let fused = fusion::fuse(&g_prior, &ho).unwrap_or_else(|e| fail(format_args!("fuse: {e}")));
        let mut expected_int8 = f.int8;
        if cfg!(feature = "inject-mismatch") && frame == 5 {
            expected_int8.tau = f32::from_bits(expected_int8.tau.to_bits() ^ 1);
        }
        if cfg!(feature = "inject-panic") && frame == 6 {
            panic!("injected panic (feature inject-panic)");
        }
        if bits_match(&fused, &expected_int8, &ho) {
            int8_bitexact += 1;
        } else {
            failures += 1;
            let d = max_abs_diff(&fused_values(&fused, &ho), &expected_int8.values());
            out::line(format_args!(
                "MISMATCH frame {frame}: int8 heads differ from host by up to {d:e}"
            ));
        }

        // f32 heads on the first C_small features.
        let small = Features::Int8 {
            values: &values[..h.features_small],
            scale: h.feature_scale,
        };
        let (res, n) = counter
            .instructions(|| gravcal_nostd::heads::infer(&blob_f, &g_prior, small, &mut scratch));
        heads_f32_instr_max = heads_f32_instr_max.max(n);
        let hf = res.unwrap_or_else(|e| fail(format_args!("frame {frame}: f32 heads: {e}")));
        let ff = fusion::fuse(&g_prior, &hf).unwrap_or_else(|e| fail(format_args!("fuse: {e}")));
        let d = max_abs_diff(&fused_values(&ff, &hf), &f.f32.values());
        f32_max_diff = f32_max_diff.max(d);
        if bits_match(&ff, &f.f32, &hf) {
            f32_bitexact += 1;
        }
        if d > F32_TOL {
            failures += 1;
            out::line(format_args!(
                "MISMATCH frame {frame}: f32 heads differ from host by {d:e}"
            ));
        }

        // The live chain: driver readings → Mahony → camera frame → int8 heads → fusion.
        let g_live = try_normalize(&(r_imu_to_cam * out_bus.g_body().into_inner()))
            .unwrap_or_else(|| fail(format_args!("frame {frame}: bad live prior")));
        let live = fusion::estimate(&blob_q, &g_live, feats, &mut scratch)
            .unwrap_or_else(|e| fail(format_args!("frame {frame}: live: {e}")));
        let el = angle_deg(&live.g_cam, &Vector3::from(f.int8.g_cam));
        live_max_deg = live_max_deg.max(el);
        if el > LIVE_TOL_DEG {
            failures += 1;
            out::line(format_args!(
                "MISMATCH frame {frame}: live chain {el} deg from host"
            ));
        }

        // What a flight controller would send: the live chain's attitude and τ, as MAVLink v2.
        let time_boot_ms = (s.t_s * 1000.0) as u32;
        let gyro: Vector3<f32> = reading.gyro_rad_s.into();
        match telemetry.send_frame(time_boot_ms, &out_bus, &gyro, &r_imu_to_cam, &live) {
            Ok(true) => {}
            Ok(false) => fail(format_args!("frame {frame}: no corrected attitude")),
            Err(e) => match e {},
        }

        let truth = Vector3::from(f.g_true_cam);
        let (ep, ef) = (angle_deg(&g_prior, &truth), angle_deg(&fused.g_cam, &truth));
        prior_err = (prior_err.0 + ep, prior_err.1.max(ep));
        fused_err = (fused_err.0 + ef, fused_err.1.max(ef));

        let g = fused.g_cam;
        out::frame(
            frame,
            i,
            fused.tau,
            fused.delta_x_rad,
            fused.delta_y_rad,
            [g.x, g.y, g.z],
        );
        frame += 1;
    }
    if frame != h.n_frames {
        fail(format_args!(
            "only {frame} of {} frames reached",
            h.n_frames
        ));
    }

    batch4.check_rejection(&mahony_float);
    batch8.check_rejection(&mahony_float);

    let n = h.n_frames;
    out::line(format_args!(
        "telemetry: {} MAVLink v2 messages on USART2 ({} baud; ATTITUDE_QUATERNION, NAMED_VALUE_FLOAT gc_tau, DEBUG_VECT gc_g_cam per frame)",
        telemetry.sent,
        telemetry::BAUD
    ));
    out::line(format_args!(
        "check int8 heads+fusion bit-exact vs host: {int8_bitexact}/{n}"
    ));
    out::line(format_args!(
        "check f32 heads+fusion: max |diff| {f32_max_diff:e} (tol {F32_TOL:e}), bit-exact {f32_bitexact}/{n}"
    ));
    out::line(format_args!(
        "check Mahony on float samples: max {mahony_max_deg:e} deg from host (tol {MAHONY_TOL_DEG:e}), bit-exact {mahony_bitexact}/{n}"
    ));
    out::line(format_args!(
        "check live chain on MPU-6050 readings: max {live_max_deg:.4} deg from host (tol {LIVE_TOL_DEG})"
    ));
    out::line(format_args!(
        "accuracy vs true gravity over {n} rendered frames: prior mean {:.3} deg (max {:.3}), fused mean {:.3} deg (max {:.3})",
        prior_err.0 / n as f32,
        prior_err.1,
        fused_err.0 / n as f32,
        fused_err.1
    ));
    let per_update = mahony_instr / mahony_calls as f32;
    out::line(format_args!(
        "measure instructions: Mahony update {per_update:.1} (mean of {mahony_calls}; {:.1} in the {ramp_calls} updates of the initialisation ramp, {:.1} after it), int8 heads inference {heads_instr_max:.0} ({:.2}/MAC), f32 heads inference (small) {heads_f32_instr_max:.0}",
        ramp_instr / ramp_calls.max(1) as f32,
        (mahony_instr - ramp_instr) / (mahony_calls - ramp_calls).max(1) as f32,
        heads_instr_max / dq.macs() as f32
    ));
    let ((b4, b4_steady), (b8, b8_steady)) = (batch4.per_update(), batch8.per_update());
    out::line(format_args!(
        "measure instructions: Mahony update in FIFO batches (update_batch, bit-exact vs update, NaN sample skipped as update does): batch of 4 {b4:.1} per update ({b4_steady:.1} after the ramp), batch of 8 {b8:.1} ({b8_steady:.1})"
    ));
    out::line(format_args!(
        "measure at 168 MHz if 1 instruction = 1 cycle: Mahony {:.2} us, int8 heads {:.2} ms",
        per_update / 168.0,
        heads_instr_max / 168_000.0
    ));
    out::line(format_args!(
        "measure stack high-water: {} B of {} B",
        measure::stack_high_water(),
        measure::stack_size()
    ));
    if failures > 0 {
        fail(format_args!("{failures} check(s) failed"));
    }
    out::line(format_args!("PASS"));
    debug::exit(debug::EXIT_SUCCESS);
    loop {
        cortex_m::asm::bkpt();
    }
}

/// `&[u8]` → `&[i8]` without unsafe: the firmware stores int8 features as bytes.
fn bytes_as_i8(b: &[u8]) -> &[i8] {
    // i8 and u8 have the same size and alignment; bytemuck would do this, one line of
    // `from_raw_parts` is not worth a dependency.
    // SAFETY: same length, size and alignment; every bit pattern is a valid i8.
    unsafe { core::slice::from_raw_parts(b.as_ptr() as *const i8, b.len()) }
}
