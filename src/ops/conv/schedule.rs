//! Which kernel a convolution runs and how its work is cut into launches: pure
//! functions of the geometry, the tensors' parts and the device's caps.

use std::ops::Range;

use super::Geom;
use crate::ops::launch::{DeviceCaps, UNIFORM_ARRAY_FLOATS};

/// Output channels per block of conv_tiled.wgsl (its 16 accumulator rows).
pub const TILE_OC: usize = 16;
/// Floats in conv_tiled.wgsl's uniform weight array.
pub const TILE_WEIGHTS: usize = UNIFORM_ARRAY_FLOATS;

/// The kernel a convolution runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kernel {
    /// conv_tiled.wgsl (subgroups): `entry`, reading aligned vec4 input rows when
    /// `aligned` and storing each thread's 4 outputs as one vec4 when `out4` (output
    /// rows of a multiple of 4); a 1x1 stride-1 conv runs on its spatial axes
    /// flattened into one (`flat`).
    Tiled {
        entry: &'static str,
        aligned: bool,
        out4: bool,
        flat: bool,
    },
    /// pointwise.wgsl: a 1x1 stride-1 conv as one GEMM launch.
    Pointwise,
    /// conv.wgsl: any conv, one launch per (input part, output part).
    Direct,
}

/// The kernel for geometry `g` on a device with `caps`; `single`: input and output
/// each fit one storage binding.
pub fn kernel(g: &Geom, caps: DeviceCaps, single: bool) -> Kernel {
    let npos = g.positions();
    if caps.subgroups && TILE_OC * g.taps() <= TILE_WEIGHTS {
        let k1 = g.k == [1, 1, 1] && g.p == [0, 0, 0];
        let flat = g.is_pointwise();
        let (entry, aligned) = if k1 {
            // Flattened, the input row is all `npos` positions.
            ("main_k1", flat && npos.is_multiple_of(4))
        } else if g.k[2] == 3 && g.s[2] == 1 {
            ("main_k3s1", g.p[2] == 1 && g.i[2].is_multiple_of(4))
        } else if g.k[2] == 3 && g.s[2] == 2 {
            // Aligned: a thread's inputs 2 x0 .. 2 x0 + 7 are two whole vec4s of the row.
            ("main_k3s2", g.p[2] == 1 && g.i[2].is_multiple_of(8))
        } else if g.k[2] == 7 && g.s[2] == 2 {
            ("main_k7s2", false)
        } else {
            ("main", false)
        };
        let out_row = if flat { npos } else { g.o[2] };
        return Kernel::Tiled {
            entry,
            aligned,
            out4: out_row.is_multiple_of(4),
            flat,
        };
    }
    if g.is_pointwise() && single && g.ic.is_multiple_of(4) && npos.is_multiple_of(4) {
        return Kernel::Pointwise;
    }
    Kernel::Direct
}

/// Whether one block's weights for `ics` input channels of `taps` taps overflow the
/// tiled kernel's uniform array, so that the block runs in input-channel chunks.
pub fn overflows(ics: usize, taps: usize) -> bool {
    ics * taps * TILE_OC > TILE_WEIGHTS
}

/// One launch of conv_tiled.wgsl: `blocks` blocks of [`TILE_OC`] output channels from
/// block `block0`, over input channels `ic0..ic0 + ics` of input part `part`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TiledStep {
    pub part: usize,
    pub block0: usize,
    pub blocks: usize,
    pub ic0: usize,
    pub ics: usize,
    /// The first launch of its blocks (writes, does not accumulate).
    pub first: bool,
    /// The last launch of its blocks (applies the epilogue).
    pub last: bool,
}

