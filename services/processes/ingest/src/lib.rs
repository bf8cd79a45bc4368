//! The ingest source: a real sensor feed onto the sample stream, in place of replay.
//!
//! A reader thread blocks on the feed (stdin, a file, a UDP or TCP socket) and hands
//! batches of lines to the main thread, which sleeps on that channel when the feed is
//! quiet. Each line is parsed with the configured column names and units; a line that is
//! malformed, not numeric, not finite or implausible is rejected and counted, never
//! published. Timestamps place each sample on the t_s grid: a repeated or backwards time
//! is rejected, a jump is a gap whose missing samples carry sequence numbers, so the
//! workers and the aggregator restart their windows across it (see `Detector::step_seq`).
//! The start handshake and credit flow control are the replay's.

use anyhow::{bail, Context, Result};
use sensor_csv::{LineParser, Placement, RowError, Sequencer};
use std::io::BufRead;
use std::path::PathBuf;
use std::sync::mpsc::{sync_channel, Receiver, RecvTimeoutError, SyncSender};
use std::time::{Duration, Instant};
use tms_bus_schema::feed::SampleFeed;
use tms_bus_schema::sched::RealTime;
use tms_bus_schema::{role, BusError, Heartbeat, Permanent, Shutdown};
use tms_config::{Config, TimestampSource};

mod args;
pub use args::{feed, Args};

/// The socket address of a `udp://` or `tcp://` feed: no host means loopback; a host
/// other than loopback must be allowed explicitly (`[ingest] allow_remote`).
pub fn bind_address(addr: &str, allow_remote: bool) -> Result<std::net::SocketAddr> {
    use std::net::ToSocketAddrs;
    let text = if addr.starts_with(':') {
        format!("127.0.0.1{addr}")
    } else {
        addr.to_string()
    };
    let sa = text
        .to_socket_addrs()
        .with_context(|| format!("feed address `{addr}`: use HOST:PORT or :PORT"))?
        .next()
        .with_context(|| format!("feed address `{addr}` resolves to nothing"))?;
    if !sa.ip().is_loopback() && !allow_remote {
        bail!(
            "feed address `{addr}` ({sa}) is not loopback; set [ingest] allow_remote = true to accept a sensor feed from the network"
        );
    }
    Ok(sa)
}

/// Where the lines come from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Feed {
    Stdin,
    File { path: PathBuf, follow: bool },
    Udp(String),
    Tcp(String),
}

impl Feed {
    pub fn parse(s: &str, follow: bool) -> Result<Self> {
        if s == "stdin" || s == "-" {
            return Ok(Feed::Stdin);
        }
        if let Some(p) = s.strip_prefix("file:") {
            return Ok(Feed::File {
                path: PathBuf::from(p),
                follow,
            });
        }
        if let Some(a) = s.strip_prefix("udp://") {
            return Ok(Feed::Udp(a.to_string()));
        }
        if let Some(a) = s.strip_prefix("tcp://") {
            return Ok(Feed::Tcp(a.to_string()));
        }
        bail!("feed `{s}`: use stdin, file:PATH, udp://HOST:PORT or tcp://HOST:PORT")
    }
}

/// A batch of lines from the reader thread; `None` is the end of the feed.
type Batch = Option<Vec<String>>;

fn send_lines(tx: &SyncSender<Batch>, lines: Vec<String>) -> bool {
    lines.is_empty() || tx.send(Some(lines)).is_ok()
}

