//! The subcommands of the `gravcal` binary, one file each.
pub mod dataset;
pub mod demo;
pub mod demo_imu;
pub mod eval;
pub mod eval_views;
pub mod model;
pub mod panorama_level;
pub mod predict;
pub mod prior;
pub mod procedural_scenes;
pub mod simulate;
