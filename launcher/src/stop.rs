//! `launcher stop`: ends a running pipeline, and what its launcher left.

use crate::rundir;
use anyhow::{bail, Result};
use nix::sys::signal::Signal;
use std::time::Duration;

#[derive(clap::Args, Debug)]
pub struct StopArgs {
    #[arg(long, default_value = "default")]
    pub name: String,
}

pub fn stop(args: StopArgs) -> Result<()> {
    let Some(file) = rundir::read(&args.name)? else {
        bail!("no pipeline named `{}` is running", args.name);
    };
    rundir::signal_and_wait(
        &[file.launcher_pid],
        Signal::SIGTERM,
        Duration::from_secs(10),
    );
    // A launcher that did not (or could not) stop its children: do it here.
    let pids: Vec<u32> = file.processes.iter().map(|p| p.pid).collect();
    if !rundir::signal_and_wait(&pids, Signal::SIGTERM, Duration::from_secs(5)) {
        rundir::signal_and_wait(&pids, Signal::SIGKILL, Duration::from_secs(2));
    }
    if !rundir::alive(file.launcher_pid) {
        tms_bus_schema::remove_files(&args.name);
        rundir::remove(&args.name);
    }
    eprintln!("pipeline `{}` stopped", args.name);
    Ok(())
}
