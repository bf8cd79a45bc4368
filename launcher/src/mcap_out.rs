//! MCAP files of a run: the channels of `tms_records::channels`, LZ4-compressed chunks and
//! the summary index, so Foxglove, Lichtblick, PlotJuggler and Python's `mcap` seek and plot
//! them. Log time and publish time are the sample's feed time [ns]; a message's sequence
//! number is its sample index k (mod 2^32).

use anyhow::{Context, Result};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use tms_detection::{AlarmRecord, DetectorStep};
use tms_plant::Measurement;
use tms_records::channels::{
    log_time_ns, to_json, Channel, ObserverMessage, SampleMessage, MESSAGE_ENCODING,
    SCHEMA_ENCODING,
};

/// An MCAP file being written, with every channel registered up front (a reader sees the
/// same topics whether or not a run had events).
pub struct McapOut {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    /// Channel ids in [`Channel::LIVE`] order; None where not registered (a run's file
    /// has no alarm states).
    ids: [Option<u16>; 8],
}

/// What was written, for the closing line.
pub struct Written {
    pub messages: u64,
    pub bytes: u64,
}

/// Its place in [`Channel::LIVE`] (where its id is kept).
fn id_index(c: Channel) -> usize {
    Channel::LIVE.iter().position(|l| *l == c).unwrap_or(0)
}

impl McapOut {
    /// Creates `path`; `metadata` (source file, rate, thresholds, ...) goes into a `tms`
    /// metadata record.
    pub fn create(path: &Path, metadata: BTreeMap<String, String>) -> Result<Self> {
        let name = path.display();
        let file = File::create(path).with_context(|| format!("cannot create {name}"))?;
        let mut writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Lz4))
            .profile("")
            .create(BufWriter::new(file))
            .with_context(|| format!("{name}: cannot start the MCAP file"))?;
        let mut ids = [None; 8];
        for &c in Channel::ALL {
            let d = c.def();
            let schema = writer
                .add_schema(d.schema_name, SCHEMA_ENCODING, d.schema.as_bytes())
                .with_context(|| format!("{name}: schema {}", d.schema_name))?;
            ids[id_index(c)] = Some(
                writer
                    .add_channel(schema, &d.topic, MESSAGE_ENCODING, &BTreeMap::new())
                    .with_context(|| format!("{name}: channel {}", d.topic))?,
            );
        }
        writer
            .write_metadata(&mcap::records::Metadata {
                name: "tms".into(),
                metadata,
            })
            .with_context(|| format!("{name}: metadata"))?;
        Ok(Self {
            path: path.to_path_buf(),
            writer,
            ids,
        })
    }

    fn put(&mut self, c: Channel, k: u64, t_s: f64, data: &[u8]) -> Result<()> {
        let name = self.path.display();
        let t = log_time_ns(t_s).with_context(|| format!("{name}: sample {k}"))?;
        let channel_id = self.ids[id_index(c)]
            .with_context(|| format!("{name}: no channel {}", c.def().topic))?;
        self.writer
            .write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id,
                    sequence: k as u32,
                    log_time: t,
                    publish_time: t,
                },
                data,
            )
            .with_context(|| format!("cannot write {name}"))
    }

    /// One sample on `/tms/samples`, as sample `k` of the stream.
    pub fn sample(&mut self, k: u64, m: &Measurement) -> Result<()> {
        self.put(
            Channel::Samples,
            k,
            m.t_s,
            &to_json(&SampleMessage::new(k, m)),
        )
    }

    /// The detector's step on `/tms/observer/1..4`: each statistic with its threshold and
    /// latest size estimate.
    pub fn observers(
        &mut self,
        t_s: f64,
        step: &DetectorStep,
        thresholds: Option<&[f64; 4]>,
        estimates: &[Option<(f64, f64)>; 4],
    ) -> Result<()> {
        for j in 0..4 {
            let m = ObserverMessage::new(j, t_s, step, thresholds, estimates[j]);
            self.put(Channel::Observer(j), step.k, t_s, &to_json(&m))?;
        }
        Ok(())
    }

    /// A frame of the aggregator's view tap (`record --mcap`): the four observers'
    /// messages at its sample.
    pub fn observer_frame(&mut self, f: &tms_bus_schema::ObserverFrame) -> Result<()> {
        for (j, m) in tms_records::channels::observer_messages(f)
            .iter()
            .enumerate()
        {
            self.put(Channel::Observer(j), f.k, f.t_s, &to_json(m))?;
        }
        Ok(())
    }

    /// One event on `/tms/alarms`, the record `diagnose --json` prints.
    pub fn alarm(&mut self, r: &AlarmRecord) -> Result<()> {
        self.put(Channel::Alarms, r.k, r.t, &to_json(r))
    }

    /// One health event on `/tms/health`, logged at feed time `t_s` (it has none of its own).
    pub fn health(&mut self, r: &tms_records::HealthRecord, t_s: f64) -> Result<()> {
        self.put(Channel::Health, r.seq, t_s, &to_json(r))
    }

    /// Writes the summary and the index, and closes the file.
    pub fn finish(self) -> Result<Written> {
        let Self {
            path, mut writer, ..
        } = self;
        let name = path.display();
        let summary = writer
            .finish()
            .with_context(|| format!("cannot finish {name}"))?;
        let file = writer
            .into_inner()
            .into_inner()
            .map_err(|e| e.into_error())
            .with_context(|| format!("cannot write {name}"))?;
        file.sync_all()
            .with_context(|| format!("cannot sync {name}"))?;
        let bytes = file.metadata().map_or(0, |m| m.len());
        Ok(Written {
            messages: summary.stats.map_or(0, |s| s.message_count),
            bytes,
        })
    }
}

/// Metadata of every file: what wrote it and how its times read.
pub fn metadata(command: &str, source: &str) -> BTreeMap<String, String> {
    BTreeMap::from([
        ("writer".into(), format!("launcher {command}")),
        ("source".into(), source.to_string()),
        (
            "log_time".into(),
            "feed time of the sample [ns] (t = 0 at the feed's zero)".into(),
        ),
    ])
}
