//! The router's access control, from the fleet's lists (`[router] rigs`, `desks`).
//!
//! Zenoh's access control is on and denies by default. A party is its TLS certificate's
//! common name, which the fleet's CA vouches for (`launcher fleet-certs`):
//!
//! | party | may | keys |
//! |---|---|---|
//! | `rig:R` (R's bridge) | put | `P/R/alarms`, `P/R/health`, `P/R/bridge`, `P/R/actions` |
//! | | answer queries (declare a queryable, reply) | `P/R/alarms/recent`, `P/R/status` |
//! | | receive operator actions (subscribe; the router forwards puts) | `P/R/operator/*` |
//! | `desk:D` | subscribe (and receive the puts) | `P/*/alarms`, `P/*/health`, `P/*/bridge`, `P/*/actions` |
//! | | query (and receive the replies) | `P/*/alarms/recent`, `P/*/status` |
//! | | put an operator action as D | `P/*/operator/D` |
//! | `router` (another router of the fleet) | everything | `P/**` |
//!
//! Besides, each party is told of the others' declarations it needs to route to them:
//! a rig learns of the desks' subscriptions and queries on its keys (`P/*/...` key
//! expressions, which name no other rig's data), a desk of the rigs' operator-action
//! subscribers and queryables. Nothing else passes: a desk's put on an alarm key, a rig's
//! put under another rig, a query from a rig, anything from a party that is not listed
//! or has no certificate.

use serde::Serialize;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Flow {
    /// From the party into the router.
    Ingress,
    /// From the router to the party.
    Egress,
}

