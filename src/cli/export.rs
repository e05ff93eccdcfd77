//! `sphere export`: a voxel `.label` file (raw ids) to `.npy` (uint8 classes) and/or
//! `.ply` (coloured voxel centres or cubes).
use std::path::PathBuf;

use clap::Args;
use sphere::data::export::{write_npy, write_ply, PlyGeometry};
use sphere::data::voxels::read_voxel_labels;
use sphere::data::{Dataset, VoxelGrid};

#[derive(Args, Debug)]
pub struct ExportArgs {
    /// A voxel label file: 256x256x32 uint16 raw ids (ground truth or prediction).
    pub label: PathBuf,
    /// Write the classes as a uint8 [256, 256, 32] .npy here.
    #[arg(long)]
    pub npy: Option<PathBuf>,
    /// Write the occupied voxels as a binary .ply here.
    #[arg(long)]
    pub ply: Option<PathBuf>,
    /// Draw cubes instead of one point per voxel in the .ply.
    #[arg(long)]
    pub cubes: bool,
    /// Label map used to turn raw ids into classes and colours.
    #[arg(long, default_value = "semantickitti")]
    pub dataset: Dataset,
}

pub fn run(args: &ExportArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.npy.is_some() || args.ply.is_some(),
        "nothing to do: give --npy FILE and/or --ply FILE"
    );
    let grid = VoxelGrid::SEMANTIC_KITTI;
    let map = args.dataset.label_map();
    let raw = read_voxel_labels(&args.label, &grid)?;
    let classes = map.to_classes(&raw, &args.label)?;
    if let Some(p) = &args.npy {
        write_npy(p, &grid, &classes)?;
        println!("wrote {}", p.display());
    }
    if let Some(p) = &args.ply {
        let geometry = if args.cubes {
            PlyGeometry::Cubes
        } else {
            PlyGeometry::Points
        };
        write_ply(p, &grid, map, &classes, geometry)?;
        println!("wrote {}", p.display());
    }
    Ok(())
}
