//! Subcommands of the `sphere` binary, one module each.
pub mod eval;
