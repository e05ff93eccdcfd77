//! Bird's-eye and height-slice pictures of a class grid, drawn on the CPU: the quick
//! look `sphere demo` writes, and the 2D views of `sphere render`.

use crate::data::image::RgbImage;
use crate::data::labelmap::{LabelMap, IGNORE};

/// Background of empty columns.
pub const EMPTY_RGB: [u8; 3] = [24, 24, 28];

/// Top-down view: each (x, y) column shows its highest non-empty voxel's class colour,
/// darker the lower it is. x (forward) points up in the picture, y (left) to the left,
/// as seen from above. `scale` pixels per voxel.
pub fn birds_eye(labels: &[u8], dims: [usize; 3], map: &LabelMap, scale: usize) -> RgbImage {
    let [xn, yn, zn] = dims;
    let (w, h) = (yn * scale, xn * scale);
    let mut data = vec![0u8; w * h * 3];
    for x in 0..xn {
        for y in 0..yn {
            let mut rgb = EMPTY_RGB;
            for z in (0..zn).rev() {
                let c = labels[(x * yn + y) * zn + z];
                if c != 0 && c != IGNORE {
                    let base = map.class_rgb(c).unwrap_or([255, 255, 255]);
                    let shade = 0.45 + 0.55 * (z + 1) as f32 / zn as f32;
                    rgb = base.map(|v| (v as f32 * shade) as u8);
                    break;
                }
            }
            // Row 0 of the picture is the far end (x max); column 0 is the left (y max).
            let (py0, px0) = ((xn - 1 - x) * scale, (yn - 1 - y) * scale);
            for py in py0..py0 + scale {
                for px in px0..px0 + scale {
                    data[(py * w + px) * 3..(py * w + px) * 3 + 3].copy_from_slice(&rgb);
                }
            }
        }
    }
    RgbImage {
        width: w as u32,
        height: h as u32,
        data,
    }
}

/// One horizontal slice at height index `z`, same orientation as [`birds_eye`].
pub fn height_slice(
    labels: &[u8],
    dims: [usize; 3],
    map: &LabelMap,
    z: usize,
    scale: usize,
) -> RgbImage {
    let [xn, yn, zn] = dims;
    let mut only = vec![0u8; labels.len()];
    for x in 0..xn {
        for y in 0..yn {
            let i = (x * yn + y) * zn + z.min(zn - 1);
            only[i] = labels[i];
        }
    }
    birds_eye(&only, dims, map, scale)
}

/// Pictures side by side with a gap.
pub fn side_by_side(images: &[RgbImage], gap: usize) -> RgbImage {
    let h = images.iter().map(|i| i.height as usize).max().unwrap_or(0);
    let w: usize = images.iter().map(|i| i.width as usize).sum::<usize>()
        + gap * images.len().saturating_sub(1);
    let mut data = vec![255u8; w * h * 3];
    let mut x0 = 0;
    for img in images {
        let iw = img.width as usize;
        for r in 0..img.height as usize {
            let src = &img.data[r * iw * 3..(r + 1) * iw * 3];
            data[(r * w + x0) * 3..(r * w + x0 + iw) * 3].copy_from_slice(src);
        }
        x0 += iw + gap;
    }
    RgbImage {
        width: w as u32,
        height: h as u32,
        data,
    }
}
