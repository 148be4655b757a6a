//! The `gravcal` command-line tool.
use clap::{Parser, Subcommand};

/// GravCal: correct an IMU gravity prior from a single camera image.
#[derive(Parser)]
#[command(name = "gravcal", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {}

fn main() {
    let cli = Cli::parse();
    match cli.command {}
}
