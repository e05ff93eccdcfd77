//! Velodyne-style point files: `velodyne/NNNNNN.bin` (float32 x, y, z, reflectance)
//! and point-wise `labels/NNNNNN.label` (uint32: semantic id in the low 16 bits,
//! instance id in the high 16 bits).
use std::path::Path;

use super::atomic::write_atomic;
use super::error::{check_records, read_file, DataError};
use super::grid::VoxelGrid;

/// One lidar point: x, y, z in metres (velodyne frame) and reflectance.
pub type Point = [f32; 4];

/// Reads a velodyne `.bin` scan.
pub fn read_points(path: &Path) -> Result<Vec<Point>, DataError> {
    parse_points(&read_file(path)?, path)
}

/// Parses the bytes of a velodyne `.bin` scan (`path` names it in errors).
pub fn parse_points(bytes: &[u8], path: &Path) -> Result<Vec<Point>, DataError> {
    check_records(path, "points (x, y, z, r float32)", bytes, 16)?;
    Ok(bytes
        .chunks_exact(16)
        .map(|p| std::array::from_fn(|i| f32_le(&p[4 * i..4 * i + 4])))
        .collect())
}

/// Writes a velodyne `.bin` scan atomically.
pub fn write_points(path: &Path, points: &[Point]) -> Result<(), DataError> {
    let bytes: Vec<u8> = points
        .iter()
        .flat_map(|p| p.iter().flat_map(|v| v.to_le_bytes()))
        .collect();
    write_atomic(path, &bytes)
}

/// Reads a point-wise `.label` file (uint32 LE per point).
pub fn read_point_labels(path: &Path) -> Result<Vec<u32>, DataError> {
    let bytes = read_file(path)?;
    check_records(path, "point labels (uint32)", &bytes, 4)?;
    Ok(bytes
        .chunks_exact(4)
        .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect())
}

/// Writes a point-wise `.label` file atomically.
pub fn write_point_labels(path: &Path, labels: &[u32]) -> Result<(), DataError> {
    let bytes: Vec<u8> = labels.iter().flat_map(|l| l.to_le_bytes()).collect();
    write_atomic(path, &bytes)
}

/// The semantic (raw label) id of a point label: its low 16 bits.
pub fn semantic_id(label: u32) -> u16 {
    (label & 0xffff) as u16
}

/// The instance id of a point label: its high 16 bits.
pub fn instance_id(label: u32) -> u16 {
    (label >> 16) as u16
}

/// Marks every voxel of `grid` that holds at least one point.
pub fn occupancy(points: &[Point], grid: &VoxelGrid) -> Vec<bool> {
    let mut occupied = vec![false; grid.len()];
    for p in points {
        if let Some(i) = grid.voxel_of([p[0], p[1], p[2]]) {
            occupied[i] = true;
        }
    }
    occupied
}

fn f32_le(b: &[u8]) -> f32 {
    f32::from_le_bytes([b[0], b[1], b[2], b[3]])
}
