//! `rgb.mp4`: the Stray Scanner app stores a recording's frames as one HEVC video. Reading and
//! writing it goes through the `ffmpeg` program (Debian's `ffmpeg` package), not a linked
//! codec library: `$GRAVCAL_FFMPEG` names the program, else `ffmpeg` on `PATH`.
//!
//! Decoding writes every frame as a PNG into a cache folder keyed by the video's sha256
//! (`$GRAVCAL_HOME/video-frames/<sha256>/000000.png …`), made in a temporary folder and renamed
//! into place, so a killed decode is never mistaken for a finished one and a video is decoded
//! once. Encoding writes HEVC (`libx265`, tagged `hvc1` as Apple writes it) into a temporary
//! file beside the target, renamed when ffmpeg succeeded.
use std::path::{Path, PathBuf};
use std::process::Command;

/// Why a video could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum VideoError {
    /// No ffmpeg program.
    #[error(
        "{video}: reading or writing rgb.mp4 needs the ffmpeg program, which was not found \
         ({program}: {source}); install it (Debian: apt-get install ffmpeg), set GRAVCAL_FFMPEG \
         to its path, or export the frames as an rgb/ folder of images"
    )]
    NoFfmpeg {
        /// The video.
        video: PathBuf,
        /// The program tried.
        program: String,
        /// The cause.
        source: std::io::Error,
    },
    /// ffmpeg ran and failed.
    #[error("{video}: ffmpeg failed ({status}): {stderr}")]
    Ffmpeg {
        /// The video.
        video: PathBuf,
        /// Exit status.
        status: String,
        /// What ffmpeg printed.
        stderr: String,
    },
    /// Reading or writing a file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The frames cannot be encoded as asked.
    #[error("{path}: {message}")]
    Invalid {
        /// The file or folder.
        path: PathBuf,
        /// What was wrong.
        message: String,
    },
}

fn io_at(path: &Path) -> impl FnOnce(std::io::Error) -> VideoError + '_ {
    move |source| VideoError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// The ffmpeg program: `$GRAVCAL_FFMPEG`, else `ffmpeg`.
pub fn ffmpeg_program() -> String {
    std::env::var("GRAVCAL_FFMPEG")
        .ok()
        .filter(|s| !s.is_empty())
        .unwrap_or_else(|| "ffmpeg".to_string())
}

/// Whether the ffmpeg program runs (`ffmpeg -version`).
pub fn ffmpeg_available() -> bool {
    Command::new(ffmpeg_program())
        .arg("-version")
        .output()
        .is_ok_and(|o| o.status.success())
}

fn run_ffmpeg(video: &Path, args: &[&std::ffi::OsStr]) -> Result<(), VideoError> {
    run_program(&ffmpeg_program(), video, args)
}

fn run_program(program: &str, video: &Path, args: &[&std::ffi::OsStr]) -> Result<(), VideoError> {
    let out = Command::new(program)
        .args(["-nostdin", "-hide_banner", "-loglevel", "error"])
        .args(args)
        .output()
        .map_err(|source| VideoError::NoFfmpeg {
            video: video.to_path_buf(),
            program: program.to_string(),
            source,
        })?;
    if !out.status.success() {
        let stderr = String::from_utf8_lossy(&out.stderr);
        let stderr: String = stderr.trim().chars().take(2000).collect();
        return Err(VideoError::Ffmpeg {
            video: video.to_path_buf(),
            status: out.status.to_string(),
            stderr,
        });
    }
    Ok(())
}

/// The PNG frames of a decoded folder, in order.
fn list_frames(dir: &Path) -> Result<Vec<PathBuf>, VideoError> {
    let mut frames: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(io_at(dir))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "png"))
        .collect();
    frames.sort();
    Ok(frames)
}

/// Folder under which decoded videos are cached: `$GRAVCAL_HOME/video-frames`.
pub fn default_cache_dir() -> Result<PathBuf, VideoError> {
    crate::backbone::assets::gravcal_home()
        .map(|h| h.join("video-frames"))
        .map_err(|e| VideoError::Invalid {
            path: PathBuf::from("$GRAVCAL_HOME"),
            message: e.to_string(),
        })
}

/// Decodes every frame of `video` into PNGs under `cache/<sha256 of the video>/` (once; a
/// later call finds them) and returns their paths in frame order.
pub fn decode_frames(video: &Path, cache: &Path) -> Result<Vec<PathBuf>, VideoError> {
    let sha = crate::backbone::assets::sha256_file(video).map_err(|e| VideoError::Invalid {
        path: video.to_path_buf(),
        message: e.to_string(),
    })?;
    let dir = cache.join(&sha);
    if dir.is_dir() {
        return list_frames(&dir);
    }
    std::fs::create_dir_all(cache).map_err(io_at(cache))?;
    let tmp = tempfile::Builder::new()
        .prefix(".decoding-")
        .tempdir_in(cache)
        .map_err(io_at(cache))?;
    let pattern = tmp.path().join("%06d.png");
    run_ffmpeg(
        video,
        &[
            "-i".as_ref(),
            video.as_os_str(),
            "-fps_mode".as_ref(),
            "passthrough".as_ref(),
            "-start_number".as_ref(),
            "0".as_ref(),
            pattern.as_os_str(),
        ],
    )?;
    crate::atomic::set_public_dir_permissions(tmp.path()).map_err(io_at(tmp.path()))?;
    let tmp_path = tmp.keep();
    match std::fs::rename(&tmp_path, &dir) {
        Ok(()) => {}
        // Another process finished the same video first: use its frames.
        Err(_) if dir.is_dir() => {
            let _ = std::fs::remove_dir_all(&tmp_path);
        }
        Err(e) => {
            let _ = std::fs::remove_dir_all(&tmp_path);
            return Err(VideoError::Io {
                path: dir,
                source: e,
            });
        }
    }
    list_frames(&dir)
}

