//! Decoding frames (PNG, JPEG) into RGB8 with clear errors for what the backbone cannot use.
//!
//! 8-bit grayscale frames (EuRoC's and TUM-VI's monochrome cameras) are accepted and replicated
//! into the three channels, the usual way to feed a monochrome image to an ImageNet network;
//! 16-bit and float images are refused.

use std::path::{Path, PathBuf};

use image::{ColorType, DynamicImage, ImageReader};

/// An RGB8 frame, row-major, interleaved.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RgbFrame {
    pub width: usize,
    pub height: usize,
    pub data: Vec<u8>,
}

/// Why an image file cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ImageInputError {
    #[error("cannot open image {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot decode image {path} (unreadable or truncated): {message}")]
    Decode { path: PathBuf, message: String },
    #[error("image {path} is {color:?}; only 8-bit grayscale is supported, not 16-bit")]
    Grayscale { path: PathBuf, color: ColorType },
    #[error(
        "image {path} is {color:?}; only 8 bits per channel are supported, not 16-bit or float"
    )]
    Depth { path: PathBuf, color: ColorType },
    #[error("image {path} is {color:?}, which is not supported")]
    Color { path: PathBuf, color: ColorType },
    #[error("image {path} is empty or too small ({width}×{height})")]
    Size {
        path: PathBuf,
        width: usize,
        height: usize,
    },
}

/// Loads an 8-bit RGB, RGBA (alpha dropped) or grayscale (replicated) image from a file.
pub fn load_rgb8(path: &Path) -> Result<RgbFrame, ImageInputError> {
    let reader = ImageReader::open(path)
        .map_err(|source| ImageInputError::Io {
            path: path.to_path_buf(),
            source,
        })?
        .with_guessed_format()
        .map_err(|source| ImageInputError::Io {
            path: path.to_path_buf(),
            source,
        })?;
    let img = reader.decode().map_err(|e| ImageInputError::Decode {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    from_dynamic(img, path)
}

fn from_dynamic(img: DynamicImage, path: &Path) -> Result<RgbFrame, ImageInputError> {
    let color = img.color();
    let p = path.to_path_buf();
    let rgb = match color {
        ColorType::Rgb8 => img.into_rgb8(),
        ColorType::Rgba8 | ColorType::L8 | ColorType::La8 => img.to_rgb8(),
        ColorType::L16 | ColorType::La16 => {
            return Err(ImageInputError::Grayscale { path: p, color });
        }
        ColorType::Rgb16 | ColorType::Rgba16 | ColorType::Rgb32F | ColorType::Rgba32F => {
            return Err(ImageInputError::Depth { path: p, color });
        }
        _ => return Err(ImageInputError::Color { path: p, color }),
    };
    let (width, height) = (rgb.width() as usize, rgb.height() as usize);
    if width < 2 || height < 2 {
        return Err(ImageInputError::Size {
            path: p,
            width,
            height,
        });
    }
    Ok(RgbFrame {
        width,
        height,
        data: rgb.into_raw(),
    })
}
