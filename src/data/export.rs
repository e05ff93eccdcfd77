//! Exports of label grids (SPEC §6): `.npy` (uint8, shape [X, Y, Z], C order, NPY v1.0)
//! and `.ply` (binary little-endian, one coloured point or cube per occupied voxel).
//! Both are written atomically.
use std::io::Write;
use std::path::Path;

use super::atomic::{write_atomic, write_atomic_with};
use super::error::{read_file, DataError};
use super::grid::VoxelGrid;
use super::labelmap::{LabelMap, IGNORE};

const NPY_MAGIC: &[u8] = b"\x93NUMPY";

/// The NPY v1.0 bytes of a uint8 array of shape `shape`, C order.
pub fn npy_bytes(data: &[u8], shape: &[usize]) -> Vec<u8> {
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let shape_text = if shape.len() == 1 {
        format!("({},)", dims[0])
    } else {
        format!("({})", dims.join(", "))
    };
    let mut header = format!("{{'descr': '|u1', 'fortran_order': False, 'shape': {shape_text}, }}");
    // magic (6) + version (2) + header length (2) + header, padded to 64 with a final '\n'.
    let unpadded = 10 + header.len() + 1;
    header.push_str(&" ".repeat(unpadded.next_multiple_of(64) - unpadded));
    header.push('\n');
    let mut out = Vec::with_capacity(10 + header.len() + data.len());
    out.extend_from_slice(NPY_MAGIC);
    out.extend_from_slice(&[1, 0]);
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out.extend_from_slice(data);
    out
}

/// Writes a label grid as `.npy` (uint8, shape `grid.dims`).
pub fn write_npy(path: &Path, grid: &VoxelGrid, labels: &[u8]) -> Result<(), DataError> {
    if labels.len() != grid.len() {
        return Err(DataError::format(
            path,
            format!(
                "refusing to write {} labels as a {:?} array",
                labels.len(),
                grid.dims
            ),
        ));
    }
    write_atomic(path, &npy_bytes(labels, &grid.dims))
}

/// Reads a uint8 C-order `.npy` (v1.0 or v2.0): returns its shape and data.
pub fn read_npy(path: &Path) -> Result<(Vec<usize>, Vec<u8>), DataError> {
    let bytes = read_file(path)?;
    let bad = |m: &str| DataError::format(path, format!("not a uint8 .npy file: {m}"));
    if bytes.len() < 10 || &bytes[..6] != NPY_MAGIC {
        return Err(bad("no NPY magic"));
    }
    let (len, start) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 if bytes.len() >= 12 => (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        ),
        v => return Err(bad(&format!("unsupported version {v}"))),
    };
    let header = bytes
        .get(start..start + len)
        .and_then(|h| std::str::from_utf8(h).ok())
        .ok_or_else(|| bad("truncated header"))?;
    if !header.contains("'descr': '|u1'") {
        return Err(bad(&format!("dtype is not '|u1' in {}", header.trim())));
    }
    if !header.contains("'fortran_order': False") {
        return Err(bad("Fortran order"));
    }
    let shape_text = header
        .split("'shape': (")
        .nth(1)
        .and_then(|s| s.split(')').next())
        .ok_or_else(|| bad("no shape"))?;
    let shape = shape_text
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| {
            s.parse::<usize>()
                .map_err(|_| bad(&format!("bad shape `{shape_text}`")))
        })
        .collect::<Result<Vec<_>, _>>()?;
    let data = bytes[start + len..].to_vec();
    let expected: usize = shape.iter().product();
    if data.len() != expected {
        return Err(DataError::Size {
            path: path.to_path_buf(),
            what: format!("the data of a {shape:?} uint8 array"),
            expected: expected as u64,
            actual: data.len() as u64,
        });
    }
    Ok((shape, data))
}

/// What a `.ply` export draws for each occupied voxel.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PlyGeometry {
    /// One coloured vertex at the voxel centre.
    Points,
    /// A coloured cube of the voxel's size: 8 vertices, 6 quad faces.
    Cubes,
}

/// Writes the occupied voxels (class not 0 and not 255) of a class grid as a binary
/// little-endian `.ply`, coloured by `map`. Vertices carry x, y, z (metres, velodyne
/// frame, from `grid`'s origin and voxel size), red, green, blue and the class `label`;
/// the header comments record the grid.
pub fn write_ply(
    path: &Path,
    grid: &VoxelGrid,
    map: &LabelMap,
    labels: &[u8],
    geometry: PlyGeometry,
) -> Result<(), DataError> {
    if labels.len() != grid.len() {
        return Err(DataError::format(
            path,
            format!(
                "refusing to write {} labels of a {:?} grid",
                labels.len(),
                grid.dims
            ),
        ));
    }
    let mut voxels = Vec::new();
    for (i, &c) in labels.iter().enumerate() {
        if c == 0 || c == IGNORE {
            continue;
        }
        let rgb = map.class_rgb(c).ok_or_else(|| {
            DataError::format(
                path,
                format!("class {c} at voxel {i} is not a {} class", map.dataset),
            )
        })?;
        voxels.push((i, c, rgb));
    }
    let (per_voxel_vertices, per_voxel_faces) = match geometry {
        PlyGeometry::Points => (1, 0),
        PlyGeometry::Cubes => (8, 6),
    };
    let header = ply_header(
        grid,
        map,
        voxels.len() * per_voxel_vertices,
        voxels.len() * per_voxel_faces,
    );
    write_atomic_with(path, |w| {
        w.write_all(header.as_bytes())?;
        for &(i, c, rgb) in &voxels {
            let centre = grid.centre(i);
            match geometry {
                PlyGeometry::Points => write_vertex(w, centre, rgb, c)?,
                PlyGeometry::Cubes => {
                    let h = grid.voxel_size / 2.0;
                    for corner in 0..8 {
                        let p = std::array::from_fn(|a| {
                            centre[a] + if corner >> a & 1 == 1 { h } else { -h }
                        });
                        write_vertex(w, p, rgb, c)?;
                    }
                }
            }
        }
        if geometry == PlyGeometry::Cubes {
            for v in 0..voxels.len() {
                let base = (v * 8) as i32;
                for face in CUBE_FACES {
                    w.write_all(&[4])?;
                    for corner in face {
                        w.write_all(&(base + corner).to_le_bytes())?;
                    }
                }
            }
        }
        Ok(())
    })
}

