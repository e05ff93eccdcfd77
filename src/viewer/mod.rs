//! Looking at results: 2D pictures of class grids (bird's-eye, height slices).

pub mod bev;
