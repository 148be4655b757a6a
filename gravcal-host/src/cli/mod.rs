//! The subcommands of the `gravcal` binary, one file each.
pub mod demo;
pub mod prior;
pub mod simulate;
