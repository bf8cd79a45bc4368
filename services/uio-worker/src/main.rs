use clap::Parser;

/// One unknown-input observer of the TMS diagnostics pipeline (normally started by `launcher start`).
#[derive(Parser)]
#[command(name = "tms-uio-worker", version)]
struct Cli {
    #[command(flatten)]
    args: tms_uio_worker::Args,
}

fn main() -> std::process::ExitCode {
    match tms_uio_worker::run(Cli::parse().args) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("tms-uio-worker: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
