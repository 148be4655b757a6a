//! Host tests of the MPU-6050 driver against `embedded-hal-mock` (every mock is `.done()`) and
//! against the simulated part.
use embedded_hal::i2c::ErrorKind;
use embedded_hal_mock::eh1::i2c::{Mock, Transaction as T};
use gravcal_imu_driver::sim_device::SimulatedMpu6050;
use gravcal_imu_driver::*;

const A: u8 = 0x68;

fn init_transactions() -> Vec<T> {
    vec![
        T::write_read(A, vec![reg::WHO_AM_I], vec![0x68]),
        T::write(A, vec![reg::PWR_MGMT_1, 0x01]),
        // SMPLRT_DIV=4, CONFIG=3, GYRO_CONFIG=FS_SEL 3, ACCEL_CONFIG=AFS_SEL 2 (defaults)
        T::write(A, vec![reg::SMPLRT_DIV, 4, 3, 3 << 3, 2 << 3]),
    ]
}

#[test]
fn init_checks_identity_then_configures() {
    let mut mock = Mock::new(&init_transactions());
    let dev = Mpu6050::new(mock.clone(), Address::Ad0Low, Config::default()).unwrap();
    drop(dev);
    mock.done();
}

#[test]
fn burst_read_is_one_write_read_and_scales_to_si() {
    let mut ex = init_transactions();
    // accel (0, 0, +4096 = 1 g at ±8 g), temp 0 → 36.53 °C, gyro x = 16.4 LSB ≈ 1 °/s... use
    // 164 LSB = 10 °/s, y = -328 = -20 °/s, z = 0.
    let data = vec![0, 0, 0, 0, 0x10, 0x00, 0, 0, 0x00, 164, 0xFE, 0xB8, 0, 0];
    ex.push(T::write_read(A, vec![reg::ACCEL_XOUT_H], data));
    let mut mock = Mock::new(&ex);
    let mut dev = Mpu6050::new(mock.clone(), Address::Ad0Low, Config::default()).unwrap();
    let r = dev.read().unwrap();
    assert_eq!(r.accel_m_s2[0], 0.0);
    assert!((r.accel_m_s2[2] - STANDARD_GRAVITY).abs() < 1e-5);
    assert!((r.temperature_c - 36.53).abs() < 1e-5);
    assert!((r.gyro_rad_s[0] - 10f32.to_radians()).abs() < 1e-5);
    assert!((r.gyro_rad_s[1] + 20f32.to_radians()).abs() < 1e-5);
    dev.release();
    mock.done();
}

#[test]
fn wrong_identity_is_reported_and_nothing_is_written() {
    let mut mock = Mock::new(&[T::write_read(A, vec![reg::WHO_AM_I], vec![0x70])]);
    let Err((_bus, e)) = Mpu6050::new(mock.clone(), Address::Ad0Low, Config::default()) else {
        panic!("expected an identity error")
    };
    assert_eq!(e, Error::WrongIdentity(0x70));
    mock.done();
}

#[test]
fn bus_error_during_identity_is_reported() {
    let mut mock =
        Mock::new(&[T::write_read(A, vec![reg::WHO_AM_I], vec![0]).with_error(ErrorKind::Other)]);
    let Err((_bus, e)) = Mpu6050::new(mock.clone(), Address::Ad0Low, Config::default()) else {
        panic!("expected a bus error")
    };
    assert_eq!(e, Error::Bus(ErrorKind::Other));
    mock.done();
}

#[test]
fn bus_error_during_burst_read_is_reported() {
    let mut ex = init_transactions();
    ex.push(
        T::write_read(A, vec![reg::ACCEL_XOUT_H], vec![0; BURST_LEN])
            .with_error(ErrorKind::ArbitrationLoss),
    );
    let mut mock = Mock::new(&ex);
    let mut dev = Mpu6050::new(mock.clone(), Address::Ad0Low, Config::default()).unwrap();
    assert_eq!(dev.read(), Err(Error::Bus(ErrorKind::ArbitrationLoss)));
    dev.release();
    mock.done();
}

#[test]
fn bad_config_is_rejected_before_touching_the_bus() {
    let mut mock = Mock::new(&[]);
    let cfg = Config {
        dlpf_cfg: 7,
        ..Config::default()
    };
    let Err((_bus, e)) = Mpu6050::new(mock.clone(), Address::Ad0Low, cfg) else {
        panic!()
    };
    assert_eq!(e, Error::BadConfig);
    mock.done();
}

#[test]
fn driver_and_simulated_part_round_trip() {
    let mut sim = SimulatedMpu6050::new(0x69);
    assert!(sim.asleep());
    // Wrong address: NACK.
    let Err((mut sim2, e)) = Mpu6050::new(
        SimulatedMpu6050::new(0x69),
        Address::Ad0Low,
        Config::default(),
    ) else {
        panic!()
    };
    assert!(matches!(e, Error::Bus(_)));
    sim2.set_identity(0x12);
    let Err((_, e)) = Mpu6050::new(sim2, Address::Ad0High, Config::default()) else {
        panic!()
    };
    assert_eq!(e, Error::WrongIdentity(0x12));

    sim.set_sample([1.0; 3], [1.0; 3], 25.0); // asleep: ignored
    let dev = Mpu6050::new(sim, Address::Ad0High, Config::default()).unwrap();
    let mut sim = dev.release();
    assert!(!sim.asleep());
    assert_eq!(sim.register(reg::ACCEL_CONFIG), 2 << 3);
    let a = [0.3, -9.7, 1.25];
    let g = [0.5, -1.0, 2.0];
    sim.set_sample(a, g, 30.0);
    sim.fail_next(1);
    let Err((mut sim, e)) = Mpu6050::new(sim, Address::Ad0High, Config::default()) else {
        panic!("expected the injected NACK")
    };
    assert!(matches!(e, Error::Bus(_)));
    // The failed init consumed the injected NACK; init again for real.
    sim.set_sample(a, g, 30.0);
    let mut dev = Mpu6050::new(sim, Address::Ad0High, Config::default()).unwrap();
    let r = dev.read().unwrap();
    for i in 0..3 {
        // Half an LSB: 9.81/4096/2 m/s², (π/180)/16.4/2 rad/s.
        assert!((r.accel_m_s2[i] - a[i]).abs() <= 0.0012 + 1e-6, "{i}");
        assert!((r.gyro_rad_s[i] - g[i]).abs() <= 0.00054, "{i}");
    }
    assert!((r.temperature_c - 30.0).abs() < 0.002);
    // Saturation at the range: 20 g on a ±8 g part reads +32767 LSB.
    let mut sim = dev.release();
    sim.set_sample([200.0, 0.0, 0.0], [0.0; 3], 25.0);
    let mut dev = Mpu6050::new(sim, Address::Ad0High, Config::default()).unwrap();
    assert_eq!(dev.read_raw().unwrap().accel[0], i16::MAX);
}
