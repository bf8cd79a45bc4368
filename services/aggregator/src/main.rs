use clap::Parser;

/// Detection aggregator of the TMS diagnostics pipeline (normally started by `launcher start`).
#[derive(Parser)]
#[command(name = "tms-aggregator", version)]
struct Cli {
    #[command(flatten)]
    args: tms_aggregator::Args,
}

fn main() -> std::process::ExitCode {
    match tms_aggregator::run(Cli::parse().args) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("tms-aggregator: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
