//! Opening the pipeline's services with one set of QoS, so every process agrees.

use crate::messages::*;
use crate::qos;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event as event_factory, publish_subscribe};
use std::fmt::Debug;
use std::time::Duration;

pub type Pubsub<T> = publish_subscribe::PortFactory<ipc::Service, T, ()>;
pub type Event = event_factory::PortFactory<ipc::Service>;
pub type Pub<T> = Publisher<ipc::Service, T, ()>;
pub type Sub<T> = Subscriber<ipc::Service, T, ()>;
pub type Lis = Listener<ipc::Service>;
pub type Not = Notifier<ipc::Service>;

#[derive(Debug, thiserror::Error)]
pub enum BusError {
    #[error("bus: {what}: {detail}")]
    Iceoryx { what: String, detail: String },
    #[error("bus: {0}")]
    Config(String),
    #[error("bus: {0}")]
    PipelineName(#[from] crate::PipelineNameError),
    /// SIGINT or SIGTERM arrived while waiting.
    #[error("interrupted by a termination signal")]
    Interrupted,
}

fn err<E: Debug>(what: impl Into<String>) -> impl FnOnce(E) -> BusError {
    let what = what.into();
    move |e| BusError::Iceoryx {
        what,
        detail: format!("{e:?}"),
    }
}

/// One process's connection to one pipeline's bus.
pub struct Bus {
    pub node: Node<ipc::Service>,
    pub pipeline: String,
}

impl Bus {
    /// A node named `node_name` on pipeline `pipeline`. Signal handling stays with the
    /// caller (the node installs no handler): every process has its own shutdown flag.
    pub fn open(pipeline: &str, node_name: &str) -> Result<Self, BusError> {
        crate::validate_pipeline_name(pipeline)?;
        iceoryx2::prelude::set_log_level_from_env_or(LogLevel::Error);
        let mut config = Config::default();
        config.global.prefix = FileName::new(crate::file_prefix(pipeline).as_bytes())
            .map_err(err("pipeline file prefix"))?;
        let dir = crate::runtime_dir(pipeline);
        let dir = iceoryx2::prelude::Path::new(dir.to_string_lossy().as_bytes())
            .map_err(err("pipeline runtime directory"))?;
        config.global.set_root_path(&dir);
        // How long an open waits for a service another process is creating. iceoryx2's 1 s
        // default failed under load: 40 pipelines starting side by side on 2 cores left a
        // creator descheduled for longer, and the source's open gave up ("DoesNotExist").
        config.global.creation_timeout = std::time::Duration::from_secs(qos::CREATION_TIMEOUT_S);
        let name = NodeName::new(node_name).map_err(err("node name"))?;
        let node = NodeBuilder::new()
            .name(&name)
            .config(&config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(err("create node"))?;
        tighten_permissions(pipeline);
        Ok(Self {
            node,
            pipeline: pipeline.to_string(),
        })
    }

    fn service_name(&self, what: &str) -> Result<ServiceName, BusError> {
        let s = format!("tms/{}/v{SCHEMA_VERSION}/{what}", self.pipeline);
        ServiceName::new(&s).map_err(err(format!("service name {s}")))
    }

    /// A lossless stream: no safe overflow, a buffer that the credit window never fills.
    /// `history` messages are kept for a subscriber that joins late (a restarted
    /// aggregator takes over what its predecessor had not decided).
    fn stream<T: Debug + ZeroCopySend + Copy + 'static>(
        &self,
        what: &str,
        subscribers: usize,
        publishers: usize,
        history: usize,
    ) -> Result<Pubsub<T>, BusError> {
        self.node
            .service_builder(&self.service_name(what)?)
            .publish_subscribe::<T>()
            .enable_safe_overflow(false)
            .subscriber_max_buffer_size(qos::STREAM_BUFFER)
            .history_size(history)
            .max_subscribers(subscribers)
            .max_publishers(publishers)
            .max_nodes(16)
            .open_or_create()
            .map_err(err(format!("open stream {what}")))
    }