/// The launches of one output part of `n_blocks` channel blocks over the input parts
/// `parts` (ranges of input channels), for a kernel window of `taps` taps, at most
/// `max_chunk` input channels a launch (those the scratch texture holds when the input
/// is staged; `usize::MAX`: no bound).
///
/// Several whole blocks share a launch when a block's weights for all of a part's
/// input channels fit the uniform array (small late layers: few positions, many
/// channels); otherwise one block a launch, in chunks of input channels. The launches
/// go part by part and chunk by chunk, every block of a chunk in turn, so that a
/// staged chunk is staged once. With `partial` sums (an f16 output) they go block by
/// block instead, so that one block's partial sums are finished before the next block
/// starts.
pub fn tiled_steps(
    n_blocks: usize,
    parts: &[Range<usize>],
    taps: usize,
    partial: bool,
    max_chunk: usize,
) -> Vec<TiledStep> {
    // Input channels per launch: all of a part's when a block's weights fit, else chunks.
    let chunk_of = |ics: usize| {
        let fit = if overflows(ics, taps) {
            TILE_WEIGHTS / (TILE_OC * taps)
        } else {
            ics
        };
        fit.min(max_chunk.max(1))
    };
    let step = |part: usize, block0: usize, blocks: usize, ic0: usize, chunk: usize| {
        let len = parts[part].len();
        let ics = chunk.min(len - ic0);
        TiledStep {
            part,
            block0,
            blocks,
            ic0,
            ics,
            first: part == 0 && ic0 == 0,
            last: part + 1 == parts.len() && ic0 + ics == len,
        }
    };
    let mut out = Vec::new();
    if partial && parts.len() > 1 {
        for b0 in 0..n_blocks {
            for (pi, ics) in parts.iter().enumerate() {
                let chunk = chunk_of(ics.len());
                for ic0 in (0..ics.len()).step_by(chunk) {
                    out.push(step(pi, b0, 1, ic0, chunk));
                }
            }
        }
    } else {
        for (pi, ics) in parts.iter().enumerate() {
            let chunk = chunk_of(ics.len());
            // Blocks a launch: as many as the uniform array holds for a chunk, but one
            // with partial sums over several chunks (the f32 scratch holds one block).
            let per_launch = if partial && chunk < ics.len() {
                1
            } else {
                (TILE_WEIGHTS / (chunk * taps * TILE_OC)).clamp(1, n_blocks)
            };
            // Chunk by chunk, every block of a chunk in turn (a staged chunk is staged
            // once), or with partial sums block by block.
            let blocks = (0..n_blocks).step_by(per_launch);
            let chunks = (0..ics.len()).step_by(chunk);
            let pairs: Vec<(usize, usize)> = if partial {
                blocks
                    .flat_map(|b| chunks.clone().map(move |c| (b, c)))
                    .collect()
            } else {
                chunks
                    .flat_map(|c| blocks.clone().map(move |b| (b, c)))
                    .collect()
            };
            for (b0, ic0) in pairs {
                out.push(step(pi, b0, per_launch.min(n_blocks - b0), ic0, chunk));
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn geom(ic: usize, i: [usize; 3], k: [usize; 3], s: [usize; 3], p: [usize; 3]) -> Geom {
        let o = [0, 1, 2].map(|a| (i[a] + 2 * p[a] - k[a]) / s[a] + 1);
        Geom {
            ic,
            oc: 32,
            i,
            o,
            k,
            s,
            p,
        }
    }

    const SUBGROUPS: DeviceCaps = DeviceCaps::with_subgroups(8);
    const PLAIN: DeviceCaps = DeviceCaps {
        subgroups: false,
        subgroup_max: 0,
    };

    #[test]
    fn the_kernel_follows_the_caps_and_the_shape() {
        let k3 = geom(8, [8, 8, 16], [3, 3, 3], [1, 1, 1], [1, 1, 1]);
        let tiled = |entry, aligned, out4, flat| Kernel::Tiled {
            entry,
            aligned,
            out4,
            flat,
        };
        assert_eq!(
            kernel(&k3, SUBGROUPS, true),
            tiled("main_k3s1", true, true, false)
        );
        assert_eq!(kernel(&k3, PLAIN, true), Kernel::Direct);
        // Width not a multiple of 4: the unaligned loads.
        let k3_odd = geom(8, [8, 8, 15], [3, 3, 3], [1, 1, 1], [1, 1, 1]);
        assert_eq!(
            kernel(&k3_odd, SUBGROUPS, true),
            tiled("main_k3s1", false, false, false)
        );
        // Stride 2: rows of a multiple of 8 read aligned vec4s.
        let strided = geom(8, [8, 8, 16], [3, 3, 3], [2, 2, 2], [1, 1, 1]);
        assert_eq!(
            kernel(&strided, SUBGROUPS, true),
            tiled("main_k3s2", true, true, false)
        );
        let strided_odd = geom(8, [8, 8, 12], [3, 3, 3], [2, 2, 2], [1, 1, 1]);
        assert_eq!(
            kernel(&strided_odd, SUBGROUPS, true),
            tiled("main_k3s2", false, false, false)
        );
        let stem = geom(3, [1, 37, 52], [1, 7, 7], [1, 2, 2], [0, 3, 3]);
        assert_eq!(
            kernel(&stem, SUBGROUPS, true),
            tiled("main_k7s2", false, false, false)
        );
        // Any other window or stride: the general kernel.
        let k5 = geom(3, [1, 37, 52], [1, 5, 5], [1, 2, 2], [0, 2, 2]);
        assert_eq!(
            kernel(&k5, SUBGROUPS, true),
            tiled("main", false, false, false)
        );
        // 1x1: flattened with stride 1, a GEMM without subgroups when it fits.
        let k1 = geom(8, [1, 6, 6], [1, 1, 1], [1, 1, 1], [0, 0, 0]);
        assert_eq!(
            kernel(&k1, SUBGROUPS, true),
            tiled("main_k1", true, true, true)
        );
        assert_eq!(kernel(&k1, PLAIN, true), Kernel::Pointwise);
        assert_eq!(kernel(&k1, PLAIN, false), Kernel::Direct);
        let k1_odd = geom(6, [1, 6, 6], [1, 1, 1], [1, 1, 1], [0, 0, 0]);
        assert_eq!(kernel(&k1_odd, PLAIN, true), Kernel::Direct);
        let k1_strided = geom(8, [1, 6, 6], [1, 1, 1], [1, 2, 2], [0, 0, 0]);
        assert_eq!(
            kernel(&k1_strided, SUBGROUPS, true),
            tiled("main_k1", false, false, false)
        );
        // A window whose 16 channels of weights overflow the uniform array.
        let huge = geom(1, [40, 40, 40], [11, 11, 11], [1, 1, 1], [0, 0, 0]);
        assert_eq!(kernel(&huge, SUBGROUPS, true), Kernel::Direct);
    }

    /// One input part of `ics` channels.
    fn parts(ics: usize) -> Vec<Range<usize>> {
        std::iter::once(0..ics).collect()
    }

    #[test]
    fn small_layers_share_launches_and_large_ones_chunk() {
        // 27 taps x 16 channels x 32 input channels = 13824 floats: every block fits,
        // one block a launch (two would not fit).
        let steps = tiled_steps(3, &parts(32), 27, false, usize::MAX);
        assert_eq!(steps.len(), 3);
        assert!(steps
            .iter()
            .all(|s| s.blocks == 1 && s.first && s.last && s.ics == 32));
        // 8 input channels: 4 blocks in one launch (3456 floats a block).
        let steps = tiled_steps(5, &parts(8), 27, false, usize::MAX);
        let blocks: Vec<_> = steps.iter().map(|s| (s.block0, s.blocks)).collect();
        assert_eq!(blocks, vec![(0, 4), (4, 1)]);
        // 64 input channels overflow: chunks of 37 channels (16384 / 432), chunk by
        // chunk, first and last marked per block.
        let steps = tiled_steps(2, &parts(64), 27, false, usize::MAX);
        let chunks: Vec<_> = steps
            .iter()
            .map(|s| (s.block0, s.ic0, s.ics, s.first, s.last))
            .collect();
        assert_eq!(
            chunks,
            vec![
                (0, 0, 37, true, false),
                (1, 0, 37, true, false),
                (0, 37, 27, false, true),
                (1, 37, 27, false, true),
            ]
        );
    }

    #[test]
    fn staged_inputs_chunk_to_what_the_texture_holds() {
        // 8 input channels fit the uniform array, but at most 3 are staged at once:
        // chunks of 3, 3, 2, the blocks sharing launches as the array allows (12 of
        // 3 x 27 x 16 floats), one block a launch with f16 partial sums.
        let chunks = |n_blocks, partial| -> Vec<_> {
            tiled_steps(n_blocks, &parts(8), 27, partial, 3)
                .iter()
                .map(|s| (s.block0, s.blocks, s.ic0, s.ics, s.first, s.last))
                .collect()
        };
        assert_eq!(
            chunks(2, false),
            vec![
                (0, 2, 0, 3, true, false),
                (0, 2, 3, 3, false, false),
                (0, 2, 6, 2, false, true),
            ]
        );
        assert_eq!(chunks(14, false).len(), 2 * 3);
        assert_eq!(
            chunks(2, true),
            vec![
                (0, 1, 0, 3, true, false),
                (0, 1, 3, 3, false, false),
                (0, 1, 6, 2, false, true),
                (1, 1, 0, 3, true, false),
                (1, 1, 3, 3, false, false),
                (1, 1, 6, 2, false, true),
            ]
        );
        // A bound above the weights' chunk changes nothing.
        assert_eq!(
            tiled_steps(2, &parts(64), 27, false, 40),
            tiled_steps(2, &parts(64), 27, false, usize::MAX)
        );
    }

    #[test]
    fn split_inputs_accumulate_part_by_part() {
        let parts = [0..4, 4..8];
        let order = |partial| -> Vec<_> {
            tiled_steps(2, &parts, 1, partial, usize::MAX)
                .iter()
                .map(|s| (s.block0, s.part, s.first, s.last))
                .collect()
        };
        // f32: each part's launch covers both blocks.
        assert_eq!(order(false), vec![(0, 0, true, false), (0, 1, false, true)]);
        // f16 partial sums: block by block.
        assert_eq!(
            order(true),
            vec![
                (0, 0, true, false),
                (0, 1, false, true),
                (1, 0, true, false),
                (1, 1, false, true),
            ]
        );
    }
}
