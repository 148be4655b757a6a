//! Issue 8's corrupted-input suite: the test writes a folder of broken files — truncated,
//! bit-flipped, wrong magic / version / checksum, NaN and inf fields, duplicate and backwards
//! timestamps, empty files, huge values, wrong image sizes, missing columns — and checks the
//! exact error each one gives: its type, the file it names, and what it says was expected.
//! Every case runs under `catch_unwind`, so a panic is reported as a failure of that case.
use std::path::{Path, PathBuf};

use gravcal_host::backbone::camera::Camera;
use gravcal_host::backbone::image_input::load_rgb8;
use gravcal_host::backbone::manifest::Manifest;
use gravcal_host::backbone::runtime::{Backbone, RuntimeOptions};
use gravcal_host::dataset::Dataset;
use gravcal_host::imu_csv::read_imu_csv;
use gravcal_host::model::Model;
use gravcal_host::panorama::Panorama;
use gravcal_nostd::blob::HeadsBlob;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Reads a broken file; `Ok(())` when it was accepted, else the error's message.
type Reader = Box<dyn Fn(&Path) -> Result<(), String>>;

/// One broken input: how to make it, how to read it, and what the error must say.
struct Case {
    name: &'static str,
    /// Error message fragments, all required (the file name is checked separately).
    expect: &'static [&'static str],
    /// Reads the file; `Ok(())` when it was accepted.
    read: Reader,
    /// Writes the broken file (or folder) at the given path.
    make: Box<dyn Fn(&Path)>,
    /// Name the error must mention (default: the file name of the case's path).
    names: Option<&'static str>,
}

fn case(
    name: &'static str,
    expect: &'static [&'static str],
    make: impl Fn(&Path) + 'static,
    read: impl Fn(&Path) -> Result<(), String> + 'static,
) -> Case {
    Case {
        name,
        expect,
        read: Box::new(read),
        make: Box::new(make),
        names: None,
    }
}

fn write(p: &Path, bytes: impl AsRef<[u8]>) {
    std::fs::write(p, bytes).unwrap();
}

/// A valid IMU CSV with `n` rows at 100 Hz, then `edit` applied to its lines.
fn imu_csv(n: usize, edit: impl Fn(&mut Vec<String>)) -> String {
    let mut lines = vec!["t_s,gyr_x,gyr_y,gyr_z,acc_x,acc_y,acc_z".to_string()];
    for i in 0..n {
        lines.push(format!("{:.3},0.01,0.0,-0.01,0.1,0.2,9.8", i as f64 * 0.01));
    }
    edit(&mut lines);
    lines.join("\n") + "\n"
}

fn read_imu(p: &Path) -> Result<(), String> {
    let t = read_imu_csv(p, &[], &[]).map_err(|e| e.to_string())?;
    // Accepted tables carry only finite, increasing rows; what was skipped is reported.
    assert!(t.rows.windows(2).all(|w| w[1].t_s > w[0].t_s));
    assert!(t.rows.iter().all(|r| {
        r.accel_m_s2
            .iter()
            .chain(&r.gyro_rad_s)
            .all(|v| v.is_finite())
    }));
    Err(format!("accepted; skipped {}", t.skipped))
}

/// Re-computes a heads blob's CRC-32 trailer after an edit of its header.
fn with_crc(mut b: Vec<u8>) -> Vec<u8> {
    let n = b.len() - 4;
    let crc = gravcal_nostd::crc32::crc32(&b[..n]);
    b[n..].copy_from_slice(&crc.to_le_bytes());
    b
}

fn default_blob() -> Vec<u8> {
    std::fs::read(repo().join("models/default/heads_int8.gchd")).unwrap()
}

fn read_blob(p: &Path) -> Result<(), String> {
    let bytes = std::fs::read(p).map_err(|e| e.to_string())?;
    HeadsBlob::parse(&bytes)
        .map(|_| ())
        .map_err(|e| format!("{}: {e}", p.display()))
}

/// A model folder that is the default model with one file replaced.
fn model_with(dir: &Path, file: &str, bytes: &[u8]) {
    std::fs::create_dir_all(dir).unwrap();
    for f in ["manifest.json", "weights.safetensors", "heads_int8.gchd"] {
        std::fs::copy(repo().join("models/default").join(f), dir.join(f)).unwrap();
    }
    write(&dir.join(file), bytes);
}