    /// A "latest value" topic: safe overflow (a slow reader never blocks the writer) and
    /// history, so a reader that joins late gets the last values.
    fn latest<T: Debug + ZeroCopySend + Copy + 'static>(
        &self,
        what: &str,
        history: usize,
    ) -> Result<Pubsub<T>, BusError> {
        self.node
            .service_builder(&self.service_name(what)?)
            .publish_subscribe::<T>()
            .enable_safe_overflow(true)
            .subscriber_max_buffer_size(history.max(1))
            .history_size(history)
            .max_subscribers(16)
            .max_publishers(4)
            .max_nodes(20)
            .open_or_create()
            .map_err(err(format!("open topic {what}")))
    }

    pub fn event(&self, what: &str) -> Result<Event, BusError> {
        self.node
            .service_builder(&self.service_name(what)?)
            .event()
            .max_listeners(16)
            .max_notifiers(16)
            .max_nodes(20)
            .open_or_create()
            .map_err(err(format!("open event {what}")))
    }

    /// Source -> workers.
    pub fn samples(&self) -> Result<Pubsub<SensorSample>, BusError> {
        self.stream("samples", 4 + qos::SAMPLE_TAPS, 1, 0)
    }

    /// Worker j -> aggregator.
    pub fn residuals(&self, observer: u32) -> Result<Pubsub<ResidualMsg>, BusError> {
        self.stream(
            &format!("residuals/{observer}"),
            2,
            1,
            qos::RESIDUAL_HISTORY,
        )
    }

    /// Aggregator -> launcher, tail, log bridges.
    pub fn alarms(&self) -> Result<Pubsub<AlarmMsg>, BusError> {
        self.latest("alarms", qos::ALARM_HISTORY)
    }

    /// Operators (`launcher ack`, `shelve` ...) -> aggregator. Lossy (safe overflow)
    /// and without history: a requester sends again until its answer is journaled.
    pub fn operator(&self) -> Result<Pubsub<OperatorMsg>, BusError> {
        self.node
            .service_builder(&self.service_name("operator")?)
            .publish_subscribe::<OperatorMsg>()
            .enable_safe_overflow(true)
            .subscriber_max_buffer_size(qos::OPERATOR_BUFFER)
            .history_size(0)
            .max_subscribers(4)
            .max_publishers(16)
            .max_nodes(24)
            .open_or_create()
            .map_err(err("open topic operator"))
    }

    /// Aggregator and launcher -> launcher, tail, status: health changes.
    pub fn health(&self) -> Result<Pubsub<HealthMsg>, BusError> {
        self.latest("health", qos::HEALTH_HISTORY)
    }

    /// Source -> view: a decimated copy of the samples ([`crate::tap`]), lossy.
    pub fn sample_tap(&self) -> Result<Pubsub<SensorSample>, BusError> {
        self.latest("tap/samples", qos::TAP_BUFFER)
    }

    /// Aggregator -> view: a decimated copy of its decisions ([`crate::tap`]), lossy.
    pub fn observer_tap(&self) -> Result<Pubsub<ObserverFrame>, BusError> {
        self.latest("tap/observers", qos::TAP_BUFFER)
    }

    /// Launcher -> aggregator: how far it read the alarms (the end of the stream
    /// among them). No history: a restarted aggregator waits for its own end.
    pub fn alarms_read(&self) -> Result<Pubsub<AlarmsRead>, BusError> {
        self.latest("alarms/read", 0)
    }

    /// Aggregator -> source.
    pub fn credit(&self) -> Result<Pubsub<Credit>, BusError> {
        self.latest("credit", 1)
    }

    /// Heartbeat of one process (`source`, `worker-1`.., `aggregator`).
    pub fn status(&self, process: &str) -> Result<Pubsub<ProcessStatus>, BusError> {
        self.latest(&format!("status/{process}"), 1)
    }

