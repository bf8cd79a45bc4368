//! The ingest's command line (`launcher service ingest ...`) and the one check of its
//! feed, which `launcher start` runs too before it spawns the ingest.

use crate::{bind_address, Feed};
use anyhow::{Context, Result};
use tms_config::IngestConfig;

#[derive(clap::Args, serde::Serialize, Debug, Clone, PartialEq)]
pub struct Args {
    #[command(flatten)]
    #[serde(flatten)]
    pub pipeline: tms_bus_schema::process::PipelineArgs,
    /// Feed: stdin, file:PATH, udp://HOST:PORT or tcp://HOST:PORT (overrides [ingest]
    /// feed). `udp://:PORT` binds to loopback; other than loopback needs [ingest]
    /// allow_remote = true.
    #[arg(long)]
    pub feed: Option<String>,
    /// Take over a running pipeline (this ingest was restarted): number the samples on
    /// from where the aggregator stands.
    #[arg(long)]
    pub resume: bool,
}

impl Args {
    /// What the ingest would refuse before it reads a line: its configuration, its feed.
    pub fn check(&self) -> Result<()> {
        let setup = tms_config::Config::load(self.pipeline.config.as_deref())?;
        feed(self.feed.as_deref(), &setup.config.ingest)?;
        if let Some(h) = &setup.config.ingest.format.header {
            let h: Vec<&str> = h.iter().map(String::as_str).collect();
            sensor_csv::LineParser::new(&setup.config.ingest.format, &h)?;
        }
        Ok(())
    }
}

/// The feed the ingest reads (`--feed`, else `[ingest] feed`) and its text, checked as
/// the ingest opens it: a socket address it may bind, a file that exists.
pub fn feed(given: Option<&str>, ing: &IngestConfig) -> Result<(String, Feed)> {
    let text = given
        .map(str::to_string)
        .or_else(|| ing.feed.clone())
        .context("no feed: give --feed or [ingest] feed")?;
    let feed = Feed::parse(&text, ing.follow)?;
    match &feed {
        Feed::Udp(a) | Feed::Tcp(a) => {
            bind_address(a, ing.allow_remote)?;
        }
        Feed::File { path, .. } => {
            std::fs::metadata(path)
                .with_context(|| format!("cannot open feed file {}", path.display()))?;
        }
        Feed::Stdin => {}
    }
    Ok((text, feed))
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn the_rendered_command_line_parses_back_into_the_same_args() {
        let args = Args {
            pipeline: tms_bus_schema::process::PipelineArgs {
                name: "in-2".into(),
                config: Some("/run/config.toml".into()),
            },
            feed: Some("udp://:19999".into()),
            resume: true,
        };
        let argv = tms_bus_schema::to_argv(&args).unwrap();
        assert_eq!(tms_bus_schema::from_argv::<Args>(&argv).unwrap(), args);
    }

    #[test]
    fn a_network_address_is_refused_unless_allowed() {
        let mut ing = IngestConfig::default();
        let err = feed(Some("udp://0.0.0.0:19999"), &ing).unwrap_err();
        assert!(format!("{err:#}").contains("is not loopback"), "{err:#}");
        ing.allow_remote = true;
        assert!(feed(Some("udp://0.0.0.0:19999"), &ing).is_ok());
        assert!(feed(Some("udp://:19999"), &IngestConfig::default()).is_ok());
        assert!(feed(Some("file:/nonexistent/feed.csv"), &ing).is_err());
        assert!(feed(None, &IngestConfig::default()).is_err());
    }
}