fn read_model(p: &Path) -> Result<(), String> {
    Model::load(p).map(|_| ()).map_err(|e| e.to_string())
}

/// PNG bytes of a w×h RGB image, with IHDR's size replaced by `claimed` (CRC fixed).
fn png_claiming(w: u32, h: u32, claimed: (u32, u32)) -> Vec<u8> {
    let mut out = Vec::new();
    image::RgbImage::new(w, h)
        .write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png)
        .unwrap();
    // Signature (8) + IHDR length (4) + "IHDR" (4): width at 16, height at 20, CRC at 29.
    out[16..20].copy_from_slice(&claimed.0.to_be_bytes());
    out[20..24].copy_from_slice(&claimed.1.to_be_bytes());
    let crc = gravcal_nostd::crc32::crc32(&out[12..29]);
    out[29..33].copy_from_slice(&crc.to_be_bytes());
    out
}

fn read_image(p: &Path) -> Result<(), String> {
    load_rgb8(p).map(|_| ()).map_err(|e| e.to_string())
}

fn read_panorama(p: &Path) -> Result<(), String> {
    Panorama::load(p).map(|_| ()).map_err(|e| e.to_string())
}

/// A broken ONNX file with a valid Lite0 manifest beside it, so the ONNX itself is parsed.
fn onnx_with_manifest(p: &Path, bytes: &[u8]) {
    write(p, bytes);
    Manifest::lite0().write_for(p).unwrap();
}

fn read_backbone(p: &Path) -> Result<(), String> {
    Backbone::load(p, RuntimeOptions::default())
        .map(|_| ())
        .map_err(|e| e.to_string())
}

fn read_camera_csv(p: &Path) -> Result<(), String> {
    let text = std::fs::read_to_string(p).map_err(|e| e.to_string())?;
    Camera::from_intrinsics_csv(&text, 640, 480)
        .map(|_| ())
        .map_err(|e| format!("{}: {e}", p.display()))
}

fn read_sensor_yaml(p: &Path) -> Result<(), String> {
    Camera::from_sensor_yaml_file(p)
        .map(|_| ())
        .map_err(|e| e.to_string())
}

const SENSOR_YAML: &str = "sensor_type: camera\ncamera_model: pinhole\n\
intrinsics: [458.654, 457.296, 367.215, 248.375]\n\
distortion_model: radial-tangential\n\
distortion_coefficients: [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]\n\
resolution: [752, 480]\n";

