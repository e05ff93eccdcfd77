//! SemanticKITTI voxel files (SPEC §6): bit-packed `.bin` / `.invalid` / `.occluded`
//! masks and uint16 `.label` grids.
//!
//! Masks are packed 8 voxels a byte, most significant bit first, as `unpack` in
//! semantic-kitti-api; voxel order is the flat index of [`VoxelGrid`].
use std::path::Path;

use super::atomic::write_atomic;
use super::error::{check_size, read_file, DataError};
use super::grid::VoxelGrid;
use super::labelmap::LabelMap;

/// Unpacks MSB-first bits: bit 7 of byte 0 is voxel 0.
pub fn unpack_bits(bytes: &[u8]) -> Vec<bool> {
    bytes
        .iter()
        .flat_map(|&b| (0..8).map(move |i| (b >> (7 - i)) & 1 == 1))
        .collect()
}

/// Packs bits MSB-first (the inverse of [`unpack_bits`]); a final partial byte is
/// zero-padded.
pub fn pack_bits(bits: &[bool]) -> Vec<u8> {
    bits.chunks(8)
        .map(|chunk| {
            chunk
                .iter()
                .enumerate()
                .fold(0u8, |b, (i, &bit)| b | (u8::from(bit) << (7 - i)))
        })
        .collect()
}

/// Bytes of a bit-packed mask over `grid`.
pub fn packed_len(grid: &VoxelGrid) -> usize {
    grid.len().div_ceil(8)
}

/// Reads a voxel mask (`.bin`, `.invalid`, `.occluded`) of `grid`'s size: bit-packed
/// (262,144 bytes for SemanticKITTI), or one byte a voxel (2,097,152 bytes, 0 or 1), as
/// SSCBench-KITTI-360's reader takes its `.invalid` files.
pub fn read_mask(path: &Path, grid: &VoxelGrid) -> Result<Vec<bool>, DataError> {
    parse_mask(&read_file(path)?, path, grid)
}

/// Parses the bytes of a voxel mask as [`read_mask`] reads them (`path` names it in
/// errors).
pub fn parse_mask(bytes: &[u8], path: &Path, grid: &VoxelGrid) -> Result<Vec<bool>, DataError> {
    if bytes.len() == grid.len() && grid.len() != packed_len(grid) {
        if let Some(i) = bytes.iter().position(|&b| b > 1) {
            return Err(DataError::format(
                path,
                format!(
                    "a one-byte-a-voxel mask holds 0 or 1, found {} at voxel {i}",
                    bytes[i]
                ),
            ));
        }
        return Ok(bytes.iter().map(|&b| b == 1).collect());
    }
    check_size(
        path,
        &format!(
            "a bit-packed voxel mask (or {} bytes of one byte a voxel)",
            grid.len()
        ),
        bytes,
        packed_len(grid),
    )?;
    let mut bits = unpack_bits(bytes);
    bits.truncate(grid.len());
    Ok(bits)
}

/// Writes a bit-packed voxel mask atomically.
pub fn write_mask(path: &Path, grid: &VoxelGrid, mask: &[bool]) -> Result<(), DataError> {
    check_len(path, "mask", mask.len(), grid)?;
    write_atomic(path, &pack_bits(mask))
}

/// Reads a voxel `.label` file: uint16 little-endian raw ids, one per voxel
/// (4,194,304 bytes for SemanticKITTI).
pub fn read_voxel_labels(path: &Path, grid: &VoxelGrid) -> Result<Vec<u16>, DataError> {
    parse_voxel_labels(&read_file(path)?, path, grid)
}

/// Parses the bytes of a voxel `.label` file (`path` names it in errors).
pub fn parse_voxel_labels(
    bytes: &[u8],
    path: &Path,
    grid: &VoxelGrid,
) -> Result<Vec<u16>, DataError> {
    check_size(path, "a uint16 voxel label grid", bytes, grid.len() * 2)?;
    Ok(bytes
        .chunks_exact(2)
        .map(|b| u16::from_le_bytes([b[0], b[1]]))
        .collect())
}

/// Writes a voxel `.label` file (uint16 LE raw ids) atomically.
pub fn write_voxel_labels(path: &Path, grid: &VoxelGrid, labels: &[u16]) -> Result<(), DataError> {
    check_len(path, "label grid", labels.len(), grid)?;
    write_atomic(path, &voxel_label_bytes(labels))
}

/// The bytes of a voxel `.label` file: uint16 little-endian raw ids.
pub fn voxel_label_bytes(labels: &[u16]) -> Vec<u8> {
    labels.iter().flat_map(|l| l.to_le_bytes()).collect()
}

/// Writes a predicted class grid as the official submission expects: raw ids through
/// `learning_map_inv`, uint16 LE, atomically. A class >= N is an error.
pub fn write_prediction(
    path: &Path,
    grid: &VoxelGrid,
    map: &LabelMap,
    classes: &[u8],
) -> Result<(), DataError> {
    let raw = map.to_raw_ids(classes, path)?;
    write_voxel_labels(path, grid, &raw)
}

/// Reads a ground-truth voxel `.label` through the completion rule of SPEC §6 (raw 0 ->
/// 0, other ids of class 0 -> 255); an id not in `map` is an error naming the file.
pub fn read_completion_target(
    path: &Path,
    grid: &VoxelGrid,
    map: &LabelMap,
) -> Result<Vec<u8>, DataError> {
    map.to_completion_classes(&read_voxel_labels(path, grid)?, path)
}

/// Number of set voxels in a mask.
pub fn count_set(mask: &[bool]) -> usize {
    mask.iter().filter(|&&b| b).count()
}

fn check_len(path: &Path, what: &str, len: usize, grid: &VoxelGrid) -> Result<(), DataError> {
    if len == grid.len() {
        Ok(())
    } else {
        Err(DataError::format(
            path,
            format!(
                "refusing to write a {what} of {len} voxels for a {:?} grid ({} voxels)",
                grid.dims,
                grid.len()
            ),
        ))
    }
}
