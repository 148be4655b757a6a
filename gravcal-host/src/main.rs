//! The `gravcal` command-line tool.
use clap::{Parser, Subcommand};
use gravcal_host::cli_backbone;

/// GravCal: correct an IMU gravity prior from a single camera image.
#[derive(Parser)]
#[command(name = "gravcal", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Downloaded assets (backbone weights) in the cache ($GRAVCAL_HOME).
    #[command(subcommand)]
    Assets(cli_backbone::AssetsCommand),
    /// The ImageNet backbone: classify, features, ONNX path.
    #[command(subcommand)]
    Backbone(cli_backbone::BackboneCommand),
    /// Remap and backbone latency on this machine.
    Bench(cli_backbone::BenchArgs),
}

fn main() {
    let cli = Cli::parse();
    match cli.command {
        Command::Assets(c) => cli_backbone::exit_on_error(cli_backbone::assets(c)),
        Command::Backbone(c) => cli_backbone::exit_on_error(cli_backbone::backbone(c)),
        Command::Bench(a) => cli_backbone::exit_on_error(cli_backbone::bench(a)),
    }
}
