//! The worker's command line (`launcher service worker ...`).

#[derive(clap::Args, serde::Serialize, Debug, Clone, PartialEq)]
pub struct Args {
    #[command(flatten)]
    #[serde(flatten)]
    pub pipeline: tms_bus_schema::process::PipelineArgs,
    /// Observer 1..4 (1 pump clog, 2 pump degradation, 3 fan degradation, 4 coolant leak).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=4))]
    pub observer: u32,
    /// Give up if the source has not appeared within this many seconds.
    #[arg(long, default_value_t = 30.0)]
    pub start_timeout_s: f64,
}

impl Args {
    /// What the worker would refuse before it runs: its configuration.
    pub fn check(&self) -> anyhow::Result<()> {
        tms_config::Config::load(self.pipeline.config.as_deref())?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn the_rendered_command_line_parses_back_into_the_same_args() {
        let args = Args {
            pipeline: tms_bus_schema::process::PipelineArgs {
                name: "w".into(),
                config: Some("/run/config.toml".into()),
            },
            observer: 3,
            start_timeout_s: 86400.0,
        };
        let argv = tms_bus_schema::to_argv(&args).unwrap();
        assert_eq!(tms_bus_schema::from_argv::<Args>(&argv).unwrap(), args);
    }
}
