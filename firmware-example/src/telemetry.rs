//! MAVLink v2 telemetry on USART2: per camera frame, the corrected attitude and GravCal's gate
//! τ, the way a flight controller hands an estimate to a companion computer or a ground station.
//!
//! Per frame, three MAVLink v2 messages of the `common` dialect, from system 1, component
//! `MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY` (197), with consecutive sequence numbers:
//!
//! | message | content |
//! |---|---|
//! | `ATTITUDE_QUATERNION` (#31) | the Mahony attitude re-tilted onto the fused gravity ([`gravcal_nostd::geometry::with_gravity`]), IMU axes → local NED; body rates = gyro − bias estimate, IMU axes, rad/s |
//! | `NAMED_VALUE_FLOAT` (#251) `"gc_tau"` | the gate τ ∈ [0, 1] (0: the corrected prior, 1: the image) |
//! | `DEBUG_VECT` (#250) `"gc_g_cam"` | the fused gravity direction, output camera frame (X right, Y forward, Z up), unit |
//!
//! Frames: the filter's world is Z-up with the heading of its first sample; local NED is that
//! world turned half a turn about its X axis (north = world X, east = −world Y, down =
//! −world Z). MAVLink's body frame is forward-right-down: the quaternion here takes the **IMU's
//! own axes** to NED, so a board whose IMU is not mounted FRD composes its mount rotation.
//!
//! The messages are built with the `mavlink` crate (`serialize_message_data`: one message type
//! at a time, so the dialect's 200-odd other messages are not linked in) and written byte by
//! byte to the USART's data register. In QEMU, USART2 is the second serial port
//! (`-serial null -serial file:capture.bin`); the host test in `../telemetry-check` decodes the
//! capture with the same crate.

use core::convert::Infallible;
use gravcal_nostd::fusion::Fused;
use gravcal_nostd::geometry::with_gravity;
use gravcal_nostd::mahony::MahonyOutput;
use gravcal_nostd::nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};
use mavlink::dialects::common::{
    ATTITUDE_QUATERNION_DATA, DEBUG_VECT_DATA, MavComponent, NAMED_VALUE_FLOAT_DATA,
};
use mavlink::{MAVLinkV2MessageRaw, MavHeader, MessageData};
use stm32f4::stm32f405::{GPIOA, RCC, USART2};

/// MAVLink system id of the vehicle.
pub const SYSTEM_ID: u8 = 1;
/// MAVLink component id of the estimator.
pub const COMPONENT_ID: u8 = MavComponent::MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY as u8;
/// Baud rate the USART is set up for (the usual telemetry-radio rate).
pub const BAUD: u32 = 115_200;
/// APB1 clock of a 168 MHz STM32F405 (AHB / 4).
const APB1_HZ: u32 = 42_000_000;

/// USART2 on PA2 (TX), transmit only, 8N1 at [`BAUD`] (RM0090, USART chapter). On silicon
/// this is the whole set-up after the clock tree; QEMU models the USART and ignores RCC and
/// GPIO writes.
pub struct Usart2 {
    usart: USART2,
}

impl Usart2 {
    /// Clocks GPIOA and USART2, puts PA2 in alternate function 7, sets the baud rate and
    /// enables the transmitter.
    pub fn new(usart: USART2, rcc: &RCC, gpioa: &GPIOA) -> Self {
        rcc.ahb1enr().modify(|_, w| w.gpioaen().set_bit());
        rcc.apb1enr().modify(|_, w| w.usart2en().set_bit());
        gpioa.moder().modify(|_, w| w.moder2().alternate());
        gpioa.afrl().modify(|_, w| w.afrl2().af7());
        // 16× oversampling: USARTDIV = f / (16 · baud), mantissa and 4-bit fraction.
        let div16 = (APB1_HZ + BAUD / 2) / BAUD;
        // SAFETY: the fields take any value of their width: 12-bit mantissa (22 here) and
        // 4-bit fraction (13), masked to those widths.
        usart.brr().write(|w| unsafe {
            w.div_mantissa()
                .bits(((div16 >> 4) & 0xfff) as u16)
                .div_fraction()
                .bits((div16 & 0xf) as u8)
        });
        usart.cr1().write(|w| w.ue().set_bit().te().set_bit());
        Self { usart }
    }
}

