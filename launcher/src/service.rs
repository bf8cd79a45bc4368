//! `launcher service NAME ...`: one pipeline process. The interface `launcher start` and
//! the systemd units (deploy/systemd) run, and the one place that renders a process's
//! typed arguments back into its command line.

use crate::record::RecordArgs;
use anyhow::Result;
use tms_bus_schema::{Permanent, Process};

/// The processes, each with the typed arguments of its own crate.
#[derive(clap::Subcommand, Debug, Clone, PartialEq)]
pub enum Service {
    /// The replay: the simulated plant or a recording onto the sample stream.
    Source(tms_replay::Args),
    /// A live sensor feed onto the sample stream, in place of the replay.
    Ingest(tms_ingest::Args),
    /// One unknown-input observer of the bank.
    Worker(tms_uio_worker::Args),
    /// Detection, isolation, estimates and the alarm log.
    Aggregator(tms_aggregator::Args),
    /// A capture of the sample stream in the start handshake.
    Recorder(RecordArgs),
    /// Alarms and health to other hosts over Zenoh.
    Bridge(tms_bridge::Args),
    /// The live view: the taps over the Foxglove WebSocket protocol.
    View(tms_view::Args),
}

impl Service {
    /// Which process of the pipeline it is.
    pub fn process(&self) -> Process {
        match self {
            Service::Source(_) | Service::Ingest(_) => Process::Source,
            Service::Worker(a) => Process::worker(a.observer).unwrap_or(Process::Worker(0)),
            Service::Aggregator(_) => Process::Aggregator,
            Service::Recorder(_) => Process::Recorder,
            Service::Bridge(_) => Process::Bridge,
            Service::View(_) => Process::View,
        }
    }

    /// The arguments after `launcher service`.
    pub fn argv(&self) -> Result<Vec<String>> {
        let (name, args) = match self {
            Service::Source(a) => ("source", tms_bus_schema::to_argv(a)),
            Service::Ingest(a) => ("ingest", tms_bus_schema::to_argv(a)),
            Service::Worker(a) => ("worker", tms_bus_schema::to_argv(a)),
            Service::Aggregator(a) => ("aggregator", tms_bus_schema::to_argv(a)),
            Service::Recorder(a) => ("recorder", tms_bus_schema::to_argv(a)),
            Service::Bridge(a) => ("bridge", tms_bus_schema::to_argv(a)),
            Service::View(a) => ("view", tms_bus_schema::to_argv(a)),
        };
        let mut argv = vec![name.to_string()];
        argv.extend(args?);
        Ok(argv)
    }

    /// The same process, told to take over a running pipeline (a restart of the source
    /// or the aggregator).
    pub fn resumed(&self) -> Service {
        let mut s = self.clone();
        match &mut s {
            Service::Source(a) => a.resume = true,
            Service::Ingest(a) => a.resume = true,
            Service::Aggregator(a) => a.resume = true,
            Service::Worker(_) | Service::Recorder(_) | Service::Bridge(_) | Service::View(_) => {}
        }
        s
    }

    /// What the process would refuse before it starts its loop; the same check runs in
    /// `launcher start` before spawning it and in the process before it runs.
    pub fn check(&self) -> Result<()> {
        match self {
            Service::Source(a) => a.check(),
            Service::Ingest(a) => a.check(),
            Service::Worker(a) => a.check(),
            Service::Aggregator(a) => a.check(),
            Service::Recorder(_) => Ok(()),
            Service::Bridge(a) => a.check(),
            Service::View(a) => a.check(),
        }
    }

    /// The configuration of a process on the decision path (source, worker, aggregator:
    /// the ones `[pipeline] rt_priority` and `cpus` apply to); None for the others.
    fn decision_path_config(&self) -> Option<Option<&std::path::Path>> {
        match self {
            Service::Source(a) => Some(a.pipeline.config.as_deref()),
            Service::Ingest(a) => Some(a.pipeline.config.as_deref()),
            Service::Worker(a) => Some(a.pipeline.config.as_deref()),
            Service::Aggregator(a) => Some(a.pipeline.config.as_deref()),
            Service::Recorder(_) | Service::Bridge(_) | Service::View(_) => None,
        }
    }

    /// Checks, then runs the process. A failed check is [`Permanent`]: the process exits
    /// with `EXIT_PERMANENT` and is not restarted.
    pub fn run(self) -> Result<()> {
        self.check()
            .map_err(|e| anyhow::Error::new(Permanent(format!("{e:#}"))))?;
        if let Some(config) = self.decision_path_config() {
            let pipeline = tms_config::Config::load(config)?.config.pipeline;
            // `rt_priority` is each process's own: only its streaming loop runs under
            // SCHED_FIFO (`tms_bus_schema::sched::RealTime`).
            tms_bus_schema::sched::pin(&pipeline.cpus, self.process().name());
        }
        match self {
            Service::Source(a) => tms_replay::run(a),
            Service::Ingest(a) => tms_ingest::run(a),
            Service::Worker(a) => tms_uio_worker::run(a),
            Service::Aggregator(a) => tms_aggregator::run(a),
            Service::Recorder(a) => crate::record::record(a),
            Service::Bridge(a) => tms_bridge::run(a),
            Service::View(a) => tms_view::run(a),
        }
    }
}

/// Whether an error is one no restart cures (see [`Permanent`]).
pub fn is_permanent(e: &anyhow::Error) -> bool {
    e.chain().any(|c| c.is::<Permanent>())
}
