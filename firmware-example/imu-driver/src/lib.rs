//! An `embedded-hal` 1.0 I2C driver for the InvenSense MPU-6050 6-axis IMU, and a simulated
//! MPU-6050 that implements `embedded_hal::i2c::I2c` (feature-free, `no_std`) so firmware can
//! run the real driver code against a simulator in emulation.
//!
//! Register map (MPU-6000/6050 Register Map and Descriptions, rev. 4.2):
//!
//! | reg | name | use here |
//! |---|---|---|
//! | `0x19` | SMPLRT_DIV | sample rate = gyro output rate / (1 + div) |
//! | `0x1A` | CONFIG | `DLPF_CFG` in bits 2:0 |
//! | `0x1B` | GYRO_CONFIG | `FS_SEL` in bits 4:3: ±250/500/1000/2000 °/s |
//! | `0x1C` | ACCEL_CONFIG | `AFS_SEL` in bits 4:3: ±2/4/8/16 g |
//! | `0x3B..=0x48` | ACCEL_XOUT_H … GYRO_ZOUT_L | 14-byte burst: accel xyz, temperature, gyro xyz, big-endian `i16` |
//! | `0x6B` | PWR_MGMT_1 | reset value `0x40` (SLEEP); the driver writes `0x01` (awake, PLL on gyro X) |
//! | `0x75` | WHO_AM_I | `0x68` |
//!
//! Units out: m/s² (specific force: +9.81 on the up axis at rest), rad/s, °C.
#![no_std]
#![forbid(unsafe_code)]
#![warn(missing_docs)]

use embedded_hal::i2c::I2c;

pub mod sim_device;

/// Register addresses.
pub mod reg {
    /// Sample-rate divider.
    pub const SMPLRT_DIV: u8 = 0x19;
    /// DLPF configuration.
    pub const CONFIG: u8 = 0x1A;
    /// Gyro full scale.
    pub const GYRO_CONFIG: u8 = 0x1B;
    /// Accelerometer full scale.
    pub const ACCEL_CONFIG: u8 = 0x1C;
    /// First data register of the 14-byte burst.
    pub const ACCEL_XOUT_H: u8 = 0x3B;
    /// Power management 1.
    pub const PWR_MGMT_1: u8 = 0x6B;
    /// Identity.
    pub const WHO_AM_I: u8 = 0x75;
}

/// What WHO_AM_I reads on a genuine MPU-6050.
pub const WHO_AM_I_VALUE: u8 = 0x68;
/// Standard gravity used for the accelerometer scaling, m/s².
pub const STANDARD_GRAVITY: f32 = 9.80665;
/// Bytes of one burst read (accel, temperature, gyro).
pub const BURST_LEN: usize = 14;

/// 7-bit I2C address, set by the AD0 pin.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Address {
    /// AD0 low: `0x68`.
    Ad0Low = 0x68,
    /// AD0 high: `0x69`.
    Ad0High = 0x69,
}

/// Accelerometer full-scale range.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AccelRange {
    /// ±2 g, 16384 LSB/g.
    G2 = 0,
    /// ±4 g, 8192 LSB/g.
    G4 = 1,
    /// ±8 g, 4096 LSB/g.
    G8 = 2,
    /// ±16 g, 2048 LSB/g.
    G16 = 3,
}

impl AccelRange {
    /// Sensitivity in LSB per g.
    pub fn lsb_per_g(self) -> f32 {
        16384.0 / (1u32 << self as u32) as f32
    }
    /// From the `AFS_SEL` field.
    pub fn from_bits(b: u8) -> Self {
        match b & 3 {
            0 => AccelRange::G2,
            1 => AccelRange::G4,
            2 => AccelRange::G8,
            _ => AccelRange::G16,
        }
    }
}

/// Gyro full-scale range.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GyroRange {
    /// ±250 °/s, 131 LSB/(°/s).
    Dps250 = 0,
    /// ±500 °/s, 65.5 LSB/(°/s).
    Dps500 = 1,
    /// ±1000 °/s, 32.8 LSB/(°/s).
    Dps1000 = 2,
    /// ±2000 °/s, 16.4 LSB/(°/s).
    Dps2000 = 3,
}

impl GyroRange {
    /// Sensitivity in LSB per °/s (datasheet values).
    pub fn lsb_per_dps(self) -> f32 {
        match self {
            GyroRange::Dps250 => 131.0,
            GyroRange::Dps500 => 65.5,
            GyroRange::Dps1000 => 32.8,
            GyroRange::Dps2000 => 16.4,
        }
    }
    /// From the `FS_SEL` field.
    pub fn from_bits(b: u8) -> Self {
        match b & 3 {
            0 => GyroRange::Dps250,
            1 => GyroRange::Dps500,
            2 => GyroRange::Dps1000,
            _ => GyroRange::Dps2000,
        }
    }
}

/// Driver configuration.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Config {
    /// Accelerometer range. Default ±8 g: headroom for vibration on a flight controller.
    pub accel_range: AccelRange,
    /// Gyro range. Default ±2000 °/s.
    pub gyro_range: GyroRange,
    /// `DLPF_CFG` (0-6). Default 3: 44 Hz accel / 42 Hz gyro bandwidth, 1 kHz gyro rate.
    pub dlpf_cfg: u8,
    /// `SMPLRT_DIV`. Default 4: 1 kHz / 5 = 200 Hz.
    pub sample_rate_div: u8,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            accel_range: AccelRange::G8,
            gyro_range: GyroRange::Dps2000,
            dlpf_cfg: 3,
            sample_rate_div: 4,
        }
    }
}

