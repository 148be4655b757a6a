//! Writes the firmware example's assets: `gravcal-firmware-assets DIR` writes
//! `heads_int8.bin`, `heads_f32.bin`, `frames.bin` and `expected-output.txt` into `DIR`
//! (atomically, each file renamed into place). See `gravcal_host::firmware_assets`.
use gravcal_host::atomic::write_atomic;
use gravcal_host::firmware_assets::generate;
use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

fn main() -> ExitCode {
    let Some(dir) = std::env::args_os().nth(1).map(PathBuf::from) else {
        eprintln!("usage: gravcal-firmware-assets DIR");
        return ExitCode::from(2);
    };
    let assets = match generate() {
        Ok(a) => a,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::FAILURE;
        }
    };
    let files: [(&str, &[u8]); 4] = [
        ("heads_int8.bin", &assets.heads_int8),
        ("heads_f32.bin", &assets.heads_f32),
        ("frames.bin", &assets.frames),
        ("expected-output.txt", assets.expected_output.as_bytes()),
    ];
    for (name, bytes) in files {
        let path = dir.join(name);
        if let Err(e) = write_atomic(&path, |w| -> std::io::Result<()> { w.write_all(bytes) }) {
            eprintln!("error writing {}: {e}", path.display());
            return ExitCode::FAILURE;
        }
        println!("{} ({} bytes)", path.display(), bytes.len());
    }
    ExitCode::SUCCESS
}
