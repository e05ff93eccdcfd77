//! Image normalisation (SPEC §4.1 step 1): crop the top-left `height x width`, scale
//! to [0, 1], subtract the ImageNet mean and divide by its std.

use super::launch::{Bind, Launch};
use super::{op_err, OpError};
use crate::tensor::HostTensor;

pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// Input: `[H0, W0]` u32 pixels packed `r | g << 8 | b << 16`; output `[3, height, width]`.
#[derive(Clone, Copy, Debug)]
pub struct ImageNormalize {
    pub height: usize,
    pub width: usize,
}

/// Packs 8-bit RGB rows into the u32 pixels the op takes.
pub fn pack_rgb(width: usize, height: usize, rgb: &[u8]) -> HostTensor {
    let px = rgb
        .chunks_exact(3)
        .map(|p| p[0] as u32 | (p[1] as u32) << 8 | (p[2] as u32) << 16)
        .collect();
    HostTensor::u32(&[height, width], px)
}

impl ImageNormalize {
    pub fn out_shape(&self, x: &[usize]) -> Result<Vec<usize>, OpError> {
        if x.len() != 2 || x[0] < self.height || x[1] < self.width {
            return op_err(format!(
                "image of {:?} pixels is smaller than the config's crop {}x{} (rows x columns)",
                x, self.height, self.width
            ));
        }
        Ok(vec![3, self.height, self.width])
    }

    pub fn cpu(&self, x: &HostTensor) -> HostTensor {
        let w0 = x.shape[1];
        let px = x.as_u32();
        let mut y = Vec::with_capacity(3 * self.height * self.width);
        for c in 0..3 {
            for r in 0..self.height {
                for col in 0..self.width {
                    let v = ((px[r * w0 + col] >> (8 * c)) & 255) as f32 / 255.0;
                    y.push((v - IMAGENET_MEAN[c]) / IMAGENET_STD[c]);
                }
            }
        }
        HostTensor::f32(&[3, self.height, self.width], y)
    }

    pub fn launch(&self, x: &[usize]) -> Launch {
        Launch::new(
            "image.wgsl",
            "main",
            &[x[1] as u32, self.height as u32, self.width as u32],
        )
        .bind(Bind::Input { input: 0, part: 0 })
        .bind(Bind::Output { output: 0, part: 0 })
        .threads((3 * self.height * self.width) as u64)
    }
}