impl embedded_io::ErrorType for Usart2 {
    type Error = Infallible;
}

impl embedded_io::Write for Usart2 {
    fn write(&mut self, buf: &[u8]) -> Result<usize, Infallible> {
        for &b in buf {
            while self.usart.sr().read().txe().bit_is_clear() {}
            self.usart.dr().write(|w| w.dr().set(u16::from(b)));
        }
        Ok(buf.len())
    }

    fn flush(&mut self) -> Result<(), Infallible> {
        while self.usart.sr().read().tc().bit_is_clear() {}
        Ok(())
    }
}

/// Local NED from the filter's Z-up world: half a turn about X.
fn ned_from_zup() -> UnitQuaternion<f32> {
    UnitQuaternion::new_unchecked(Quaternion::new(0.0, 1.0, 0.0, 0.0))
}

/// A 10-byte MAVLink name, NUL-padded.
fn name10(s: &str) -> mavlink::types::CharArray<10> {
    s.into()
}

/// MAVLink v2 sender: numbers the messages and writes them whole.
pub struct Telemetry<W> {
    out: W,
    sequence: u8,
    /// Messages written.
    pub sent: u32,
}

impl<W: embedded_io::Write> Telemetry<W> {
    /// A sender on `out`, sequence numbers from 0.
    pub fn new(out: W) -> Self {
        Self {
            out,
            sequence: 0,
            sent: 0,
        }
    }

    fn send<D: MessageData>(&mut self, data: &D) -> Result<(), W::Error> {
        let header = MavHeader {
            system_id: SYSTEM_ID.into(),
            component_id: COMPONENT_ID,
            sequence: self.sequence,
        };
        let mut raw = MAVLinkV2MessageRaw::new();
        raw.serialize_message_data(header, data);
        self.out.write_all(raw.raw_bytes())?;
        self.sequence = self.sequence.wrapping_add(1);
        self.sent += 1;
        Ok(())
    }

    /// The three messages of one camera frame. `mahony` is the filter's output at the frame
    /// and `gyro_rad_s` the gyro sample it used (IMU axes), `r_imu_to_cam` the IMU → camera
    /// rotation and `fused` GravCal's result in the camera frame. Returns `false` (and sends
    /// nothing) when the fused gravity is opposite to the filter's, where no unique re-tilt
    /// exists.
    pub fn send_frame(
        &mut self,
        time_boot_ms: u32,
        mahony: &MahonyOutput,
        gyro_rad_s: &Vector3<f32>,
        r_imu_to_cam: &Matrix3<f32>,
        fused: &Fused,
    ) -> Result<bool, W::Error> {
        let g_imu = r_imu_to_cam.transpose() * fused.g_cam.into_inner();
        let Some(q) = with_gravity(&mahony.q_body_to_world, &g_imu) else {
            return Ok(false);
        };
        let q = ned_from_zup() * q;
        let rate = gyro_rad_s - mahony.gyro_bias_rad_s;
        self.send(&ATTITUDE_QUATERNION_DATA {
            time_boot_ms,
            q1: q.w,
            q2: q.i,
            q3: q.j,
            q4: q.k,
            rollspeed: rate.x,
            pitchspeed: rate.y,
            yawspeed: rate.z,
        })?;
        self.send(&NAMED_VALUE_FLOAT_DATA {
            time_boot_ms,
            value: fused.tau,
            name: name10("gc_tau"),
        })?;
        let g = fused.g_cam;
        self.send(&DEBUG_VECT_DATA {
            time_usec: u64::from(time_boot_ms) * 1000,
            x: g.x,
            y: g.y,
            z: g.z,
            name: name10("gc_g_cam"),
        })?;
        self.out.flush()?;
        Ok(true)
    }
}