/// Driver errors.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Error<E> {
    /// The I2C bus reported an error (NACK, arbitration loss, ...).
    Bus(E),
    /// WHO_AM_I did not read [`WHO_AM_I_VALUE`]: not an MPU-6050, or the wrong address.
    WrongIdentity(u8),
    /// `dlpf_cfg` above 6.
    BadConfig,
}

/// Raw register values of one burst.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct RawReading {
    /// Accelerometer X, Y, Z, LSB.
    pub accel: [i16; 3],
    /// Temperature, LSB.
    pub temperature: i16,
    /// Gyro X, Y, Z, LSB.
    pub gyro: [i16; 3],
}

impl RawReading {
    /// Decodes the 14 big-endian bytes starting at ACCEL_XOUT_H.
    pub fn from_bytes(b: &[u8; BURST_LEN]) -> Self {
        let w = |i: usize| i16::from_be_bytes([b[2 * i], b[2 * i + 1]]);
        RawReading {
            accel: [w(0), w(1), w(2)],
            temperature: w(3),
            gyro: [w(4), w(5), w(6)],
        }
    }
}

/// One reading in SI units, sensor frame.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Reading {
    /// Specific force, m/s².
    pub accel_m_s2: [f32; 3],
    /// Angular rate, rad/s.
    pub gyro_rad_s: [f32; 3],
    /// Die temperature, °C (`raw / 340 + 36.53`).
    pub temperature_c: f32,
}

/// MPU-6050 on an `embedded-hal` 1.0 I2C bus.
#[derive(Debug)]
pub struct Mpu6050<I2C> {
    i2c: I2C,
    address: u8,
    accel_m_s2_per_lsb: f32,
    gyro_rad_s_per_lsb: f32,
}

impl<I2C: I2c> Mpu6050<I2C> {
    /// Checks WHO_AM_I, wakes the device and writes the configuration. On error the bus is
    /// returned with the error so the caller can retry or use it for something else.
    pub fn new(
        mut i2c: I2C,
        address: Address,
        config: Config,
    ) -> Result<Self, (I2C, Error<I2C::Error>)> {
        match Self::init(&mut i2c, address as u8, &config) {
            Ok(()) => Ok(Mpu6050 {
                i2c,
                address: address as u8,
                accel_m_s2_per_lsb: STANDARD_GRAVITY / config.accel_range.lsb_per_g(),
                gyro_rad_s_per_lsb: core::f32::consts::PI / 180.0 / config.gyro_range.lsb_per_dps(),
            }),
            Err(e) => Err((i2c, e)),
        }
    }

    fn init(i2c: &mut I2C, addr: u8, config: &Config) -> Result<(), Error<I2C::Error>> {
        if config.dlpf_cfg > 6 {
            return Err(Error::BadConfig);
        }
        let mut id = [0u8];
        i2c.write_read(addr, &[reg::WHO_AM_I], &mut id)
            .map_err(Error::Bus)?;
        if id[0] != WHO_AM_I_VALUE {
            return Err(Error::WrongIdentity(id[0]));
        }
        i2c.write(addr, &[reg::PWR_MGMT_1, 0x01])
            .map_err(Error::Bus)?;
        // SMPLRT_DIV, CONFIG, GYRO_CONFIG, ACCEL_CONFIG are consecutive: one auto-increment write.
        i2c.write(
            addr,
            &[
                reg::SMPLRT_DIV,
                config.sample_rate_div,
                config.dlpf_cfg,
                (config.gyro_range as u8) << 3,
                (config.accel_range as u8) << 3,
            ],
        )
        .map_err(Error::Bus)?;
        Ok(())
    }

    /// Reads all six axes and the temperature in one 14-byte burst: `write_read` is one
    /// repeated-start transaction (embedded-hal 1.0), so the sample is coherent.
    pub fn read_raw(&mut self) -> Result<RawReading, Error<I2C::Error>> {
        let mut buf = [0u8; BURST_LEN];
        self.i2c
            .write_read(self.address, &[reg::ACCEL_XOUT_H], &mut buf)
            .map_err(Error::Bus)?;
        Ok(RawReading::from_bytes(&buf))
    }

    /// Reads and scales one sample to SI units.
    pub fn read(&mut self) -> Result<Reading, Error<I2C::Error>> {
        let r = self.read_raw()?;
        Ok(self.scale(&r))
    }

    /// Scales a raw reading with this driver's configured ranges.
    pub fn scale(&self, r: &RawReading) -> Reading {
        Reading {
            accel_m_s2: r.accel.map(|v| v as f32 * self.accel_m_s2_per_lsb),
            gyro_rad_s: r.gyro.map(|v| v as f32 * self.gyro_rad_s_per_lsb),
            temperature_c: r.temperature as f32 / 340.0 + 36.53,
        }
    }

    /// Gives the bus back.
    pub fn release(self) -> I2C {
        self.i2c
    }
}
