//! Mahony fed in FIFO bursts ([`Mahony::update_batch`]), beside the filter fed one sample per
//! call: instructions per update in a batch, and bit-exactness of the two.
//!
//! A flight controller with its IMU at a 1 kHz output data rate drains the FIFO once per
//! control-loop period: 4 samples per read at a 250 Hz attitude loop, 8 at 125 Hz (8 samples
//! of accel + gyro are 96 bytes, 2.2 ms of a 400 kHz I2C bus, a twelfth of the MPU-6050's
//! 1 024-byte FIFO). Both sizes are measured here on the example's 200 Hz stream: the
//! instruction count of an update does not depend on the rate.

use gravcal_nostd::mahony::{BatchError, Mahony, MahonyOutput, MahonySample, SampleError};

use crate::fail;
use crate::measure::InstrCounter;

/// Bits of a filter's state as its accessors show it (quaternion, bias).
fn state_bits(f: &Mahony) -> [u32; 7] {
    let q = f.quaternion();
    let b = f.gyro_bias();
    [q.w, q.i, q.j, q.k, b.x, b.y, b.z].map(f32::to_bits)
}

/// A filter fed in batches of `N` samples at a fixed `dt`, its FIFO and its counts.
pub struct BatchRun<const N: usize> {
    filter: Mahony,
    fifo: [MahonySample; N],
    len: usize,
    dt_s: f32,
    /// Instructions summed over all batches, and over the batches that started after the
    /// initialisation ramp; the number of samples in each.
    pub instr: f32,
    pub samples: u32,
    pub steady_instr: f32,
    pub steady_samples: u32,
    ramping: bool,
}

impl<const N: usize> BatchRun<N> {
    pub fn new(filter: Mahony, dt_s: f32) -> Self {
        Self {
            filter,
            fifo: [MahonySample::default(); N],
            len: 0,
            dt_s,
            instr: 0.0,
            samples: 0,
            steady_instr: 0.0,
            steady_samples: 0,
            ramping: true,
        }
    }

    /// Queues one sample; when the FIFO is full, runs the batch (measured) and checks it
    /// against `reference`, the filter that got the same samples one `update` at a time, and
    /// `ref_out`, its output for the last of them. Any difference fails the run.
    pub fn push(
        &mut self,
        sample: MahonySample,
        dt_s: f32,
        reference: &Mahony,
        ref_out: &MahonyOutput,
        counter: &InstrCounter,
    ) {
        if dt_s.to_bits() != self.dt_s.to_bits() {
            fail(format_args!(
                "batch {N}: sample dt {dt_s:e} is not the FIFO's {:e}",
                self.dt_s
            ));
        }
        self.fifo[self.len] = sample;
        self.len += 1;
        if self.len < N {
            return;
        }
        self.len = 0;
        let (r, n) = counter.instructions(|| self.filter.update_batch(&self.fifo, self.dt_s));
        self.instr += n;
        self.samples += N as u32;
        if !self.ramping {
            self.steady_instr += n;
            self.steady_samples += N as u32;
        }
        let last = match (r.accepted, r.rejected, r.last) {
            (a, 0, Some(last)) if a == N => last,
            _ => fail(format_args!(
                "batch {N}: {} accepted, {} rejected ({:?}), expected all {N}",
                r.accepted, r.rejected, r.first_rejected
            )),
        };
        self.ramping = last.flags.initialising;
        if last.to_bits() != ref_out.to_bits() || state_bits(&self.filter) != state_bits(reference)
        {
            fail(format_args!(
                "batch {N}: output or state differs from the single updates (after {} samples)",
                self.samples
            ));
        }
    }

    /// The last full batch again on copies of both filters, with one sample made invalid (a
    /// NaN gyro): the batch must skip exactly that sample, report it by index and reason, and
    /// end in the state the single updates reach (they get the same rejection).
    pub fn check_rejection(&self, reference: &Mahony) {
        if self.len != 0 {
            fail(format_args!(
                "batch {N}: {} samples left in the FIFO",
                self.len
            ));
        }
        let bad = N / 2;
        let mut fifo = self.fifo;
        fifo[bad].gyro_rad_s.x = f32::NAN;
        let (mut single, mut batch) = (*reference, self.filter);
        let mut last_ok = None;
        for (i, s) in fifo.iter().enumerate() {
            match single.update(&s.gyro_rad_s, &s.accel_m_s2, self.dt_s) {
                Ok(o) => last_ok = Some(o),
                Err(e) if i == bad && e == SampleError::NonFiniteGyro => {}
                Err(e) => fail(format_args!("batch {N}: single update {i} rejected: {e}")),
            }
        }
        let r = batch.update_batch(&fifo, self.dt_s);
        let expected = Some(BatchError {
            index: bad,
            error: SampleError::NonFiniteGyro,
        });
        if r.first_rejected != expected
            || r.rejected != 1
            || r.accepted != N - 1
            || r.last.map(|o| o.to_bits()) != last_ok.map(|o| o.to_bits())
            || state_bits(&batch) != state_bits(&single)
        {
            fail(format_args!(
                "batch {N}: a NaN sample at index {bad} was not handled as update handles it ({:?})",
                r.first_rejected
            ));
        }
    }

    /// Mean instructions per update over all batches, and over those after the ramp.
    pub fn per_update(&self) -> (f32, f32) {
        (
            self.instr / self.samples.max(1) as f32,
            self.steady_instr / self.steady_samples.max(1) as f32,
        )
    }
}
