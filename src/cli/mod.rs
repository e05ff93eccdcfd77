//! Subcommands of the `sphere` binary, one module each.
pub mod bench;
pub mod common;
pub mod complete;
pub mod demo;
pub mod eval;
pub mod export;
pub mod info;
pub mod render;
pub mod run_job;
pub mod stereo;
pub mod view;
