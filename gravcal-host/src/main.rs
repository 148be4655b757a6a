//! The `gravcal` command-line tool.
use clap::{Parser, Subcommand};
use gravcal_host::cli_backbone;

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
    /// The main job: the default model on a simulated recording of a scene it never saw.
    Demo(cli::demo::DemoArgs),
    /// The IMU prior on built-in defaults: simulate, filter, score, calibrate.
    DemoImu(cli::demo_imu::DemoArgs),
    /// Run the Mahony gravity prior over an IMU CSV (prints an error table if the file has a reference).
    Prior(cli::prior::PriorArgs),
    /// Choose filter gains on tuning trials and report them on held-out trials.
    TunePrior(cli::prior::TuneArgs),
    /// Write a simulated IMU stream (with its truth) as CSV.
    SimulateImu(cli::simulate::SimulateImuArgs),
    /// Simulate recordings with images from real panoramas (Stray Scanner or EuRoC layout).
    Simulate(cli::simulate::SimulateArgs),
    /// Furnished rooms as HDR panoramas: procedural indoor scenes for training.
    ProceduralScenes(cli::procedural_scenes::ProceduralScenesArgs),
    /// How level each panorama is: the tilt of its zenith from the scene's vertical lines.
    PanoramaLevel(cli::panorama_level::PanoramaLevelArgs),
    /// Corrected gravity and confidence for an image and its IMU prior.
    Predict(cli::predict::PredictArgs),
    /// Table 1, tilt bins and gate diagnostics of a model on a dataset split.
    Eval(cli::eval::EvalArgs),
    /// The image branch on views at uniformly random orientations of the model's held-out panoramas.
    EvalViews(cli::eval_views::EvalViewsArgs),
    /// A model folder's heads as GCHD blobs for firmware (`include_bytes!`).
    #[command(subcommand)]
    Model(cli::model::ModelCommand),
    /// Datasets: recordings → labels, priors and cached backbone features.
    #[command(subcommand)]
    Dataset(cli::dataset::DatasetCommand),
    /// Downloaded assets (backbone weights) in the cache ($GRAVCAL_HOME).
    #[command(subcommand)]
    Assets(cli_backbone::AssetsCommand),
    /// The ImageNet backbone: classify, features, ONNX path.
    #[command(subcommand)]
    Backbone(cli_backbone::BackboneCommand),
    /// Remap and backbone latency on this machine.
    Bench(cli_backbone::BenchArgs),
}

fn main() -> std::process::ExitCode {
    gravcal_host::backbone::runtime::retain_freed_buffers();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Demo(a) => cli::demo::run(&a),
        Command::DemoImu(a) => cli::demo_imu::run(&a),
        Command::Prior(a) => cli::prior::run(&a),
        Command::TunePrior(a) => cli::prior::tune(&a),
        Command::SimulateImu(a) => cli::simulate::run(&a),
        Command::Simulate(a) => cli::simulate::run_simulate(&a),
        Command::ProceduralScenes(a) => cli::procedural_scenes::run(&a),
        Command::Dataset(c) => cli::dataset::run(&c),
        Command::Model(c) => cli::model::run(&c),
        Command::PanoramaLevel(a) => cli::panorama_level::run(&a),
        Command::Predict(a) => cli::predict::run(&a),
        Command::Eval(a) => cli::eval::run(&a),
        Command::EvalViews(a) => cli::eval_views::run(&a),
        // The backbone commands print their error chain themselves and exit non-zero.
        Command::Assets(c) => {
            cli_backbone::exit_on_error(cli_backbone::assets(c));
            Ok(())
        }
        Command::Backbone(c) => {
            cli_backbone::exit_on_error(cli_backbone::backbone(c));
            Ok(())
        }
        Command::Bench(a) => {
            cli_backbone::exit_on_error(cli_backbone::bench(a));
            Ok(())
        }
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(msg) => {
            eprintln!("error: {msg}");
            std::process::ExitCode::FAILURE
        }
    }
}