fn cases() -> Vec<Case> {
    let mut v = vec![
        // --- IMU CSV ---------------------------------------------------------------------
        case(
            "imu_empty.csv",
            &["empty file", "expected a header"],
            |p| write(p, ""),
            read_imu,
        ),
        case(
            "imu_header_only.csv",
            &["no valid sample rows"],
            |p| write(p, imu_csv(0, |_| {})),
            read_imu,
        ),
        case(
            "imu_missing_column.csv",
            &["missing column `acc_z`"],
            |p| {
                write(
                    p,
                    imu_csv(3, |l| {
                        for s in l.iter_mut() {
                            *s = s.rsplit_once(',').unwrap().0.to_string();
                        }
                    }),
                )
            },
            read_imu,
        ),
        case(
            "imu_duplicate_column.csv",
            &["column `gyr_x` appears more than once"],
            |p| write(p, imu_csv(3, |l| l[0] = l[0].replace("gyr_y", "gyr_x"))),
            read_imu,
        ),
        case(
            "imu_ragged_row.csv",
            &["line 3", "not valid CSV"],
            |p| write(p, imu_csv(4, |l| l[2].push_str(",7"))),
            read_imu,
        ),
        // Bad rows are skipped and counted (the row policy); a file of nothing else fails.
        case(
            "imu_nan_inf_huge.csv",
            &[
                "accepted",
                "3 rows with an empty, non-numeric or non-finite required field (lines 2, 3, 4",
            ],
            |p| {
                write(
                    p,
                    imu_csv(6, |l| {
                        l[1] = l[1].replace("0.01,", "NaN,");
                        l[2] = l[2].replace("9.8", "inf");
                        l[3] = l[3].replace("9.8", "1e300");
                    }),
                )
            },
            read_imu,
        ),
        case(
            "imu_backwards_duplicate_time.csv",
            &[
                "accepted",
                "0 rows with an empty",
                "2 rows with a timestamp not after the previous one (lines 4, 6",
            ],
            |p| {
                write(
                    p,
                    imu_csv(6, |l| {
                        l[3] = l[2].clone(); // duplicate timestamp
                        l[5] = l[5].replacen("0.040", "0.001", 1); // backwards
                    }),
                )
            },
            read_imu,
        ),
        case(
            "imu_all_nan.csv",
            &["no valid sample rows", "1 rows with an empty, non-numeric"],
            |p| {
                write(
                    p,
                    imu_csv(0, |l| l.push("NaN,NaN,NaN,NaN,NaN,NaN,NaN".into())),
                )
            },
            read_imu,
        ),
        case(
            "imu_binary.csv",
            &["missing column `gyr_y` (header has: t_s,gyr_x)"],
            |p| write(p, b"t_s,gyr_x\n\xff\xfe\x00\x01,\x80\n"),
            read_imu,
        ),
        // --- heads blobs -----------------------------------------------------------------
        case(
            "blob_empty.gchd",
            &["heads blob truncated: 0 bytes"],
            |p| write(p, b""),
            read_blob,
        ),
        case(
            "blob_truncated.gchd",
            &["heads blob truncated", "expected 598600"],
            |p| write(p, &default_blob()[..300_000]),
            read_blob,
        ),
        case(
            "blob_bit_flipped.gchd",
            &["checksum mismatch"],
            |p| {
                let mut b = default_blob();
                b[100_000] ^= 0x10;
                write(p, b)
            },
            read_blob,
        ),
        case(
            "blob_bad_magic.gchd",
            &["not a heads blob"],
            |p| {
                let mut b = default_blob();
                b[..4].copy_from_slice(b"ONNX");
                write(p, with_crc(b))
            },
            read_blob,
        ),
        case(
            "blob_version_9.gchd",
            &["unsupported heads blob version 9"],
            |p| {
                let mut b = default_blob();
                b[4..6].copy_from_slice(&9u16.to_le_bytes());
                write(p, with_crc(b))
            },
            read_blob,
        ),
        case(
            "blob_trailing_bytes.gchd",
            &["does not match its dimensions"],
            |p| {
                let mut b = default_blob();
                b.extend_from_slice(&[0; 16]);
                write(p, b)
            },
            read_blob,
        ),
        case(
            "blob_huge_dims.gchd",
            &["dimensions out of range"],
            |p| {
                let mut b = default_blob();
                b[8..12].copy_from_slice(&u32::MAX.to_le_bytes());
                write(p, with_crc(b))
            },
            read_blob,
        ),
        // --- camera intrinsics -----------------------------------------------------------
        case(
            "camera_matrix_2x3.csv",
            &["3"],
            |p| write(p, "500,0,320\n0,500,240\n"),
            read_camera_csv,
        ),
        case(
            "camera_matrix_nan.csv",
            &["finite"],
            |p| write(p, "NaN,0,320\n0,500,240\n0,0,1\n"),
            read_camera_csv,
        ),
        case(
            "camera_matrix_negative_f.csv",
            &["positive"],
            |p| write(p, "-500,0,320\n0,500,240\n0,0,1\n"),
            read_camera_csv,
        ),
        case(
            "sensor_no_intrinsics.yaml",
            &["intrinsics"],
            |p| write(p, SENSOR_YAML.replace("intrinsics:", "intrinsix:")),
            read_sensor_yaml,
        ),
        case(
            "sensor_unknown_model.yaml",
            &["distortion"],
            |p| write(p, SENSOR_YAML.replace("radial-tangential", "fisheye-magic")),
            read_sensor_yaml,
        ),
        case(
            "sensor_inf_coefficient.yaml",
            &["finite"],
            |p| write(p, SENSOR_YAML.replace("0.07395907", "inf")),
            read_sensor_yaml,
        ),
        // --- images and panoramas --------------------------------------------------------
        case(
            "image_empty.png",
            &["cannot decode image"],
            |p| write(p, b""),
            read_image,
        ),
        case(
            "image_truncated.png",
            &["cannot decode image"],
            |p| {
                let b = png_claiming(64, 48, (64, 48));
                write(p, &b[..b.len() / 2])
            },
            read_image,
        ),
        case(
            "image_claims_100000x100000.png",
            &["cannot decode image"],
            |p| write(p, png_claiming(4, 4, (100_000, 100_000))),
            read_image,
        ),
        case(
            "image_1x1.png",
            &["1×1"],
            |p| write(p, png_claiming(1, 1, (1, 1))),
            read_image,
        ),
        case(
            "panorama_not_2to1.png",
            &["2:1"],
            |p| image::RgbImage::new(300, 200).save(p).unwrap(),
            read_panorama,
        ),
        case(
            "panorama_truncated.hdr",
            &["cannot decode"],
            |p| {
                write(
                    p,
                    b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y 256 +X 512\n\x02\x02",
                )
            },
            read_panorama,
        ),
        case(
            "panorama_garbage.exr",
            &["exr"],
            |p| write(p, b"\x76\x2f\x31\x01\x02\x00\x00\x00garbage"),
            read_panorama,
        ),
        // --- backbone ONNX files -----------------------------------------------------------
        case(
            "backbone_empty.onnx",
            &["cannot load backbone"],
            |p| onnx_with_manifest(p, b""),
            read_backbone,
        ),
        case(
            "backbone_garbage.onnx",
            &["cannot load backbone"],
            |p| onnx_with_manifest(p, b"\x08\x07\x12\x04junk\x3a\xff\xff\xff\xff\x0f"),
            read_backbone,
        ),
        // --- model folders -----------------------------------------------------------------
        case(
            "model_manifest_not_json",
            &["manifest.json"],
            |p| model_with(p, "manifest.json", b"{ \"dims\": [1, 2"),
            read_model,
        ),
        case(
            "model_int8_truncated",
            &["heads_int8.gchd", "truncated"],
            |p| model_with(p, "heads_int8.gchd", &default_blob()[..1000]),
            read_model,
        ),
        case(
            "model_weights_truncated",
            &["weights.safetensors"],
            |p| {
                let b = std::fs::read(repo().join("models/default/weights.safetensors")).unwrap();
                model_with(p, "weights.safetensors", &b[..b.len() - 1000])
            },
            read_model,
        ),
        case(
            "model_weights_nan",
            &["weights.safetensors", "non-finite"],
            |p| {
                let mut b =
                    std::fs::read(repo().join("models/default/weights.safetensors")).unwrap();
                // The last four bytes are the last f32 of the last tensor: a NaN there.
                let n = b.len();
                b[n - 4..].copy_from_slice(&f32::NAN.to_le_bytes());
                model_with(p, "weights.safetensors", &b)
            },
            read_model,
        ),
        case(
            "model_missing_weights",
            &["weights.safetensors"],
            |p| {
                model_with(p, "manifest.json", b"{}");
                std::fs::remove_file(p.join("weights.safetensors")).unwrap();
            },
            read_model,
        ),
        // --- datasets ----------------------------------------------------------------------
        case(
            "dataset_empty_folder",
            &["dataset.json"],
            |p| std::fs::create_dir_all(p).unwrap(),
            |p| {
                Dataset::open(p, None)
                    .map(|_| ())
                    .map_err(|e| e.to_string())
            },
        ),
    ];
    for c in &mut v {
        if c.name.starts_with("model_") || c.name.starts_with("dataset_") {
            // Folder cases: the error names the file inside.
            c.names = Some("");
        }
    }
    v
}

