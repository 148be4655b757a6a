//! The firmware's MAVLink v2 telemetry, received the way a companion computer or ground station
//! would: QEMU's second serial port (USART2) captured to a file and decoded with the `mavlink`
//! crate. Needs `qemu-system-arm` and the release firmware (`cargo build --release` in
//! `firmware-example/`, or `$GRAVCAL_FIRMWARE_ELF`); `.ci/firmware` provides both.

use gravcal_telemetry_check::{
    GoldenFrame, Run, assets_dir, decode, firmware_elf, golden_frames, r_imu_to_cam, run_in_qemu,
};
use mavlink::MavHeader;
use mavlink::dialects::common::MavMessage;
use mavlink::error::MessageReadError;
use std::sync::OnceLock;
use std::time::Duration;

/// One QEMU run shared by the tests (about 15 s).
fn run() -> &'static Run {
    static RUN: OnceLock<Run> = OnceLock::new();
    RUN.get_or_init(|| {
        let elf = firmware_elf();
        assert!(
            elf.is_file(),
            "{} missing: run `cargo build --release` in firmware-example/ first",
            elf.display()
        );
        let scratch = tempfile::tempdir().unwrap();
        let run = run_in_qemu(&elf, scratch.path(), Duration::from_secs(120))
            .expect("qemu-system-arm could not be started (apt-get install qemu-system-arm)");
        assert_eq!(run.exit_code, Some(0), "firmware failed:\n{}", run.stdout);
        run
    })
}

fn golden() -> Vec<GoldenFrame> {
    let text = std::fs::read_to_string(assets_dir().join("expected-output.txt")).unwrap();
    let g = golden_frames(&text);
    assert!(!g.is_empty());
    g
}

fn norm(v: [f32; 3]) -> f32 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

fn angle_deg(a: [f32; 3], b: [f32; 3]) -> f32 {
    let c = [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ];
    let d = a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    norm(c).atan2(d).to_degrees()
}

/// `Rᵀ e_z` of the rotation of unit quaternion (w, x, y, z): the third row of `R`.
fn third_row(w: f32, x: f32, y: f32, z: f32) -> [f32; 3] {
    [
        2.0 * (x * z - w * y),
        2.0 * (y * z + w * x),
        w * w - x * x - y * y + z * z,
    ]
}

#[test]
fn every_frame_arrives_as_three_crc_valid_messages_matching_the_host() {
    let run = run();
    let frames = golden();
    let (msgs, end) = decode(&run.usart2);
    // The stream ends cleanly at the end of the capture, not on a broken frame.
    assert!(
        matches!(&end, MessageReadError::Io(e) if e.kind() == std::io::ErrorKind::UnexpectedEof),
        "{end:?}"
    );
    assert_eq!(
        msgs.len(),
        3 * frames.len(),
        "{} bytes captured",
        run.usart2.len()
    );
    assert!(
        run.stdout
            .contains(&format!("telemetry: {} MAVLink v2 messages", msgs.len()))
    );

    let r = r_imu_to_cam(&std::fs::read(assets_dir().join("frames.bin")).unwrap());
    let mut last_ms = 0;
    for (i, (want, chunk)) in frames.iter().zip(msgs.chunks(3)).enumerate() {
        for (k, (h, _)) in chunk.iter().enumerate() {
            let MavHeader {
                system_id,
                component_id,
                sequence,
            } = *h;
            assert_eq!((system_id, component_id), (1, 197), "frame {i}");
            assert_eq!(usize::from(sequence), (3 * i + k) % 256, "frame {i}");
        }
        let (
            MavMessage::ATTITUDE_QUATERNION(att),
            MavMessage::NAMED_VALUE_FLOAT(tau),
            MavMessage::DEBUG_VECT(g),
        ) = (&chunk[0].1, &chunk[1].1, &chunk[2].1)
        else {
            panic!("frame {i}: unexpected messages {chunk:?}");
        };
        assert_eq!(tau.name.to_str(), Ok("gc_tau"));
        assert_eq!(g.name.to_str(), Ok("gc_g_cam"));
        assert!(
            att.time_boot_ms > last_ms || i == 0,
            "frame {i}: time goes back"
        );
        assert_eq!(tau.time_boot_ms, att.time_boot_ms);
        assert_eq!(g.time_usec, u64::from(att.time_boot_ms) * 1000);
        last_ms = att.time_boot_ms;

        // τ and g_cam are the live chain's (driver readings → Mahony → int8 heads → fusion),
        // which the firmware checks within 2° of the host's float chain and measures at
        // 0.002°; the golden file holds the host's values.
        assert!((0.0..=1.0).contains(&tau.value));
        assert!(
            (tau.value - want.tau).abs() < 1e-3,
            "frame {i}: τ {} vs {}",
            tau.value,
            want.tau
        );
        let g_cam = [g.x, g.y, g.z];
        assert!((norm(g_cam) - 1.0).abs() < 1e-5);
        let e = angle_deg(g_cam, want.g_cam);
        assert!(e < 0.01, "frame {i}: g_cam {e}° from the host");

        // The attitude (IMU axes → local NED) is unit and its gravity (NED +z, down) in the
        // IMU frame, taken to the camera by R_imu→cam, is the fused g_cam.
        let q = [att.q1, att.q2, att.q3, att.q4];
        assert!((norm([q[1], q[2], q[3]]).hypot(q[0]) - 1.0).abs() < 1e-5);
        let down_imu = third_row(q[0], q[1], q[2], q[3]);
        let down_cam: [f32; 3] =
            std::array::from_fn(|row| (0..3).map(|c| r[row][c] * down_imu[c]).sum());
        let e = angle_deg(down_cam, g_cam);
        assert!(e < 1e-3, "frame {i}: attitude's gravity {e}° from g_cam");

        // Body rates: gyro minus bias of a hand-held stream, finite and small.
        for w in [att.rollspeed, att.pitchspeed, att.yawspeed] {
            assert!(w.is_finite() && w.abs() < 10.0, "frame {i}: rate {w}");
        }
    }
}

#[test]
fn a_corrupted_byte_costs_exactly_its_message() {
    let run = run();
    let (clean, _) = decode(&run.usart2);
    // Flip one payload byte of the first message (10-byte v2 header, payload after it): its
    // CRC fails, the reader skips it and resynchronizes on the next start byte.
    let mut bytes = run.usart2.clone();
    assert_eq!(bytes[0], 0xFD, "MAVLink v2 start byte");
    bytes[12] ^= 0x40;
    let (msgs, _) = decode(&bytes);
    assert_eq!(msgs.len(), clean.len() - 1);
    assert_eq!(msgs[0].0.sequence, 1);
    assert!(matches!(msgs[0].1, MavMessage::NAMED_VALUE_FLOAT(_)));
}
