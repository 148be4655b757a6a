//! A simulated MPU-6050 on an `embedded_hal::i2c::I2c` bus: a 128-byte register file with the
//! part's reset values, register-pointer auto-increment, sleep after power-on, full-scale
//! ranges taken from GYRO_CONFIG / ACCEL_CONFIG, and saturating quantization of SI samples to
//! LSB. Fault injection (NACK the next N transactions, a wrong WHO_AM_I) lets tests and the
//! firmware exercise the driver's error paths.

use crate::{AccelRange, GyroRange, STANDARD_GRAVITY, WHO_AM_I_VALUE, reg};
use embedded_hal::i2c::{self, ErrorKind, ErrorType, NoAcknowledgeSource, Operation};

/// Bus error of the simulated device.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SimBusError(pub ErrorKind);

impl i2c::Error for SimBusError {
    fn kind(&self) -> ErrorKind {
        self.0
    }
}

/// The simulated part.
#[derive(Debug)]
pub struct SimulatedMpu6050 {
    address: u8,
    regs: [u8; 128],
    pointer: u8,
    fail_next: u32,
    /// Number of transactions served (including failed ones).
    pub transactions: u32,
}

impl SimulatedMpu6050 {
    /// A part at `address` (7-bit) in its power-on state (asleep, ±2 g, ±250 °/s).
    pub fn new(address: u8) -> Self {
        let mut regs = [0u8; 128];
        regs[reg::PWR_MGMT_1 as usize] = 0x40;
        regs[reg::WHO_AM_I as usize] = WHO_AM_I_VALUE;
        SimulatedMpu6050 {
            address,
            regs,
            pointer: 0,
            fail_next: 0,
            transactions: 0,
        }
    }

    /// Makes WHO_AM_I read `id` (to test identity checks).
    pub fn set_identity(&mut self, id: u8) {
        self.regs[reg::WHO_AM_I as usize] = id;
    }

    /// NACKs the next `n` transactions (data NACK), as a glitching bus would.
    pub fn fail_next(&mut self, n: u32) {
        self.fail_next = n;
    }

    /// Whether the part is asleep (PWR_MGMT_1 bit 6).
    pub fn asleep(&self) -> bool {
        self.regs[reg::PWR_MGMT_1 as usize] & 0x40 != 0
    }

    /// Register value (for tests).
    pub fn register(&self, r: u8) -> u8 {
        self.regs[(r & 0x7F) as usize]
    }

    /// Latches one sample into the data registers, quantized with the configured ranges
    /// (round to nearest, saturating at the range). Ignored while asleep, as on the part.
    pub fn set_sample(&mut self, accel_m_s2: [f32; 3], gyro_rad_s: [f32; 3], temperature_c: f32) {
        if self.asleep() {
            return;
        }
        let a_lsb = AccelRange::from_bits(self.regs[reg::ACCEL_CONFIG as usize] >> 3).lsb_per_g()
            / STANDARD_GRAVITY;
        let g_lsb = GyroRange::from_bits(self.regs[reg::GYRO_CONFIG as usize] >> 3).lsb_per_dps()
            * (180.0 / core::f32::consts::PI);
        let q = |v: f32| {
            let x = v.clamp(i16::MIN as f32, i16::MAX as f32);
            (x + 0.5f32.copysign(x)) as i16
        };
        let mut words = [0i16; 7];
        for i in 0..3 {
            words[i] = q(accel_m_s2[i] * a_lsb);
            words[4 + i] = q(gyro_rad_s[i] * g_lsb);
        }
        words[3] = q((temperature_c - 36.53) * 340.0);
        for (i, w) in words.iter().enumerate() {
            let b = w.to_be_bytes();
            self.regs[reg::ACCEL_XOUT_H as usize + 2 * i] = b[0];
            self.regs[reg::ACCEL_XOUT_H as usize + 2 * i + 1] = b[1];
        }
    }
}

impl ErrorType for SimulatedMpu6050 {
    type Error = SimBusError;
}

impl i2c::I2c for SimulatedMpu6050 {
    fn transaction(&mut self, address: u8, ops: &mut [Operation<'_>]) -> Result<(), SimBusError> {
        self.transactions += 1;
        if address != self.address {
            return Err(SimBusError(ErrorKind::NoAcknowledge(
                NoAcknowledgeSource::Address,
            )));
        }
        if self.fail_next > 0 {
            self.fail_next -= 1;
            return Err(SimBusError(ErrorKind::NoAcknowledge(
                NoAcknowledgeSource::Data,
            )));
        }
        for op in ops {
            match op {
                Operation::Write(bytes) => {
                    if let Some((&first, rest)) = bytes.split_first() {
                        self.pointer = first & 0x7F;
                        for &b in rest {
                            // WHO_AM_I is read-only.
                            if self.pointer != reg::WHO_AM_I {
                                self.regs[self.pointer as usize] = b;
                            }
                            self.pointer = (self.pointer + 1) & 0x7F;
                        }
                    }
                }
                Operation::Read(buf) => {
                    for b in buf.iter_mut() {
                        *b = self.regs[self.pointer as usize];
                        self.pointer = (self.pointer + 1) & 0x7F;
                    }
                }
            }
        }
        Ok(())
    }
}
