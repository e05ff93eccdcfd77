//! SPEC §4.1, the image encoder: normalisation, ResNet-50-style stem and layer1..3
//! of bottlenecks, single-level FPN neck.

use super::build::{Builder, Post, LINEAR, RELU};
use super::config::Config;
use crate::graph::{GraphError, ValueId};
use crate::ops::image::ImageNormalize;
use crate::ops::pool::MaxPool2d;

/// `pixels [H, W]` (packed RGB, already the config's crop) -> `F_img [C, Hf, Wf]`.
pub fn encoder(b: &mut Builder, cfg: &Config, pixels: ValueId) -> Result<ValueId, GraphError> {
    let norm = ImageNormalize {
        height: cfg.image_height,
        width: cfg.image_width,
    };
    let x = b.add("image.normalize", norm, &[pixels])?;
    let x = b.conv_bn("image.stem.conv", "image.stem.bn", x, 2, 3, RELU)?;
    let pool = MaxPool2d {
        kernel: 3,
        stride: 2,
        padding: 1,
    };
    let mut x = b.add("image.stem.pool", pool, &[x])?;
    for (layer, &blocks) in cfg.backbone_blocks.iter().enumerate() {
        for block in 0..blocks {
            let stride = if layer > 0 && block == 0 { 2 } else { 1 };
            x = bottleneck(
                b,
                &format!("image.layer{}.{block}", layer + 1),
                x,
                stride,
                block == 0,
            )?;
        }
    }
    let x = b.conv_bias("image.fpn.lateral", x, 0, LINEAR)?;
    let f = b.conv_bias("image.fpn.out", x, 1, LINEAR)?;
    Ok(b.stage("F_img", f))
}

/// 1x1, 3x3 (with the stride), 1x1 (expansion 4) + shortcut, ReLU after the add.
fn bottleneck(
    b: &mut Builder,
    p: &str,
    x: ValueId,
    stride: usize,
    project: bool,
) -> Result<ValueId, GraphError> {
    let shortcut = if project {
        b.conv_bn(
            &format!("{p}.downsample.conv"),
            &format!("{p}.downsample.bn"),
            x,
            stride,
            0,
            LINEAR,
        )?
    } else {
        x
    };
    let h = b.conv_bn(&format!("{p}.conv1"), &format!("{p}.bn1"), x, 1, 0, RELU)?;
    let h = b.conv_bn(
        &format!("{p}.conv2"),
        &format!("{p}.bn2"),
        h,
        stride,
        1,
        RELU,
    )?;
    let post = Post {
        relu: true,
        residual: Some(shortcut),
    };
    b.conv_bn(&format!("{p}.conv3"), &format!("{p}.bn3"), h, 1, 0, post)
}
