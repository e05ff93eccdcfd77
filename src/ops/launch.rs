//! What an operator asks the GPU executor to run: one or more kernel launches, each
//! naming its shader, uniform parameters, bindings and the number of threads.
//!
//! Ops describe launches in terms of their own inputs, outputs and constant data; the
//! executor resolves those to buffers, builds bind groups once and replays them.

use std::ops::Range;
use std::sync::Arc;

use bytemuck::Pod;

use crate::tensor::DType;

/// Threads per workgroup of every kernel (`WG` in shaders/common.wgsl).
pub const WORKGROUP_SIZE: u32 = 64;

/// Floats of the kernels' uniform constant arrays (`array<vec4<u32>, 4096>` in
/// conv_acc.wgsl, f32 bits or two f16 a word; `array<vec4<f32>, 4096>` in head.wgsl):
/// 64 KiB, WebGPU's default uniform binding limit. A
/// uniform binding must hold the whole declared array, so the data is zero-padded to it.
pub const UNIFORM_ARRAY_FLOATS: usize = 16384;

/// Device capabilities that select between kernel variants.
#[derive(Clone, Copy, Debug, Default)]
pub struct DeviceCaps {
    /// Subgroup operations on subgroups of at least 8 invocations.
    pub subgroups: bool,
    /// The most invocations a subgroup may have on the device (the adapter's
    /// `subgroup_max_size`); 0 where unknown.
    pub subgroup_max: u32,
}

impl DeviceCaps {
    /// A device with subgroups of at most `subgroup_max` invocations (0: unknown). The
    /// default is one without subgroups.
    pub const fn with_subgroups(subgroup_max: u32) -> Self {
        Self {
            subgroups: true,
            subgroup_max,
        }
    }

    /// The run of threads that a subgroup kernel gives one unit of work (a Winograd
    /// GEMM's (ξ, 16 channels) pair): the largest subgroup, so that no subgroup spans
    /// two units, at least 8 (the kernels broadcast from lanes 0..7) and at most a
    /// workgroup, or a whole workgroup where the subgroup size is unknown. The
    /// subgroups of a workgroup are its consecutive runs of that many invocations.
    pub fn subgroup_granule(&self) -> u32 {
        match self.subgroup_max {
            0 => WORKGROUP_SIZE,
            s => s.next_power_of_two().clamp(8, WORKGROUP_SIZE),
        }
    }
}

/// A tensor as the executor stores it: a shape, a dtype and its parts. A tensor whose
/// bytes exceed the device's largest storage binding is stored as several buffers,
/// each holding a contiguous range of its first axis (rows).
#[derive(Clone, Debug)]
pub struct TensorDesc {
    pub shape: Vec<usize>,
    pub dtype: DType,
    pub parts: Vec<Range<usize>>,
    /// An output stored over input `i` of its node (in place, in the same buffers),
    /// which the GPU planner chose where the op offers it
    /// ([`super::OpKernel::in_place`]); the op's launches then read that input from
    /// the output's bindings.
    pub over_input: Option<usize>,
}

impl TensorDesc {
    pub fn is_single(&self) -> bool {
        self.parts.len() == 1
    }
    /// Elements per row of the first axis.
    pub fn row_len(&self) -> usize {
        self.shape.iter().skip(1).product()
    }
    pub fn numel(&self) -> usize {
        self.shape.iter().product()
    }
    /// The shape as the `N` u32 words of a kernel's parameters (`N` = the rank).
    pub fn dims<const N: usize>(&self) -> [u32; N] {
        assert_eq!(self.shape.len(), N, "rank of {:?}", self.shape);
        std::array::from_fn(|i| self.shape[i] as u32)
    }
}

/// Splits a tensor's first axis into parts of at most `max_bytes` each.
/// Returns `None` when a single row is already too large to bind.
pub fn split_rows(shape: &[usize], dtype: DType, max_bytes: u64) -> Option<Vec<Range<usize>>> {
    let rows = shape.first().copied().unwrap_or(1).max(1);
    let row_bytes = shape.iter().skip(1).product::<usize>() as u64 * dtype.size() as u64;
    let total = row_bytes * rows as u64;
    if total <= max_bytes || shape.is_empty() {
        return Some(std::iter::once(0..shape.first().copied().unwrap_or(1)).collect());
    }
    // f16 parts must start on a 32-bit word.
    let mut rows_per_part = (max_bytes / row_bytes.max(1)) as usize;
    if dtype == DType::F16 && !row_bytes.is_multiple_of(4) {
        rows_per_part -= rows_per_part % 2;
    }
    if rows_per_part == 0 {
        return None;
    }
    Some(
        (0..rows)
            .step_by(rows_per_part)
            .map(|s| s..(s + rows_per_part).min(rows))
            .collect(),
    )
}

