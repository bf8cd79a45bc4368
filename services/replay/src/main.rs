use clap::Parser;

/// Replay source of the TMS diagnostics pipeline (normally started by `launcher start`).
#[derive(Parser)]
#[command(name = "tms-replay", version)]
struct Cli {
    #[command(flatten)]
    args: tms_replay::Args,
}

fn main() -> std::process::ExitCode {
    match tms_replay::run(Cli::parse().args) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("tms-replay: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
