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
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Prior(a) => cli::prior::run(a),
        Command::TunePrior(a) => cli::prior::tune(a),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(msg) => {
            eprintln!("error: {msg}");
            std::process::ExitCode::FAILURE
        }
    }
}
