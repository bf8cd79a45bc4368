//! `launcher ack|shelve|unshelve --remote`: the operator action sent to a rig over the
//! fleet, recorded by the rig's bridge with the desk's identity (tms_bridge::operator).

use crate::operator::OperatorArgs;
use anyhow::{bail, Result};
use std::time::Duration;
use tms_records::operator::ActionKind;

/// Where a desk's operator command goes when it is for a rig on the fleet.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct FleetTarget {
    /// Send it to the rig `--name` over the fleet: the Zenoh endpoint of its router,
    /// `tls/HOST:PORT` (with --config) or `tcp/HOST:PORT` (repeatable). The rig's bridge
    /// records it with this desk's identity and answers.
    #[arg(long, value_name = "ENDPOINT")]
    pub remote: Vec<String>,
    /// With --remote: this desk's config, its `[fleet.tls]` (CA, certificate, key). The
    /// desk's name is then its certificate's common name, `desk:<name>`.
    #[arg(long, requires = "remote", value_name = "FILE")]
    pub config: Option<std::path::PathBuf>,
    /// With --remote: the desk's name; without --config the only say on who acts (plain
    /// TCP: no authentication), with it it must match the certificate.
    #[arg(long, requires = "remote")]
    pub desk: Option<String>,
    /// With --remote: the bridges' `[bridge] key_prefix`.
    #[arg(long, default_value = "tms", requires = "remote")]
    pub key_prefix: String,
}

/// Sends the action to the rig and prints its receipt; a refusal or no answer is an error.
pub fn send(op: &OperatorArgs, kind: ActionKind, shelve_s: Option<f64>) -> Result<()> {
    let f = &op.fleet;
    if !(op.timeout.is_finite() && op.timeout > 0.0) {
        bail!("--timeout {}: a duration > 0 [s]", op.timeout);
    }
    let remote = crate::status::remote_of(&f.remote, &f.key_prefix, "*", f.config.as_deref())?;
    let receipt = tms_bridge::operator::send(&tms_bridge::operator::SendOptions {
        remote,
        rig: op.name.clone(),
        action: kind,
        fault: op.fault as u32,
        shelve_s,
        comment: Some(op.comment.clone()).filter(|c| !c.is_empty()),
        desk: f.desk.clone(),
        timeout: Duration::from_secs_f64(op.timeout),
    })?;
    if op.json {
        println!("{}", serde_json::to_string(&receipt)?);
    }
    if !receipt.accepted {
        bail!(
            "rig `{}` refused the {}: {}",
            receipt.rig,
            kind.name(),
            receipt.reason.as_deref().unwrap_or("no reason given")
        );
    }
    if !op.json {
        println!(
            "{} of fault {} recorded by rig `{}` at {} (desk `{}`, request {})",
            kind.name(),
            op.fault,
            receipt.rig,
            receipt.time.as_deref().unwrap_or("?"),
            receipt.desk,
            receipt.id
        );
    }
    Ok(())
}