/// One buffer a launch binds, in binding order after the uniform (binding 0).
#[derive(Clone, Debug)]
pub enum Bind {
    /// Part `part` of the node's input `input`.
    Input { input: usize, part: usize },
    /// Part `part` of the node's output `output`.
    Output { output: usize, part: usize },
    /// Constant data the op prepared (weights re-laid out for the kernel); uploaded
    /// once when the executor is built.
    Const(Arc<Vec<u8>>),
    /// The executor's scratch texture, of which the launch uses the first `texels`
    /// vec4<f32> texels: written through a write-only `texture_storage_2d<rgba32float,
    /// write>` (`write`) or read through a `texture_2d<f32>` (textureLoad). Texel `i`
    /// lies at `(i % SCRATCH_WIDTH, i / SCRATCH_WIDTH)` (`scratch_at` in common.wgsl).
    ///
    /// Why a texture: on llvmpipe (Mesa 22.3) every storage-buffer load is a loop over
    /// the SIMD lanes, while a texel fetch is one vector gather; a GEMM that reads its
    /// streamed operand from a texture ran 4x faster (examples/gemm_bench). One texture
    /// serves every node of the executors sharing an arena, so nothing may stay in it
    /// from one node to the next.
    ///
    /// There are two such textures ([`ScratchTex`]): a kernel may read one while it
    /// writes the other (WebGPU forbids reading and writing one texture in a dispatch).
    Scratch {
        tex: ScratchTex,
        texels: u64,
        write: bool,
    },
}

/// Which of the executor's two scratch textures a [`Bind::Scratch`] is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ScratchTex {
    /// Staged operands (`stage_rows`, the window convolutions, the head, the lifting)
    /// and the Winograd input transform's V.
    First = 0,
    /// The Winograd products M, written by the GEMM while it reads V from the first.
    Second = 1,
}

/// How many scratch textures an executor has ([`ScratchTex`]).
pub const SCRATCH_TEXTURES: usize = 2;

/// Whether the kernels that can stage their streamed operand in the scratch texture
/// do (1x1 convolutions on subgroups, the voxel head); off with
/// `SPHERE_NO_STAGING=1`, read once, for A/B runs.
pub fn staging() -> bool {
    static ON: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *ON.get_or_init(|| std::env::var("SPHERE_NO_STAGING").map_or(true, |v| v != "1"))
}

/// The most texels a kernel stages in the scratch texture at once (12 MiB: what the
/// Winograd blocks of an f16-storage conv keep there, so that staging does not grow the
/// texture of the memory-lean mode).
pub const STAGE_TEXELS: usize = 3 << 18;

/// The uniform of stage_rows.wgsl.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct StageRowsParams {
    rows: u32,
    len: u32,
    stride: u32,
    src0: u32,
    dst0: u32,
    _pad: [u32; 3],
}

/// A launch of shaders/stage_rows.wgsl: `rows` runs of `len` values of part `part` of
/// input `input`, `stride` apart from value `src0`, into the scratch texture as they
/// lie (4 values a texel, rows one after another); with the texels it fills.
pub fn stage_rows(input: usize, part: usize, rows: [usize; 4]) -> (Launch, u64) {
    stage_rows_entry("main", input, part, rows, 0)
}

/// [`stage_rows`] into the scratch texture from texel `dst0` on (the texels before it
/// are left as they are); the texels returned count from texel 0.
pub fn stage_rows_at(input: usize, part: usize, rows: [usize; 4], dst0: u64) -> (Launch, u64) {
    stage_rows_entry("main", input, part, rows, dst0)
}

/// [`stage_rows`] four rows at a time (stage_rows.wgsl `channels`): texel `t` holds
/// element `t / (rows / 4)` of rows `4 g .. 4 g + 3`, `g = t % (rows / 4)`; `rows` a
/// multiple of 4 (the same texels as [`stage_rows`]).
pub fn stage_row_quads(input: usize, part: usize, rows: [usize; 4]) -> (Launch, u64) {
    debug_assert!(rows[0].is_multiple_of(4));
    stage_rows_entry("channels", input, part, rows, 0)
}

fn stage_rows_entry(
    entry: &'static str,
    input: usize,
    part: usize,
    [rows, len, stride, src0]: [usize; 4],
    dst0: u64,
) -> (Launch, u64) {
    let params = StageRowsParams {
        rows: rows as u32,
        len: len as u32,
        stride: stride as u32,
        src0: src0 as u32,
        dst0: dst0 as u32,
        _pad: [0; 3],
    };
    let staged = (rows * len).div_ceil(4) as u64;
    let texels = dst0 + staged;
    let launch = Launch::new("stage_rows.wgsl", entry, &params)
        .bind(Bind::Input { input, part })
        .bind(Bind::Scratch {
            tex: ScratchTex::First,
            texels,
            write: true,
        })
        .threads(staged);
    (launch, texels)
}

