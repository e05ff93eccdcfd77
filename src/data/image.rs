//! Camera images: `image_2/NNNNNN.png` (8-bit RGB) and 16-bit depth PNGs
//! (metres x 256, 0 = no depth, the KITTI depth-benchmark encoding).
//!
//! Image sizes vary by sequence (1241x376 for KITTI 00-02, 1226x370 for 04-12, 1408x376
//! for KITTI-360): they are read from the file, never assumed.
use std::io::Cursor;
use std::path::Path;

use image::{DynamicImage, ImageFormat, ImageReader};

use super::atomic::write_atomic;
use super::error::{read_file, DataError};

/// An 8-bit RGB image, row-major, 3 bytes a pixel.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RgbImage {
    pub width: u32,
    pub height: u32,
    pub data: Vec<u8>,
}

/// A depth map in metres, row-major; 0 means no depth.
#[derive(Clone, Debug, PartialEq)]
pub struct DepthImage {
    pub width: u32,
    pub height: u32,
    pub metres: Vec<f32>,
}

/// Depth PNG scale: stored value = metres x 256.
pub const DEPTH_SCALE: f32 = 256.0;

/// Width and height of an image file, from its header only.
pub fn image_size(path: &Path) -> Result<(u32, u32), DataError> {
    let bytes = read_file(path)?;
    reader(&bytes, path)?
        .into_dimensions()
        .map_err(|e| DataError::format(path, format!("not a readable image: {e}")))
}

/// Reads an 8-bit colour or grey image as RGB (grey is replicated, alpha dropped).
/// A 16-bit image is an error: it is probably a depth map.
pub fn read_rgb(path: &Path) -> Result<RgbImage, DataError> {
    decode_rgb(&read_file(path)?, path)
}

/// [`read_rgb`] of encoded bytes; `path` names them in errors.
pub fn decode_rgb(bytes: &[u8], path: &Path) -> Result<RgbImage, DataError> {
    let img = reader(bytes, path)?
        .decode()
        .map_err(|e| DataError::format(path, format!("not a readable image: {e}")))?;
    match img {
        DynamicImage::ImageRgb8(_)
        | DynamicImage::ImageRgba8(_)
        | DynamicImage::ImageLuma8(_)
        | DynamicImage::ImageLumaA8(_) => {}
        other => {
            return Err(DataError::format(
                path,
                format!("expected an 8-bit RGB image, found {:?}", other.color()),
            ))
        }
    }
    let rgb = img.into_rgb8();
    Ok(RgbImage {
        width: rgb.width(),
        height: rgb.height(),
        data: rgb.into_raw(),
    })
}

/// Writes an RGB image as PNG atomically.
pub fn write_rgb_png(path: &Path, img: &RgbImage) -> Result<(), DataError> {
    let buf = image::RgbImage::from_raw(img.width, img.height, img.data.clone())
        .ok_or_else(|| wrong_buffer(path, img.width, img.height, 3, img.data.len()))?;
    write_png(path, DynamicImage::ImageRgb8(buf))
}

/// Reads a 16-bit grey depth PNG into metres (value / 256).
pub fn read_depth_png(path: &Path) -> Result<DepthImage, DataError> {
    let img = decode(path)?;
    let DynamicImage::ImageLuma16(grey) = img else {
        return Err(DataError::format(
            path,
            format!(
                "expected a 16-bit greyscale depth PNG, found {:?}",
                img.color()
            ),
        ));
    };
    Ok(DepthImage {
        width: grey.width(),
        height: grey.height(),
        metres: grey
            .as_raw()
            .iter()
            .map(|&v| f32::from(v) / DEPTH_SCALE)
            .collect(),
    })
}

/// Writes a depth map as a 16-bit PNG (metres x 256, rounded, clamped to the u16 range;
/// negative or non-finite depths become 0 = no depth) atomically.
pub fn write_depth_png(path: &Path, depth: &DepthImage) -> Result<(), DataError> {
    write_scaled_u16_png(path, depth.width, depth.height, &depth.metres)
}

/// Writes a disparity map in the KITTI stereo-benchmark encoding: 16-bit PNG, pixels
/// x 256, 0 = invalid (negative values, as this crate marks invalid pixels, become 0).
pub fn write_disparity_png(
    path: &Path,
    width: u32,
    height: u32,
    disparity: &[f32],
) -> Result<(), DataError> {
    write_scaled_u16_png(path, width, height, disparity)
}

/// Values x 256, rounded, clamped to u16, non-positive or non-finite as 0.
fn write_scaled_u16_png(path: &Path, width: u32, height: u32, v: &[f32]) -> Result<(), DataError> {
    let values: Vec<u16> = v
        .iter()
        .map(|&m| {
            if m.is_finite() && m > 0.0 {
                (m * DEPTH_SCALE).round().min(f32::from(u16::MAX)) as u16
            } else {
                0
            }
        })
        .collect();
    let len = values.len();
    let buf = image::ImageBuffer::<image::Luma<u16>, _>::from_raw(width, height, values)
        .ok_or_else(|| wrong_buffer(path, width, height, 1, len))?;
    write_png(path, DynamicImage::ImageLuma16(buf))
}

fn reader<'a>(bytes: &'a [u8], path: &Path) -> Result<ImageReader<Cursor<&'a [u8]>>, DataError> {
    ImageReader::new(Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| DataError::io(path, e))
}

fn decode(path: &Path) -> Result<DynamicImage, DataError> {
    let bytes = read_file(path)?;
    reader(&bytes, path)?
        .decode()
        .map_err(|e| DataError::format(path, format!("not a readable image: {e}")))
}

fn write_png(path: &Path, img: DynamicImage) -> Result<(), DataError> {
    let mut bytes = Vec::new();
    img.write_to(&mut Cursor::new(&mut bytes), ImageFormat::Png)
        .map_err(|e| DataError::format(path, format!("PNG encoding failed: {e}")))?;
    write_atomic(path, &bytes)
}

fn wrong_buffer(path: &Path, w: u32, h: u32, channels: usize, len: usize) -> DataError {
    DataError::format(
        path,
        format!(
            "refusing to write a {w}x{h} image from {len} values (expected {})",
            w as usize * h as usize * channels
        ),
    )
}