/// Lines of a stream in batches: a batch goes out at 256 lines or as soon as no whole
/// line is left in the buffer (the next read would wait for the writer), so a feed that
/// pauses is not held back by a batch waiting to fill.
fn read_lines<R: std::io::Read>(
    mut r: std::io::BufReader<R>,
    tx: &SyncSender<Batch>,
    follow: bool,
) {
    let mut batch = Vec::with_capacity(256);
    let mut line = String::new();
    loop {
        line.clear();
        match r.read_line(&mut line) {
            Ok(0) => {
                if !send_lines(tx, std::mem::take(&mut batch)) {
                    return;
                }
                if !follow {
                    let _ = tx.send(None);
                    return;
                }
                // A growing file: look again shortly (like `tail -f`).
                std::thread::sleep(Duration::from_millis(50));
            }
            Ok(_) => {
                batch.push(line.trim_end_matches(['\n', '\r']).to_string());
                let more = r.buffer().contains(&b'\n');
                if (!more || batch.len() >= 256) && !send_lines(tx, std::mem::take(&mut batch)) {
                    return;
                }
            }
            Err(_) => {
                // Not UTF-8: pass a marker line that the parser rejects as malformed.
                batch.push("\u{fffd}".to_string());
                let mut skip = Vec::new();
                let _ = r.read_until(b'\n', &mut skip);
            }
        }
    }
}

type Direct = std::io::BufReader<std::fs::File>;

/// Opens the feed (binding sockets now, so nothing sent during the start handshake is
/// lost beyond the kernel's buffer) and starts the reader thread; a plain file (not
/// followed) is returned to be read directly instead.
fn open_feed(feed: &Feed, allow_remote: bool) -> Result<(Option<Receiver<Batch>>, Option<Direct>)> {
    if let Feed::File {
        path,
        follow: false,
    } = feed
    {
        let f = std::fs::File::open(path)
            .with_context(|| format!("cannot open feed file {}", path.display()))?;
        return Ok((None, Some(std::io::BufReader::with_capacity(1 << 18, f))));
    }
    let (tx, rx) = sync_channel::<Batch>(1024);
    match feed.clone() {
        Feed::Stdin => {
            std::thread::spawn(move || {
                read_lines(
                    std::io::BufReader::with_capacity(1 << 16, std::io::stdin()),
                    &tx,
                    false,
                )
            });
        }
        Feed::File { path, follow } => {
            let f = std::fs::File::open(&path)
                .with_context(|| format!("cannot open feed file {}", path.display()))?;
            std::thread::spawn(move || {
                read_lines(std::io::BufReader::with_capacity(1 << 18, f), &tx, follow)
            });
        }
        Feed::Udp(addr) => {
            let sa = bind_address(&addr, allow_remote)?;
            let sock =
                std::net::UdpSocket::bind(sa).with_context(|| format!("cannot bind UDP {sa}"))?;
            std::thread::spawn(move || {
                let mut buf = vec![0u8; 65536];
                loop {
                    let Ok(n) = sock.recv(&mut buf) else { continue };
                    let lines: Vec<String> = match std::str::from_utf8(&buf[..n]) {
                        Ok(text) => text
                            .lines()
                            .filter(|l| !l.is_empty())
                            .map(str::to_string)
                            .collect(),
                        Err(_) => vec!["\u{fffd}".to_string()],
                    };
                    if !send_lines(&tx, lines) {
                        return;
                    }
                }
            });
        }
        Feed::Tcp(addr) => {
            let sa = bind_address(&addr, allow_remote)?;
            let listener = std::net::TcpListener::bind(sa)
                .with_context(|| format!("cannot listen on TCP {sa}"))?;
            std::thread::spawn(move || {
                // One sender at a time; when it disconnects, wait for the next.
                for conn in listener.incoming() {
                    let Ok(conn) = conn else { continue };
                    let mut reader = std::io::BufReader::new(conn);
                    let mut batch = Vec::new();
                    let mut line = String::new();
                    loop {
                        line.clear();
                        match reader.read_line(&mut line) {
                            Ok(0) | Err(_) => break,
                            Ok(_) => batch.push(line.trim_end_matches(['\n', '\r']).to_string()),
                        }
                        let more = reader.buffer().contains(&b'\n');
                        if (!more || batch.len() >= 256)
                            && !send_lines(&tx, std::mem::take(&mut batch))
                        {
                            return;
                        }
                    }
                    if !send_lines(&tx, std::mem::take(&mut batch)) {
                        return;
                    }
                }
            });
        }
    }
    Ok((Some(rx), None))
}