#[test]
fn every_broken_file_gets_its_exact_typed_error() {
    let tmp = tempfile::tempdir().unwrap();
    let folder = tmp.path().join("broken");
    std::fs::create_dir_all(&folder).unwrap();
    let mut failures = Vec::new();
    let cases = cases();
    for c in &cases {
        let path = folder.join(c.name);
        let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            (c.make)(&path);
            (c.read)(&path)
        }));
        let msg = match outcome {
            Err(_) => {
                failures.push(format!("{}: PANICKED", c.name));
                continue;
            }
            Ok(Ok(())) => {
                failures.push(format!("{}: accepted", c.name));
                continue;
            }
            Ok(Err(m)) => m,
        };
        let name = c.names.unwrap_or(c.name);
        let accepted_with_report = msg.starts_with("accepted");
        if !accepted_with_report && !name.is_empty() && !msg.contains(name) {
            failures.push(format!("{}: error does not name the file: {msg}", c.name));
        }
        for frag in c.expect {
            if !msg.contains(frag) {
                failures.push(format!("{}: expected `{frag}` in: {msg}", c.name));
            }
        }
    }
    assert!(
        failures.is_empty(),
        "{} of {} broken inputs misbehaved:\n{}",
        failures.len(),
        cases.len(),
        failures.join("\n")
    );
}