    /// Removes what processes of this pipeline that died left behind.
    pub fn cleanup_dead_nodes(&self) -> u64 {
        self.node.try_cleanup_dead_nodes().cleanups
    }
}

/// iceoryx2 makes its per-prefix node-id file (`*.global_mgmt`) readable and writable by
/// everyone; this pipeline's processes all run as one user, so its files are made the
/// owner's alone.
fn tighten_permissions(pipeline: &str) {
    use std::os::unix::fs::PermissionsExt;
    for path in crate::pipeline_files(pipeline) {
        if let Ok(meta) = std::fs::symlink_metadata(&path) {
            let mode = meta.permissions().mode();
            if meta.is_file() && mode & 0o077 != 0 {
                let _ =
                    std::fs::set_permissions(&path, std::fs::Permissions::from_mode(mode & 0o700));
            }
        }
    }
}

/// Port helpers with errors that say which port.
pub fn publisher<T: Debug + ZeroCopySend + Copy + 'static>(
    f: &Pubsub<T>,
    what: &str,
) -> Result<Pub<T>, BusError> {
    f.publisher_builder()
        .backpressure_strategy(BackpressureStrategy::DiscardData)
        .create()
        .map_err(err(format!("create publisher {what}")))
}

pub fn subscriber<T: Debug + ZeroCopySend + Copy + 'static>(
    f: &Pubsub<T>,
    what: &str,
) -> Result<Sub<T>, BusError> {
    f.subscriber_builder()
        .create()
        .map_err(err(format!("create subscriber {what}")))
}

pub fn notifier(f: &Event, what: &str) -> Result<Not, BusError> {
    f.notifier_builder()
        .create()
        .map_err(err(format!("create notifier {what}")))
}

pub fn listener(f: &Event, what: &str) -> Result<Lis, BusError> {
    f.listener_builder()
        .create()
        .map_err(err(format!("create listener {what}")))
}

/// Sends one message by copy (they are small and fixed-size).
pub fn send<T: Debug + ZeroCopySend + Copy + 'static>(
    p: &Pub<T>,
    value: T,
) -> Result<usize, BusError> {
    p.send_copy(value).map_err(err("send"))
}

/// Next message, if any.
pub fn receive<T: Debug + ZeroCopySend + Copy + 'static>(
    s: &Sub<T>,
) -> Result<Option<T>, BusError> {
    match s.receive() {
        Ok(Some(sample)) => Ok(Some(*sample.payload())),
        Ok(None) => Ok(None),
        Err(e) => Err(err("receive")(e)),
    }
}

/// Sleeps until a notification arrives or `timeout` passes; consumes every pending
/// notification (otherwise the next wait would return at once). Returns how many came.
pub fn wait(l: &Lis, timeout: Duration) -> Result<u64, BusError> {
    // Under a microsecond is a look, not a sleep: the socket beneath takes the timeout in
    // whole microseconds, and zero means for ever.
    let got = match timeout < Duration::from_micros(1) {
        true => l.try_wait(|_| {}),
        false => l.timed_wait(|_| {}, timeout),
    };
    match got {
        Ok(n) => Ok(n),
        // A signal woke the wait (SIGCONT after a stop, or the shutdown signals, which
        // the caller's own flag handles): nothing arrived, carry on.
        Err(iceoryx2::port::listener::ListenerWaitError::InterruptSignal) => Ok(0),
        Err(e) => Err(err("wait for notification")(e)),
    }
}

/// Wakes the listeners; a listener that went away is not an error.
pub fn notify(n: &Not) {
    let _ = n.notify();
}

/// Makes a port see the ports that appeared on its service since it was created.
pub fn update_connections<P: iceoryx2::port::update_connections::UpdateConnections>(p: &P) {
    let _ = p.update_connections();
}