fn reject_index(e: &RowError) -> usize {
    match e {
        RowError::FieldCount { .. } | RowError::NotText => 0,
        RowError::NotANumber { .. } => 1,
        RowError::NonFinite { .. } => 2,
        RowError::OutOfRange { .. } => 3,
    }
}

fn report(hb: &Heartbeat, what: &str) {
    eprintln!(
        "ingest: {what}{} lines, {} published, rejected {:?} ({}), {} gaps, {} missing samples",
        hb.status.samples_in,
        hb.status.samples_out,
        hb.status.rejected,
        tms_bus_schema::REJECT_REASONS.join("/"),
        hb.status.gaps,
        hb.status.lost
    );
}

/// What a line needs besides the parsing state.
struct Ctx<'a> {
    out: &'a mut SampleFeed,
    format: &'a sensor_csv::FeedFormat,
    feed: &'a str,
}

/// Parsing and sequencing state of the feed.
struct Ingestor {
    parser: Option<LineParser>,
    sequencer: Sequencer,
    timestamp: TimestampSource,
    separator: char,
    start: Instant,
    next_seq: u64,
    published: u64,
    /// Added to every sequence number: where a restarted ingest took over.
    seq_offset: u64,
}

impl Ingestor {
    /// One line of the feed; false when shutdown interrupted a wait for credit.
    fn line(&mut self, line: &str, ctx: &mut Ctx) -> Result<bool> {
        let hb = &mut ctx.out.hb;
        hb.status.samples_in += 1;
        if line.trim().is_empty() {
            return Ok(true);
        }
        let Some(p) = self.parser.as_ref() else {
            let header: Vec<&str> = line.split(self.separator).map(str::trim).collect();
            self.parser = Some(LineParser::new(ctx.format, &header).map_err(|e| {
                // A feed whose header names no known column stays so on a restart.
                Permanent(format!("feed {}: header line `{line}`: {e}", ctx.feed))
            })?);
            return Ok(true);
        };
        let m = match p.parse(line) {
            Ok(m) => m,
            Err(e) => {
                hb.status.rejected[reject_index(&e)] += 1;
                return Ok(true);
            }
        };
        let (seq, t) = match self.timestamp {
            TimestampSource::Arrival => {
                let s = self.next_seq;
                self.next_seq += 1;
                (s, self.start.elapsed().as_secs_f64())
            }
            // A feed at another rate than the design's: the error `diagnose` gives for
            // the same recording; no restart can cure it.
            TimestampSource::Feed => match self
                .sequencer
                .place_checked(m.t_s)
                .map_err(|e| Permanent(format!("feed {}: {e}", ctx.feed)))?
            {
                Placement::Next { seq, missing } => {
                    if missing > 0 {
                        hb.status.gaps += 1;
                        hb.status.lost += missing;
                    }
                    (seq, m.t_s)
                }
                Placement::Repeat => {
                    hb.status.rejected[4] += 1;
                    return Ok(true);
                }
                Placement::Backwards => {
                    hb.status.rejected[5] += 1;
                    return Ok(true);
                }
            },
        };
        match ctx
            .out
            .publish(seq + self.seq_offset, t, m.y.into(), m.u.into())
        {
            Ok(()) => {}
            Err(BusError::Interrupted) => return Ok(false),
            Err(e) => return Err(e.into()),
        }
        self.published += 1;
        Ok(true)
    }
}

/// A plain file, read here line by line into one buffer: no thread, no copies. A line that
/// is not UTF-8 is counted rejected and skipped.
fn read_file(reader: &mut Direct, ing: &mut Ingestor, ctx: &mut Ctx) -> Result<()> {
    let mut line = String::new();
    loop {
        line.clear();
        match reader.read_line(&mut line) {
            Ok(0) => return Ok(()),
            Ok(_) => {
                if !ing.line(line.trim_end_matches(['\n', '\r']), ctx)? {
                    return Ok(());
                }
            }
            Err(_) => {
                ctx.out.hb.status.samples_in += 1;
                ctx.out.hb.status.rejected[0] += 1;
                let mut skip = Vec::new();
                let _ = reader.read_until(b'\n', &mut skip);
            }
        }
        if ing.published.is_multiple_of(1024) {
            ctx.out.hb.tick();
        }
    }
}