/// Encodes the images `frames` (all of one size, even width and height, any format ffmpeg
/// reads) as an HEVC `video` at `fps` frames per second, atomically.
pub fn encode_frames(frames: &[PathBuf], fps: f64, video: &Path) -> Result<(), VideoError> {
    if frames.is_empty() {
        return Err(VideoError::Invalid {
            path: video.to_path_buf(),
            message: "no frames to encode".into(),
        });
    }
    if !(fps.is_finite() && fps > 0.0) {
        return Err(VideoError::Invalid {
            path: video.to_path_buf(),
            message: format!("frame rate {fps} is not positive"),
        });
    }
    let (w, h) = image::image_dimensions(&frames[0]).map_err(|e| VideoError::Invalid {
        path: frames[0].clone(),
        message: e.to_string(),
    })?;
    if w % 2 != 0 || h % 2 != 0 {
        return Err(VideoError::Invalid {
            path: video.to_path_buf(),
            message: format!("HEVC 4:2:0 needs even frame sizes, not {w}×{h}"),
        });
    }
    let dir = match video.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    std::fs::create_dir_all(&dir).map_err(io_at(&dir))?;
    // ffmpeg's concat demuxer reads the list of frames in order, whatever their names.
    let work = tempfile::Builder::new()
        .prefix(".encoding-")
        .tempdir_in(&dir)
        .map_err(io_at(&dir))?;
    let list = work.path().join("frames.txt");
    let mut text = String::from("ffconcat version 1.0\n");
    for f in frames {
        let abs = std::path::absolute(f).map_err(io_at(f))?;
        let quoted = abs.to_string_lossy().replace('\'', "'\\''");
        text.push_str(&format!("file '{quoted}'\nduration {}\n", 1.0 / fps));
    }
    std::fs::write(&list, text).map_err(io_at(&list))?;
    let out = work.path().join("rgb.mp4");
    let rate = format!("{fps}");
    run_ffmpeg(
        video,
        &[
            "-f".as_ref(),
            "concat".as_ref(),
            "-safe".as_ref(),
            "0".as_ref(),
            "-i".as_ref(),
            list.as_os_str(),
            "-fps_mode".as_ref(),
            "cfr".as_ref(),
            "-r".as_ref(),
            rate.as_ref(),
            "-c:v".as_ref(),
            "libx265".as_ref(),
            "-x265-params".as_ref(),
            "log-level=error".as_ref(),
            "-crf".as_ref(),
            "18".as_ref(),
            "-tag:v".as_ref(),
            "hvc1".as_ref(),
            "-pix_fmt".as_ref(),
            "yuv420p".as_ref(),
            "-frames:v".as_ref(),
            frames.len().to_string().as_ref(),
            "-f".as_ref(),
            "mp4".as_ref(),
            out.as_os_str(),
        ],
    )?;
    std::fs::rename(&out, video).map_err(io_at(video))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn missing_ffmpeg_is_a_clear_error() {
        let dir = tempfile::tempdir().unwrap();
        let video = dir.path().join("rgb.mp4");
        std::fs::write(&video, b"not a video").unwrap();
        let err = run_program("/nonexistent/ffmpeg", &video, &["-version".as_ref()]).unwrap_err();
        let msg = err.to_string();
        assert!(matches!(err, VideoError::NoFfmpeg { .. }), "{msg}");
        assert!(
            msg.contains("apt-get install ffmpeg") && msg.contains("rgb.mp4"),
            "{msg}"
        );
    }

    #[test]
    fn encode_refuses_what_hevc_cannot_hold() {
        let dir = tempfile::tempdir().unwrap();
        let video = dir.path().join("rgb.mp4");
        assert!(matches!(
            encode_frames(&[], 30.0, &video),
            Err(VideoError::Invalid { .. })
        ));
        let odd = dir.path().join("000000.png");
        image::RgbImage::new(5, 4).save(&odd).unwrap();
        let err = encode_frames(std::slice::from_ref(&odd), 30.0, &video).unwrap_err();
        assert!(err.to_string().contains("even"), "{err}");
        let err = encode_frames(&[odd], f64::NAN, &video).unwrap_err();
        assert!(err.to_string().contains("frame rate"), "{err}");
        assert!(!video.exists());
    }
}
