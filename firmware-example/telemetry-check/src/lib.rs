//! The ground side of the firmware's MAVLink v2 telemetry (`../src/telemetry.rs`): run the
//! firmware in QEMU with USART2 captured to a file, decode the capture with the `mavlink`
//! crate, and read the host's golden values it must match. The checks are in `tests/`.

use mavlink::dialects::common::MavMessage;
use mavlink::error::MessageReadError;
use mavlink::{MavHeader, MavlinkReader, MavlinkVersion};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// The firmware ELF: `$GRAVCAL_FIRMWARE_ELF`, else the release build of `firmware-example/`.
pub fn firmware_elf() -> PathBuf {
    std::env::var_os("GRAVCAL_FIRMWARE_ELF")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../target/thumbv7em-none-eabihf/release/gravcal-firmware-example")
        })
}

/// The asset folder of the ELF under test: `$GRAVCAL_FIRMWARE_ASSETS` (e.g.
/// `firmware-example/assets-mav` for the `mav` build), else `firmware-example/assets/`.
pub fn assets_dir() -> PathBuf {
    std::env::var_os("GRAVCAL_FIRMWARE_ASSETS")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets"))
}

/// What one QEMU run gave: the exit code, semihosting stdout and the USART2 bytes.
pub struct Run {
    pub exit_code: Option<i32>,
    pub stdout: String,
    pub usart2: Vec<u8>,
}

/// Runs `elf` on QEMU's `netduinoplus2` with USART1 discarded and USART2 written to a file in
/// `scratch`; kills QEMU after `limit`.
pub fn run_in_qemu(elf: &Path, scratch: &Path, limit: Duration) -> std::io::Result<Run> {
    let capture = scratch.join("usart2.bin");
    let stdout_path = scratch.join("stdout.txt");
    let mut child = Command::new("qemu-system-arm")
        .args([
            "-machine",
            "netduinoplus2",
            "-display",
            "none",
            "-monitor",
            "none",
        ])
        .args([
            "-icount",
            "shift=0",
            "-semihosting-config",
            "enable=on,target=native",
        ])
        .args(["-serial", "null", "-serial"])
        .arg(format!("file:{}", capture.display()))
        .arg("-kernel")
        .arg(elf)
        .stdin(Stdio::null())
        .stdout(std::fs::File::create(&stdout_path)?)
        .stderr(Stdio::inherit())
        .spawn()?;
    let start = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait()? {
            break Some(s);
        }
        if start.elapsed() > limit {
            child.kill()?;
            child.wait()?;
            break None;
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    Ok(Run {
        exit_code: status.and_then(|s| s.code()),
        stdout: std::fs::read_to_string(&stdout_path)?,
        usart2: std::fs::read(&capture).unwrap_or_default(),
    })
}

/// Every CRC-valid MAVLink v2 message of the `common` dialect in `bytes`, in order (the reader
/// skips bytes that do not form one), and the error that ended the stream.
pub fn decode(bytes: &[u8]) -> (Vec<(MavHeader, MavMessage)>, MessageReadError) {
    let mut reader = MavlinkReader::new(bytes);
    let mut out = Vec::new();
    loop {
        match reader.read_message::<MavMessage>(MavlinkVersion::V2) {
            Ok(m) => out.push(m),
            Err(e) => return (out, e),
        }
    }
}

/// One golden frame line of `assets/expected-output.txt`: τ (printed to 6 decimals) and the
/// fused `g_cam` bit patterns.
#[derive(Clone, Copy, Debug)]
pub struct GoldenFrame {
    pub tau: f32,
    pub g_cam: [f32; 3],
}

/// Parses `frame … tau T … bits X Y Z` lines.
pub fn golden_frames(text: &str) -> Vec<GoldenFrame> {
    text.lines()
        .filter(|l| l.starts_with("frame "))
        .map(|l| {
            let w: Vec<&str> = l.split_whitespace().collect();
            let at = |key: &str| w.iter().position(|x| *x == key).expect(key);
            let tau = w[at("tau") + 1].parse().expect("tau");
            let b = at("bits");
            let bits =
                |i: usize| f32::from_bits(u32::from_str_radix(w[b + 1 + i], 16).expect("bits"));
            GoldenFrame {
                tau,
                g_cam: [bits(0), bits(1), bits(2)],
            }
        })
        .collect()
}

/// `R_imu→cam` (row-major) from the header of `assets/frames.bin` (offset 32, 9 f32, see
/// `../src/golden.rs`).
pub fn r_imu_to_cam(frames_bin: &[u8]) -> [[f32; 3]; 3] {
    assert_eq!(&frames_bin[..4], b"GCFR", "frames.bin magic");
    let f = |i: usize| {
        let o = 32 + 4 * i;
        f32::from_le_bytes(frames_bin[o..o + 4].try_into().unwrap())
    };
    [[f(0), f(1), f(2)], [f(3), f(4), f(5)], [f(6), f(7), f(8)]]
}