/// The messages a rule is about (Zenoh's `AclMessage` names).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Message {
    Put,
    DeclareSubscriber,
    Query,
    DeclareQueryable,
    Reply,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Rule {
    pub id: String,
    pub permission: &'static str,
    pub flows: Vec<Flow>,
    pub messages: Vec<Message>,
    pub key_exprs: Vec<String>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Subject {
    pub id: String,
    pub cert_common_names: Vec<String>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Policy {
    pub rules: Vec<String>,
    pub subjects: Vec<String>,
}

/// Zenoh's `access_control` section, as typed values.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AccessControl {
    pub enabled: bool,
    pub default_permission: &'static str,
    pub rules: Vec<Rule>,
    pub subjects: Vec<Subject>,
    pub policies: Vec<Policy>,
}

/// The common name of rig `name`'s certificate.
pub fn rig_cn(name: &str) -> String {
    format!("rig:{name}")
}

/// The common name of desk `name`'s certificate.
pub fn desk_cn(name: &str) -> String {
    format!("desk:{name}")
}

/// The common name of a router's certificate.
pub const ROUTER_CN: &str = "router";

/// The keys a desk reads by subscription (`P/*/...`, every rig's).
const STREAMS: [&str; 4] = ["alarms", "health", "bridge", "actions"];
/// The keys a rig answers queries on.
const QUERIES: [&str; 2] = ["alarms/recent", "status"];

fn allow(id: String, flows: &[Flow], messages: &[Message], keys: Vec<String>) -> Rule {
    Rule {
        id,
        permission: "allow",
        flows: flows.to_vec(),
        messages: messages.to_vec(),
        key_exprs: keys,
    }
}

impl AccessControl {
    /// The fleet's rules under `prefix` for these rigs and desks (names already checked:
    /// one key chunk each).
    pub fn fleet(prefix: &str, rigs: &[String], desks: &[String]) -> Self {
        use Flow::{Egress, Ingress};
        use Message::*;
        let under = |rig: &str, tails: &[&str]| -> Vec<String> {
            tails
                .iter()
                .map(|t| format!("{prefix}/{rig}/{t}"))
                .collect()
        };
        let mut ac = AccessControl {
            enabled: true,
            default_permission: "deny",
            rules: Vec::new(),
            subjects: Vec::new(),
            policies: Vec::new(),
        };
        let mut party = |subject: String, cn: String, rules: Vec<Rule>| {
            ac.subjects.push(Subject {
                id: subject.clone(),
                cert_common_names: vec![cn],
            });
            ac.policies.push(Policy {
                rules: rules.iter().map(|r| r.id.clone()).collect(),
                subjects: vec![subject],
            });
            ac.rules.extend(rules);
        };
        for r in rigs {
            let id = |what: &str| format!("rig-{r}-{what}");
            party(
                format!("rig-{r}"),
                rig_cn(r),
                vec![
                    allow(id("publish"), &[Ingress], &[Put], under(r, &STREAMS)),
                    allow(
                        id("answer"),
                        &[Ingress],
                        &[DeclareQueryable, Reply],
                        under(r, &QUERIES),
                    ),
                    allow(
                        id("operator"),
                        &[Ingress],
                        &[DeclareSubscriber],
                        under(r, &["operator/*"]),
                    ),
                    allow(
                        id("actions-in"),
                        &[Egress],
                        &[Put],
                        under(r, &["operator/*"]),
                    ),
                    // The desks' interest in its keys, so its publications and
                    // queryables are routed to them.
                    allow(
                        id("routes"),
                        &[Egress],
                        &[DeclareSubscriber],
                        under("*", &STREAMS),
                    ),
                    allow(id("queries-in"), &[Egress], &[Query], under("*", &QUERIES)),
                ],
            );
        }
        for d in desks {
            let id = |what: &str| format!("desk-{d}-{what}");
            party(
                format!("desk-{d}"),
                desk_cn(d),
                vec![
                    allow(
                        id("subscribe"),
                        &[Ingress],
                        &[DeclareSubscriber],
                        under("*", &STREAMS),
                    ),
                    allow(id("receive"), &[Egress], &[Put], under("*", &STREAMS)),
                    allow(id("query"), &[Ingress], &[Query], under("*", &QUERIES)),
                    allow(
                        id("replies"),
                        &[Egress],
                        &[Reply, DeclareQueryable],
                        under("*", &QUERIES),
                    ),
                    allow(
                        id("act"),
                        &[Ingress],
                        &[Put],
                        under("*", &[&format!("operator/{d}")]),
                    ),
                    // The rigs' operator-action subscribers, so its put is routed.
                    allow(
                        id("act-routes"),
                        &[Egress],
                        &[DeclareSubscriber],
                        under("*", &["operator/*"]),
                    ),
                ],
            );
        }
        party(
            "routers".into(),
            ROUTER_CN.into(),
            vec![allow(
                "router-all".into(),
                &[Ingress, Egress],
                &[Put, DeclareSubscriber, Query, DeclareQueryable, Reply],
                vec![format!("{prefix}/**")],
            )],
        );
        ac
    }

    /// What a subject may do: the union of its policies' rules.
    pub fn rules_of(&self, subject: &str) -> Vec<&Rule> {
        self.policies
            .iter()
            .filter(|p| p.subjects.iter().any(|s| s == subject))
            .flat_map(|p| &p.rules)
            .filter_map(|id| self.rules.iter().find(|r| &r.id == id))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ac() -> AccessControl {
        AccessControl::fleet("tms", &["rig-1".into(), "rig-2".into()], &["alice".into()])
    }

    /// Every key a party may put on (ingress put).
    fn puts(ac: &AccessControl, subject: &str) -> Vec<String> {
        ac.rules_of(subject)
            .into_iter()
            .filter(|r| r.flows.contains(&Flow::Ingress) && r.messages.contains(&Message::Put))
            .flat_map(|r| r.key_exprs.clone())
            .collect()
    }

    #[test]
    fn a_rig_puts_only_under_its_own_key() {
        let ac = ac();
        let p = puts(&ac, "rig-rig-1");
        assert!(!p.is_empty());
        assert!(p.iter().all(|k| k.starts_with("tms/rig-1/")), "{p:?}");
        assert!(!p.iter().any(|k| k.contains("operator")), "{p:?}");
        // Its ingress rules (what it sends into the fleet) are all under its key.
        for r in ac.rules_of("rig-rig-1") {
            if r.flows.contains(&Flow::Ingress) {
                assert!(
                    r.key_exprs.iter().all(|k| k.starts_with("tms/rig-1/")),
                    "{r:?}"
                );
                assert!(!r.messages.contains(&Message::Query), "{r:?}");
            }
        }
    }

    #[test]
    fn a_desk_reads_and_puts_only_its_own_operator_actions() {
        let ac = ac();
        assert_eq!(
            puts(&ac, "desk-alice"),
            vec!["tms/*/operator/alice".to_string()]
        );
        for r in ac.rules_of("desk-alice") {
            if r.flows.contains(&Flow::Ingress) {
                assert!(
                    !r.messages.contains(&Message::DeclareQueryable)
                        && !r.messages.contains(&Message::Reply),
                    "a desk answers nothing: {r:?}"
                );
            }
        }
    }

    #[test]
    fn deny_by_default_each_party_by_its_common_name() {
        let ac = ac();
        assert!(ac.enabled);
        assert_eq!(ac.default_permission, "deny");
        let cns: Vec<&str> = ac
            .subjects
            .iter()
            .map(|s| s.cert_common_names[0].as_str())
            .collect();
        assert_eq!(cns, ["rig:rig-1", "rig:rig-2", "desk:alice", "router"]);
        let json = serde_json::to_value(&ac).unwrap();
        assert_eq!(json["rules"][0]["messages"][0], "put");
        assert_eq!(json["rules"][0]["flows"][0], "ingress");
        // Rule ids are unique, and every policy names rules that exist.
        let mut ids: Vec<&str> = ac.rules.iter().map(|r| r.id.as_str()).collect();
        ids.sort();
        ids.dedup();
        assert_eq!(ids.len(), ac.rules.len());
        for p in &ac.policies {
            for r in &p.rules {
                assert!(ac.rules.iter().any(|x| &x.id == r), "{r}");
            }
        }
    }
}
