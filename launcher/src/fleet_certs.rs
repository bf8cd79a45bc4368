//! `launcher fleet-certs`: a test CA and certificates for a fleet (tms_bridge::certs).

use anyhow::{bail, Result};

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Directory to write into (created). With ca.pem and ca.key already there, the new
    /// certificates are signed by that CA, so a rig or desk can be added later.
    #[arg(long)]
    pub out: std::path::PathBuf,
    /// A rig's pipeline name: rig-NAME.pem/.key, common name `rig:NAME` (repeatable).
    #[arg(long = "rig", value_name = "NAME")]
    pub rigs: Vec<String>,
    /// A desk's name: desk-NAME.pem/.key, common name `desk:NAME` (repeatable).
    #[arg(long = "desk", value_name = "NAME")]
    pub desks: Vec<String>,
    /// A name or address rigs and desks reach the router by, which its certificate is
    /// valid for (repeatable) [default: localhost, 127.0.0.1, ::1].
    #[arg(long = "router-host", value_name = "HOST")]
    pub router_hosts: Vec<String>,
    /// Make no router certificate (adding rigs or desks to an existing fleet).
    #[arg(long, conflicts_with = "router_hosts")]
    pub no_router: bool,
    /// Validity of the certificates [days].
    #[arg(long, default_value_t = 365)]
    pub days: u32,
}

pub fn run(a: Args) -> Result<()> {
    let router_hosts = match (a.no_router, a.router_hosts.is_empty()) {
        (true, _) => Vec::new(),
        (false, true) => vec!["localhost".into(), "127.0.0.1".into(), "::1".into()],
        (false, false) => a.router_hosts.clone(),
    };
    if a.rigs.is_empty() && a.desks.is_empty() && router_hosts.is_empty() {
        bail!("nothing to make: give --rig, --desk or --router-host");
    }
    let made = tms_bridge::certs::make(&tms_bridge::certs::Request {
        out: a.out.clone(),
        rigs: a.rigs.clone(),
        desks: a.desks.clone(),
        router_hosts: router_hosts.clone(),
        days: a.days,
    })?;
    let ca = a.out.join("ca.pem");
    if made.new_ca {
        println!(
            "new fleet CA {} (its key ca.key signs every certificate: keep it off the fleet's hosts)",
            ca.display()
        );
    } else {
        println!("signed by the existing CA {}", ca.display());
    }
    for f in &made.files {
        println!("  {}", f.display());
    }
    if !router_hosts.is_empty() {
        println!("router certificate valid for {}", router_hosts.join(", "));
    }
    println!(
        "each host gets ca.pem and its own .pem and .key, named in its config's [fleet.tls] (deploy/fleet-tls.toml)"
    );
    Ok(())
}
