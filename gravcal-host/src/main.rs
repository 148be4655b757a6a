//! The `gravcal` command-line tool.
use clap::{Parser, Subcommand};

mod cli;

/// GravCal: correct an IMU gravity prior from a single camera image.
#[derive(Parser)]
#[command(name = "gravcal", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the Mahony gravity prior over an IMU CSV (prints an error table if the file has a reference).
    Prior(cli::prior::PriorArgs),
    /// Choose filter gains on tuning trials and report them on held-out trials.
    TunePrior(cli::prior::TuneArgs),
    /// Write a simulated IMU stream (with its truth) as CSV.
    SimulateImu(cli::simulate::SimulateImuArgs),
    /// The main job on built-in defaults: simulate, filter, score, calibrate.
    Demo(cli::demo::DemoArgs),
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Prior(a) => cli::prior::run(a),
        Command::TunePrior(a) => cli::prior::tune(a),
        Command::SimulateImu(a) => cli::simulate::run(a),
        Command::Demo(a) => cli::demo::run(a),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(msg) => {
            eprintln!("error: {msg}");
            std::process::ExitCode::FAILURE
        }
    }
}