/// The batches of lines a reader thread sends, until the feed ends, a shutdown, or (with
/// `end_after_idle_s`) a silence after data. Idle, it wakes for its heartbeat only (at
/// the idle pace once nothing moved).
fn read_batches(
    lines: Option<&Receiver<Batch>>,
    end_after_idle_s: Option<f64>,
    ing: &mut Ingestor,
    ctx: &mut Ctx,
    shutdown: &Shutdown,
) -> Result<()> {
    let mut last_data = Instant::now();
    let mut last_reported = [0u64; 6];
    while !shutdown.requested() {
        let batch = match lines.map(|l| l.recv_timeout(ctx.out.hb.due_in())) {
            Some(Ok(Some(b))) => b,
            Some(Ok(None)) | Some(Err(RecvTimeoutError::Disconnected)) | None => break,
            Some(Err(RecvTimeoutError::Timeout)) => {
                ctx.out.hb.tick();
                if end_after_idle_s
                    .is_some_and(|s| ing.published > 0 && last_data.elapsed().as_secs_f64() > s)
                {
                    break;
                }
                continue;
            }
        };
        last_data = Instant::now();
        let mut go_on = true;
        for line in batch {
            if !ing.line(&line, ctx)? {
                go_on = false;
                break;
            }
        }
        ctx.out.flush();
        if ctx.out.hb.status.rejected != last_reported {
            last_reported = ctx.out.hb.status.rejected;
            report(&ctx.out.hb, "");
        }
        ctx.out.hb.tick();
        if !go_on {
            break;
        }
    }
    Ok(())
}

pub fn run(args: Args) -> Result<()> {
    let shutdown = Shutdown::install()?;
    let setup = Config::load(args.pipeline.config.as_deref())?;
    let ing = &setup.config.ingest;
    let (feed_text, feed) = feed(args.feed.as_deref(), ing)?;
    let t_s = setup.plant.p.t_s;
    // Before the feed's reader threads start, which inherit it (so the bus's opening
    // below runs under it too; the design, above, does not).
    let rt = RealTime::enter(setup.config.pipeline.rt_priority, "ingest");
    let (lines, direct) = open_feed(&feed, ing.allow_remote)?;

    let mut out = match SampleFeed::connect_as(
        &args.pipeline.name,
        role::INGEST,
        Duration::from_secs(3600),
        Some(shutdown.clone()),
    ) {
        Ok(f) => f,
        Err(BusError::Interrupted) => return Ok(()),
        Err(e) => return Err(e.into()),
    };
    out.notify_each = false;
    let seq_offset = if args.resume { out.resume_seq() } else { 0 };
    out.start_at(seq_offset);

    let mut ing_state = Ingestor {
        parser: match &ing.format.header {
            Some(h) => {
                let h: Vec<&str> = h.iter().map(String::as_str).collect();
                Some(LineParser::new(&ing.format, &h)?)
            }
            None => None,
        },
        sequencer: Sequencer::new(t_s),
        timestamp: ing.timestamp,
        separator: ing.format.separator,
        start: Instant::now(),
        next_seq: 0,
        published: 0,
        seq_offset,
    };
    let mut ctx = Ctx {
        out: &mut out,
        format: &ing.format,
        feed: &feed_text,
    };
    match direct {
        Some(mut reader) => read_file(&mut reader, &mut ing_state, &mut ctx)?,
        None => read_batches(
            lines.as_ref(),
            ing.end_after_idle_s,
            &mut ing_state,
            &mut ctx,
            &shutdown,
        )?,
    }
    out.flush();
    drop(rt);
    match out.finish() {
        Ok(()) | Err(BusError::Interrupted) => {}
        Err(e) => return Err(e.into()),
    }
    report(&out.hb, "end of feed: ");
    Ok(())
}
