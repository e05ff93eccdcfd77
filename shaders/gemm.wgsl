// The register-blocked GEMM both vec4 kernels run (matmul_vec4.wgsl: C = A B;
// pointwise.wgsl: Y = W X): each thread accumulates a 4 x 4 block of C, 4 rows of A
// times 4 columns (one vec4) of B, over K in steps of 4. matmul.wgsl (any sizes, scalar
// loads) shares the block and its epilogue.

// The 4 accumulator rows of a block, passed by value so that they stay in registers.
struct Block4 { r0: vec4<f32>, r1: vec4<f32>, r2: vec4<f32>, r3: vec4<f32> }

fn zero_block() -> Block4 {
    let z = vec4<f32>(0.0);
    return Block4(z, z, z, z);
}

// The block of thread `t` of a C of `m` rows and `cols` vec4 columns: its first row,
// its column, and whether it is inside C.
struct BlockAt { m0: u32, col: u32, live: bool }

fn gemm_block(t: u32, m: u32, cols: u32) -> BlockAt {
    return BlockAt((t / cols) * 4u, t % cols, t < (m + 3u) / 4u * cols);
}

// The offsets of a block's 4 rows of A (`k4` vec4s a row, after `row0` rows), rows past
// the last (`m` rows) clamped to it.
fn gemm_rows(row0: u32, m0: u32, m: u32, k4: u32) -> vec4<u32> {
    return (row0 + min(vec4<u32>(m0) + vec4<u32>(0u, 1u, 2u, 3u), vec4<u32>(m - 1u))) * k4;
}

// One step of 4 along K: row i of the block += a_i.x b0 + a_i.y b1 + a_i.z b2 + a_i.w b3,
// a_i the 4 values of A's row i, b0..b3 the block's columns in B's 4 rows.
fn gemm_step(acc: Block4, a0: vec4<f32>, a1: vec4<f32>, a2: vec4<f32>, a3: vec4<f32>,
             b0: vec4<f32>, b1: vec4<f32>, b2: vec4<f32>, b3: vec4<f32>) -> Block4 {
    return Block4(acc.r0 + (a0.x * b0 + a0.y * b1 + a0.z * b2 + a0.w * b3),
                  acc.r1 + (a1.x * b0 + a1.y * b1 + a1.z * b2 + a1.w * b3),
                  acc.r2 + (a2.x * b0 + a2.y * b1 + a2.z * b2 + a2.w * b3),
                  acc.r3 + (a3.x * b0 + a3.y * b1 + a3.z * b2 + a3.w * b3));
}

// The matmul epilogue: + bias (per column), then ReLU when `relu`, row by row.
fn gemm_epilogue(acc: Block4, bias: vec4<f32>, relu: bool) -> array<vec4<f32>, 4> {
    var rows = array<vec4<f32>, 4>(acc.r0 + bias, acc.r1 + bias, acc.r2 + bias, acc.r3 + bias);
    if (relu) {
        for (var r = 0u; r < 4u; r++) { rows[r] = max(rows[r], vec4<f32>(0.0)); }
    }
    return rows;
}
