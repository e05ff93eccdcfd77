//! Image normalisation (SPEC §4.1 step 1): crop the top-left `height x width`, scale
//! to [0, 1], subtract the ImageNet mean and divide by its std.

use bytemuck::{Pod, Zeroable};

use super::contract::{InputDtype, InputMeta, Launches, OpKernel, OutputMeta};
use super::launch::{DeviceCaps, Launch, TensorDesc};
use super::{op_err, OpError};
use crate::tensor::{DType, HostTensor};

pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// Input: `[H0, W0]` u32 pixels packed `r | g << 8 | b << 16`; output `[3, height, width]`.
#[derive(Clone, Copy, Debug)]
pub struct ImageNormalize {
    pub height: usize,
    pub width: usize,
}

/// The uniform of image.wgsl: the input's row length, the crop.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    w0: u32,
    h: u32,
    w: u32,
}

/// Packs 8-bit RGB rows into the u32 pixels the op takes.
pub fn pack_rgb(width: usize, height: usize, rgb: &[u8]) -> HostTensor {
    let px = rgb
        .chunks_exact(3)
        .map(|p| p[0] as u32 | (p[1] as u32) << 8 | (p[2] as u32) << 16)
        .collect();
    HostTensor::u32(&[height, width], px)
}

impl OpKernel for ImageNormalize {
    fn name(&self) -> &'static str {
        "image_norm"
    }
    fn input_dtype(&self, _i: usize) -> InputDtype {
        InputDtype::Own
    }
    fn infer(&self, ins: &[InputMeta]) -> Result<Vec<OutputMeta>, OpError> {
        let (x, dtype) = ins[0];
        if dtype != DType::U32 {
            return op_err("image_norm takes u32 packed RGB pixels");
        }
        if x.len() != 2 || x[0] < self.height || x[1] < self.width {
            return op_err(format!(
                "image of {:?} pixels is smaller than the config's crop {}x{} (rows x columns)",
                x, self.height, self.width
            ));
        }
        Ok(vec![(vec![3, self.height, self.width], DType::F32)])
    }

    fn cpu(&self, ins: &[&HostTensor]) -> Vec<HostTensor> {
        let x = ins[0];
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
        vec![HostTensor::f32(&[3, self.height, self.width], y)]
    }

    fn launches(&self, ins: &[TensorDesc], _: &[TensorDesc], _: DeviceCaps) -> Launches {
        let params = Params {
            w0: ins[0].shape[1] as u32,
            h: self.height as u32,
            w: self.width as u32,
        };
        Ok(vec![Launch::new("image.wgsl", "main", &params)
            .inputs(0..1)
            .outputs(0..1)
            .threads((3 * self.height * self.width) as u64)])
    }
}