/// Texels per row of the scratch texture ([`Bind::Scratch`]); a power of two, so that
/// the kernels find a texel's row and column by shift and mask (`SCRATCH_SHIFT` in
/// common.wgsl), and within WebGPU's guaranteed 2D texture size of 8192.
pub const SCRATCH_WIDTH: u64 = 2048;

/// The texels of a scratch texture holding at least `texels`: whole rows of
/// [`SCRATCH_WIDTH`], at least one.
pub fn scratch_texture_texels(texels: u64) -> u64 {
    texels.div_ceil(SCRATCH_WIDTH).max(1) * SCRATCH_WIDTH
}

impl Bind {
    /// Part `part` of input `input` where the launch has it, else [`unused`] (a kernel
    /// declares the buffer either way: an optional residual, say).
    pub fn input_or_unused(present: bool, input: usize, part: usize) -> Bind {
        if present {
            Bind::Input { input, part }
        } else {
            unused()
        }
    }

    /// Part `part` of output `output` where the launch writes it, else [`unused`].
    pub fn output_or_unused(present: bool, output: usize, part: usize) -> Bind {
        if present {
            Bind::Output { output, part }
        } else {
            unused()
        }
    }
}

/// One kernel launch.
#[derive(Clone, Debug)]
pub struct Launch {
    /// File name in shaders/, e.g. "conv.wgsl".
    pub shader: &'static str,
    pub entry: &'static str,
    /// Pipeline-overridable constants (`override` in WGSL).
    pub constants: Vec<(&'static str, f64)>,
    /// The bytes of the kernel's `Params` uniform (binding 0): a `#[repr(C)]` Pod
    /// struct mirroring the WGSL one, unpadded. The pipeline cache checks its size
    /// against the shader's; the executor pads the buffer to 16 bytes.
    pub params: Vec<u8>,
    pub binds: Vec<Bind>,
    /// Total threads; the executor rounds up to workgroups and spreads them in 2D.
    pub threads: u64,
}

impl Launch {
    /// A launch of `entry` in `shader` with its uniform parameters `params`.
    pub fn new<P: Pod>(shader: &'static str, entry: &'static str, params: &P) -> Self {
        Self {
            shader,
            entry,
            constants: Vec::new(),
            params: bytemuck::bytes_of(params).to_vec(),
            binds: Vec::new(),
            threads: 0,
        }
    }
    pub fn constant(mut self, name: &'static str, value: f64) -> Self {
        self.constants.push((name, value));
        self
    }
    pub fn bind(mut self, b: Bind) -> Self {
        self.binds.push(b);
        self
    }
    /// Binds part 0 of each input in `inputs`, in order.
    pub fn inputs(self, inputs: Range<usize>) -> Self {
        inputs.fold(self, |l, input| l.bind(Bind::Input { input, part: 0 }))
    }
    /// Binds part 0 of each output in `outputs`, in order.
    pub fn outputs(self, outputs: Range<usize>) -> Self {
        outputs.fold(self, |l, output| l.bind(Bind::Output { output, part: 0 }))
    }
    pub fn threads(mut self, n: u64) -> Self {
        self.threads = n;
        self
    }
}

/// Little-endian bytes of f32 values, for `Bind::Const`.
pub fn const_f32(values: &[f32]) -> Bind {
    Bind::Const(Arc::new(bytemuck::cast_slice(values).to_vec()))
}

/// A 16-byte constant bound where a kernel declares a buffer this launch does not use
/// (no residual, no bias): every binding of a shader's layout must be filled.
pub fn unused() -> Bind {
    Bind::Const(Arc::new(vec![0u8; 16]))
}

/// The bytes of a uniform buffer: `params` zero-padded to a whole number of 16-byte
/// rows (at least one), the granularity of uniform bindings.
pub fn uniform_bytes(params: &[u8]) -> Vec<u8> {
    let mut bytes = params.to_vec();
    bytes.resize(params.len().div_ceil(16).max(1) * 16, 0);
    bytes
}

#[cfg(test)]
mod tests {
    use super::{DeviceCaps, WORKGROUP_SIZE};

    #[test]
    fn the_subgroup_granule_is_the_largest_subgroup_within_a_workgroup() {
        let granule = |max| DeviceCaps::with_subgroups(max).subgroup_granule();
        // lavapipe (8, or 16 at LP_NATIVE_VECTOR_WIDTH=512), NVIDIA, AMD wave64.
        assert_eq!([8, 16, 32, 64].map(granule), [8, 16, 32, 64]);
        // Unknown: a whole workgroup, as before subgroup sizes were known; larger than a
        // workgroup (Qualcomm's 128): one workgroup; odd sizes round up to a power of 2.
        assert_eq!(granule(0), WORKGROUP_SIZE);
        assert_eq!(granule(128), WORKGROUP_SIZE);
        assert_eq!(granule(24), 32);
    }
}
