//! The subcommands of the `gravcal` binary, one file each.
pub mod prior;