pub use iceoryx2::port::update_connections::UpdateConnections;
pub use iceoryx2::prelude::PortFactory as ServicePortFactory;

/// The sending end of the aggregator's operator service (`launcher ack`, the bridge): each
/// request is followed by a wake-up on the event the aggregator sleeps on (`residuals`),
/// so an idle aggregator answers at once rather than at its next heartbeat.
pub struct OperatorSender {
    publisher: Pub<OperatorMsg>,
    wake: Not,
}

impl OperatorSender {
    pub fn open(bus: &Bus) -> Result<Self, BusError> {
        Ok(Self {
            publisher: publisher(&bus.operator()?, "operator")?,
            wake: notifier(&bus.event("residuals")?, "residuals")?,
        })
    }

    /// Sends one request (lossy: send again until it is answered); the number of
    /// aggregators it reached.
    pub fn send(&self, msg: OperatorMsg) -> Result<usize, BusError> {
        update_connections(&self.publisher);
        let n = send(&self.publisher, msg)?;
        notify(&self.wake);
        Ok(n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A pipeline's runtime files are in a directory of its own (the longest name's event
    /// sockets included: their paths fit a socket address), and `remove_files` leaves
    /// nothing, a neighbour's file in that directory excepted.
    #[test]
    fn a_pipeline_keeps_its_runtime_files_in_its_own_directory() {
        let name = format!("{:0<32}", format!("own-dir-{}-", std::process::id()));
        let dir = crate::runtime_dir(&name);
        {
            let bus = Bus::open(&name, "n").unwrap();
            let _l = listener(&bus.event("ev").unwrap(), "ev").unwrap();
            let _n = notifier(&bus.event("ev").unwrap(), "ev").unwrap();
            let files = crate::pipeline_files(&name);
            assert!(files.contains(&dir), "{files:?}");
            let sockets: Vec<_> = files
                .iter()
                .filter(|p| p.extension().is_some_and(|e| e == "event"))
                .collect();
            assert!(!sockets.is_empty(), "{files:?}");
            assert!(sockets.iter().all(|p| p.starts_with(&dir)), "{sockets:?}");
            assert!(files
                .iter()
                .all(|p| p.starts_with(&dir) || p.starts_with("/dev/shm")));
        }
        // A file of another pipeline whose name hashed alike stays, and so does the
        // directory; once it is gone, so is the directory.
        std::fs::create_dir_all(&dir).unwrap();
        let other = dir.join("tms_other_x");
        std::fs::write(&other, b"").unwrap();
        crate::remove_files(&name);
        assert!(other.exists());
        assert_eq!(crate::pipeline_files(&name), vec![dir.clone()]);
        std::fs::remove_file(&other).unwrap();
        crate::remove_files(&name);
        assert!(crate::pipeline_files(&name).is_empty());
        assert!(!dir.exists());
    }

    /// A timeout under a microsecond is the socket's "for ever": `wait` must not sleep on
    /// it (a pacing loop that computed 500 ns left would hang until someone notified).
    #[test]
    fn a_sub_microsecond_or_zero_wait_returns_at_once() {
        let name = format!("buswait{}", std::process::id());
        let (tx, rx) = std::sync::mpsc::channel();
        let n = name.clone();
        std::thread::spawn(move || {
            let bus = Bus::open(&n, "waiter").unwrap();
            let l = listener(&bus.event("nobody").unwrap(), "nobody").unwrap();
            for t in [Duration::ZERO, Duration::from_nanos(500)] {
                tx.send(wait(&l, t).unwrap()).unwrap();
            }
        });
        for _ in 0..2 {
            // Generous: the failure is a wait for ever, not a slow one.
            assert_eq!(rx.recv_timeout(Duration::from_secs(20)), Ok(0));
        }
        std::thread::sleep(Duration::from_millis(50));
        crate::remove_files(&name);
    }
}