/// Faces of a cube whose corner k has offset bits (x = bit 0, y = bit 1, z = bit 2),
/// each wound counter-clockwise seen from outside.
const CUBE_FACES: [[i32; 4]; 6] = [
    [0, 2, 3, 1], // z-
    [4, 5, 7, 6], // z+
    [0, 1, 5, 4], // y-
    [2, 6, 7, 3], // y+
    [0, 4, 6, 2], // x-
    [1, 3, 7, 5], // x+
];

fn ply_header(grid: &VoxelGrid, map: &LabelMap, vertices: usize, faces: usize) -> String {
    let o = grid.origin;
    let d = grid.dims;
    let mut h = String::from("ply\nformat binary_little_endian 1.0\n");
    h.push_str(&format!(
        "comment sphere voxel export, {} classes\n",
        map.dataset
    ));
    h.push_str(&format!("comment grid_origin {} {} {}\n", o[0], o[1], o[2]));
    h.push_str(&format!("comment voxel_size {}\n", grid.voxel_size));
    h.push_str(&format!("comment grid_dims {} {} {}\n", d[0], d[1], d[2]));
    h.push_str(&format!("element vertex {vertices}\n"));
    for p in [
        "float x",
        "float y",
        "float z",
        "uchar red",
        "uchar green",
        "uchar blue",
        "uchar label",
    ] {
        h.push_str(&format!("property {p}\n"));
    }
    if faces > 0 {
        h.push_str(&format!(
            "element face {faces}\nproperty list uchar int vertex_indices\n"
        ));
    }
    h.push_str("end_header\n");
    h
}

fn write_vertex(w: &mut dyn Write, p: [f32; 3], rgb: [u8; 3], class: u8) -> std::io::Result<()> {
    for v in p {
        w.write_all(&v.to_le_bytes())?;
    }
    w.write_all(&rgb)?;
    w.write_all(&[class])
}

/// One vertex of a `.ply` written by [`write_ply`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlyVertex {
    pub position: [f32; 3],
    pub rgb: [u8; 3],
    pub label: u8,
}

/// The contents of a `.ply` written by [`write_ply`].
#[derive(Clone, Debug, PartialEq)]
pub struct PlyVoxels {
    /// Header comment lines (without `comment `).
    pub comments: Vec<String>,
    pub vertices: Vec<PlyVertex>,
    /// Faces as vertex index lists (empty for [`PlyGeometry::Points`]).
    pub faces: Vec<Vec<i32>>,
}

/// Reads back a `.ply` in exactly the layout [`write_ply`] produces (not a general
/// PLY reader).
pub fn read_ply(path: &Path) -> Result<PlyVoxels, DataError> {
    let bytes = read_file(path)?;
    let bad = |m: String| DataError::format(path, format!("not a sphere voxel .ply: {m}"));
    let end = b"end_header\n";
    let header_len = bytes
        .windows(end.len())
        .position(|w| w == end)
        .map(|p| p + end.len())
        .ok_or_else(|| bad("no end_header".into()))?;
    let header =
        std::str::from_utf8(&bytes[..header_len]).map_err(|_| bad("header is not text".into()))?;
    if !header.contains("format binary_little_endian 1.0") {
        return Err(bad("not binary little-endian".into()));
    }
    let count = |element: &str| -> Result<usize, DataError> {
        header
            .lines()
            .find_map(|l| l.strip_prefix(&format!("element {element} ")))
            .map_or(Ok(0), |n| {
                n.trim()
                    .parse()
                    .map_err(|_| bad(format!("bad {element} count")))
            })
    };
    let (n_vertices, n_faces) = (count("vertex")?, count("face")?);
    let comments = header
        .lines()
        .filter_map(|l| l.strip_prefix("comment "))
        .map(str::to_string)
        .collect();
    let mut body = &bytes[header_len..];
    let mut take = |n: usize| -> Result<&[u8], DataError> {
        if body.len() < n {
            return Err(bad("truncated body".into()));
        }
        let (head, rest) = body.split_at(n);
        body = rest;
        Ok(head)
    };
    let mut vertices = Vec::with_capacity(n_vertices);
    for _ in 0..n_vertices {
        let r = take(16)?;
        let f = |k: usize| f32::from_le_bytes([r[4 * k], r[4 * k + 1], r[4 * k + 2], r[4 * k + 3]]);
        vertices.push(PlyVertex {
            position: [f(0), f(1), f(2)],
            rgb: [r[12], r[13], r[14]],
            label: r[15],
        });
    }
    let mut faces = Vec::with_capacity(n_faces);
    for _ in 0..n_faces {
        let n = take(1)?[0] as usize;
        let r = take(4 * n)?;
        faces.push(
            r.chunks_exact(4)
                .map(|b| i32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect(),
        );
    }
    if !body.is_empty() {
        return Err(bad(format!("{} bytes after the last face", body.len())));
    }
    Ok(PlyVoxels {
        comments,
        vertices,
        faces,
    })
}
