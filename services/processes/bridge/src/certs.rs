//! `launcher fleet-certs`: a CA and certificates for a fleet, for tests and small fleets
//! (a site with its own PKI issues the same names from it instead).
//!
//! Names, which the router's access control admits parties by ([`crate::acl`]):
//! - `ca.pem`, `ca.key`: the fleet's CA (common name `tms-fdd fleet CA`). Keep `ca.key`
//!   off the fleet; run the command again with the same `--out` to add parties (it
//!   signs with the CA it finds there).
//! - `router.pem`, `router.key`: common name `router`, valid for the `--host` names and
//!   addresses a desk or rig connects to (`verify_name_on_connect`).
//! - `rig-<name>.pem`, `.key`: common name `rig:<name>`, `<name>` its `[pipeline] name`.
//! - `desk-<name>.pem`, `.key`: common name `desk:<name>`.
//!
//! Keys are ECDSA P-256 (PKCS#8), written readable by their owner only.

use crate::acl::{desk_cn, rig_cn, ROUTER_CN};
use anyhow::{anyhow, bail, Context, Result};
use rcgen::{
    BasicConstraints, CertificateParams, DistinguishedName, DnType, ExtendedKeyUsagePurpose, IsCa,
    Issuer, KeyPair, KeyUsagePurpose,
};
use std::io::Write;
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};

/// The CA's common name.
pub const CA_CN: &str = "tms-fdd fleet CA";

/// What to make.
#[derive(Debug, Clone)]
pub struct Request {
    pub out: PathBuf,
    pub rigs: Vec<String>,
    pub desks: Vec<String>,
    /// Names and addresses the router's certificate is valid for; empty: no router
    /// certificate.
    pub router_hosts: Vec<String>,
    /// Validity of each certificate from today [days].
    pub days: u32,
}

/// What was written.
#[derive(Debug, Clone)]
pub struct Made {
    /// The CA was made now (false: an existing one in `out` signed).
    pub new_ca: bool,
    pub files: Vec<PathBuf>,
}

/// The files of party `stem` (`router`, `rig-<name>`, `desk-<name>`) in `dir`.
pub fn files_of(dir: &Path, stem: &str) -> (PathBuf, PathBuf) {
    (
        dir.join(format!("{stem}.pem")),
        dir.join(format!("{stem}.key")),
    )
}

fn write_file(path: &Path, text: &str, mode: u32) -> Result<()> {
    // Replaced, not rewritten in place: a key is never readable by others, even briefly.
    let tmp = path.with_extension("tmp");
    let _ = std::fs::remove_file(&tmp);
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(mode)
        .open(&tmp)
        .with_context(|| format!("cannot create {}", tmp.display()))?;
    f.write_all(text.as_bytes())
        .and_then(|()| f.sync_all())
        .with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("cannot write {}", path.display()))
}

fn days_since_epoch() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs() as i64 / 86_400)
}

/// Valid from the start of day `from` to the start of day `to` (days since 1970-01-01).
fn set_validity(p: &mut CertificateParams, from: i64, to: i64) {
    let ymd = |days| {
        let (y, m, d) = tms_records::operator::civil_from_days(days);
        rcgen::date_time_ymd(y as i32, m as u8, d as u8)
    };
    p.not_before = ymd(from);
    p.not_after = ymd(to);
}

/// Leaf parameters: common name `cn`, alternative names `sans`, valid from yesterday
/// (clocks of a fleet differ) for `days`.
fn leaf(
    cn: &str,
    sans: Vec<String>,
    days: u32,
    usages: &[ExtendedKeyUsagePurpose],
) -> Result<CertificateParams> {
    let mut p = CertificateParams::new(sans).map_err(|e| anyhow!("certificate of {cn:?}: {e}"))?;
    let mut dn = DistinguishedName::new();
    dn.push(DnType::CommonName, cn);
    p.distinguished_name = dn;
    let today = days_since_epoch();
    set_validity(&mut p, today - 1, today + i64::from(days));
    p.key_usages = vec![KeyUsagePurpose::DigitalSignature];
    p.extended_key_usages = usages.to_vec();
    p.use_authority_key_identifier_extension = true;
    Ok(p)
}

/// Makes the CA (or loads the one in `req.out`) and the certificates asked for.
pub fn make(req: &Request) -> Result<Made> {
    for (list, what) in [(&req.rigs, "--rig"), (&req.desks, "--desk")] {
        for n in list {
            tms_config::check_party_name(what, n)?;
        }
    }
    if req.days == 0 {
        bail!("--days 0: a certificate must be valid for a day at least");
    }
    std::fs::create_dir_all(&req.out)
        .with_context(|| format!("cannot create {}", req.out.display()))?;
    let (ca_pem, ca_key) = files_of(&req.out, "ca");
    let mut files = Vec::new();
    let new_ca = !(ca_pem.exists() && ca_key.exists());
    let issuer = if new_ca {
        let key = KeyPair::generate().map_err(|e| anyhow!("CA key: {e}"))?;
        let mut p = CertificateParams::default();
        let mut dn = DistinguishedName::new();
        dn.push(DnType::CommonName, CA_CN);
        p.distinguished_name = dn;
        p.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
        p.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
        let today = days_since_epoch();
        // The CA outlives the certificates it signs later.
        set_validity(&mut p, today - 1, today + 10 * i64::from(req.days.max(365)));
        let cert = p.self_signed(&key).map_err(|e| anyhow!("CA: {e}"))?;
        write_file(&ca_pem, &cert.pem(), 0o644)?;
        write_file(&ca_key, &key.serialize_pem(), 0o600)?;
        files.extend([ca_pem.clone(), ca_key.clone()]);
        Issuer::new(p, key)
    } else {
        let read = |p: &Path| {
            std::fs::read_to_string(p).with_context(|| format!("cannot read {}", p.display()))
        };
        let key = KeyPair::from_pem(&read(&ca_key)?)
            .map_err(|e| anyhow!("{}: not a private key: {e}", ca_key.display()))?;
        Issuer::from_ca_cert_pem(&read(&ca_pem)?, key)
            .map_err(|e| anyhow!("{}: not a CA certificate: {e}", ca_pem.display()))?
    };
    use ExtendedKeyUsagePurpose::{ClientAuth, ServerAuth};
    let mut parties: Vec<(String, String, Vec<String>, Vec<ExtendedKeyUsagePurpose>)> = Vec::new();
    if !req.router_hosts.is_empty() {
        parties.push((
            "router".into(),
            ROUTER_CN.into(),
            req.router_hosts.clone(),
            // A router also connects to other routers of the fleet.
            vec![ServerAuth, ClientAuth],
        ));
    }
    for r in &req.rigs {
        // A rig's bridge may listen (two hosts, no router): valid for its name too.
        parties.push((
            format!("rig-{r}"),
            rig_cn(r),
            vec![r.clone()],
            vec![ClientAuth, ServerAuth],
        ));
    }
    for d in &req.desks {
        parties.push((format!("desk-{d}"), desk_cn(d), vec![], vec![ClientAuth]));
    }
    for (stem, cn, sans, usages) in parties {
        let key = KeyPair::generate().map_err(|e| anyhow!("key of {cn:?}: {e}"))?;
        let cert = leaf(&cn, sans, req.days, &usages)?
            .signed_by(&key, &issuer)
            .map_err(|e| anyhow!("certificate of {cn:?}: {e}"))?;
        let (pem, keyf) = files_of(&req.out, &stem);
        write_file(&pem, &cert.pem(), 0o644)?;
        write_file(&keyf, &key.serialize_pem(), 0o600)?;
        files.extend([pem, keyf]);
    }
    Ok(Made { new_ca, files })
}

/// The common name of the first certificate in a PEM file (a party's own).
pub fn common_name(pem_file: &Path) -> Result<String> {
    let bytes =
        std::fs::read(pem_file).with_context(|| format!("cannot read {}", pem_file.display()))?;
    let (_, pem) = x509_parser::pem::parse_x509_pem(&bytes)
        .map_err(|e| anyhow!("{}: not a PEM certificate: {e}", pem_file.display()))?;
    let cert = pem
        .parse_x509()
        .map_err(|e| anyhow!("{}: not an X.509 certificate: {e}", pem_file.display()))?;
    let cn = cert
        .subject()
        .iter_common_name()
        .next()
        .and_then(|cn| cn.as_str().ok())
        .ok_or_else(|| anyhow!("{}: the certificate has no common name", pem_file.display()))?;
    Ok(cn.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_fleet_is_made_with_the_names_the_router_admits() {
        let dir = std::env::temp_dir().join(format!("tms-certs-test-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let req = Request {
            out: dir.clone(),
            rigs: vec!["rig-1".into()],
            desks: vec!["alice".into()],
            router_hosts: vec!["localhost".into(), "127.0.0.1".into()],
            days: 30,
        };
        let made = make(&req).unwrap();
        assert!(made.new_ca);
        assert_eq!(made.files.len(), 8, "{:?}", made.files);
        assert_eq!(common_name(&dir.join("ca.pem")).unwrap(), CA_CN);
        assert_eq!(common_name(&dir.join("router.pem")).unwrap(), "router");
        assert_eq!(
            common_name(&dir.join("rig-rig-1.pem")).unwrap(),
            "rig:rig-1"
        );
        assert_eq!(
            common_name(&dir.join("desk-alice.pem")).unwrap(),
            "desk:alice"
        );
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(dir.join("desk-alice.key"))
            .unwrap()
            .permissions()
            .mode();
        assert_eq!(mode & 0o077, 0, "key readable by others: {mode:o}");
        // Again with the same directory: the CA is kept, a new desk is signed by it.
        let ca = std::fs::read(dir.join("ca.pem")).unwrap();
        let again = make(&Request {
            desks: vec!["bob".into()],
            rigs: vec![],
            router_hosts: vec![],
            ..req.clone()
        })
        .unwrap();
        assert!(!again.new_ca);
        assert_eq!(std::fs::read(dir.join("ca.pem")).unwrap(), ca);
        assert_eq!(common_name(&dir.join("desk-bob.pem")).unwrap(), "desk:bob");
        let e = make(&Request {
            rigs: vec!["rig/1".into()],
            ..req
        })
        .unwrap_err();
        assert!(e.to_string().contains("--rig"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
