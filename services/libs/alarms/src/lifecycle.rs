//! Each fault's alarm through the states of ISA-18.2 / IEC 62682, and the two alarm-system
//! problems EEMUA 191 asks to be told about: a chattering alarm and an alarm flood.
//!
//! The detector says which faults are present ([`AlarmBoard::observe`]); the operator
//! acknowledges, shelves, unshelves or takes an alarm out of service ([`AlarmBoard::act`]);
//! time passing ends timed shelves, chattering and floods ([`AlarmBoard::tick`]). Every
//! call takes the time `now_s` from its caller (the aggregator passes CLOCK_MONOTONIC in
//! seconds), so the same calls give the same states, and tests need no sleeping.

use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// Faults 1..=4, one alarm each.
pub const FAULTS: usize = 4;
/// A fault raised this many times within [`CHATTER_WINDOW_S`] is chattering.
pub const CHATTER_RAISES: usize = 3;
pub const CHATTER_WINDOW_S: f64 = 60.0;
/// EEMUA 191: more than 10 alarms announced in 10 minutes is a flood.
pub const FLOOD_ALARMS: usize = 10;
pub const FLOOD_WINDOW_S: f64 = 600.0;
/// Longest shelve by default: one 8-hour shift.
pub const MAX_SHELVE_S: f64 = 8.0 * 3600.0;

/// The state of one fault's alarm.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AlarmState {
    /// Not active, nothing to acknowledge.
    #[default]
    Normal,
    /// Active and announced; nobody has acknowledged it yet.
    Unacknowledged,
    /// Active, acknowledged by an operator.
    Acknowledged,
    /// It cleared before anyone acknowledged it: still waiting for an acknowledgement.
    RtnUnacknowledged,
    /// Suppressed by an operator for a while (or until it next clears): still journaled,
    /// not announced.
    Shelved,
    /// Taken out of service (maintenance): journaled, not announced, until put back.
    OutOfService,
}

impl AlarmState {
    pub const ALL: [AlarmState; 6] = [
        AlarmState::Normal,
        AlarmState::Unacknowledged,
        AlarmState::Acknowledged,
        AlarmState::RtnUnacknowledged,
        AlarmState::Shelved,
        AlarmState::OutOfService,
    ];

    pub fn name(self) -> &'static str {
        match self {
            AlarmState::Normal => "normal",
            AlarmState::Unacknowledged => "unacknowledged",
            AlarmState::Acknowledged => "acknowledged",
            AlarmState::RtnUnacknowledged => "rtn-unacknowledged",
            AlarmState::Shelved => "shelved",
            AlarmState::OutOfService => "out-of-service",
        }
    }

    /// Its number on the bus (1..=6; 0 means none).
    pub fn code(self) -> u32 {
        Self::ALL.iter().position(|s| *s == self).unwrap_or(0) as u32 + 1
    }

    pub fn from_code(code: u32) -> Option<Self> {
        Self::ALL.get((code as usize).checked_sub(1)?).copied()
    }

    /// Whether an event of this alarm is announced to the operator.
    pub fn announcing(self) -> bool {
        !matches!(self, AlarmState::Shelved | AlarmState::OutOfService)
    }

    /// What an alarm returns to when a shelve or an out-of-service ends: announced again
    /// if its fault is still present (ISA-18.2: a returning alarm is a new one).
    fn fresh(active: bool) -> Self {
        if active {
            AlarmState::Unacknowledged
        } else {
            AlarmState::Normal
        }
    }
}

impl std::fmt::Display for AlarmState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A state name that is none of [`AlarmState::ALL`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("unknown alarm state `{0}` (one of normal, unacknowledged, acknowledged, rtn-unacknowledged, shelved, out-of-service)")]
pub struct UnknownState(pub String);

impl std::str::FromStr for AlarmState {
    type Err = UnknownState;
    fn from_str(s: &str) -> Result<Self, UnknownState> {
        Self::ALL
            .into_iter()
            .find(|a| a.name() == s)
            .ok_or_else(|| UnknownState(s.to_string()))
    }
}

/// How long a shelve lasts.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Shelve {
    /// Until this time [s, the board's clock], at most [`AlarmPolicy::max_shelve_s`] away.
    Until { until_s: f64 },
    /// Until the alarm next clears.
    OneShot,
}

/// What an operator asks for.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Action {
    Acknowledge,
    /// For this many seconds, or `None`: one-shot (until the alarm clears).
    Shelve(Option<f64>),
    Unshelve,
    OutOfService,
    InService,
}

/// Why an action was refused; the alarm's state is unchanged.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum Refusal {
    #[error("no such fault (faults are 1..4)")]
    UnknownFault,
    #[error("nothing to acknowledge (the alarm is not unacknowledged)")]
    NothingToAcknowledge,
    #[error("longer than the longest shelve allowed ([alarms] max_shelve_s)")]
    ShelveTooLong,
    #[error("a shelve lasts a finite duration > 0 s")]
    ShelveDuration,
    #[error("one-shot shelving needs an active alarm (it ends when the alarm clears)")]
    OneShotNotActive,
    #[error("the alarm is out of service; put it back in service first")]
    OutOfService,
    #[error("the alarm is not shelved")]
    NotShelved,
    #[error("the alarm is already out of service")]
    AlreadyOutOfService,
    #[error("the alarm is not out of service")]
    NotOutOfService,
}

impl Refusal {
    const ALL: [Refusal; 9] = [
        Refusal::UnknownFault,
        Refusal::NothingToAcknowledge,
        Refusal::ShelveTooLong,
        Refusal::ShelveDuration,
        Refusal::OneShotNotActive,
        Refusal::OutOfService,
        Refusal::NotShelved,
        Refusal::AlreadyOutOfService,
        Refusal::NotOutOfService,
    ];

    /// Its number on the bus (1..=9; 0 means the action was done).
    pub fn code(self) -> u32 {
        Self::ALL.iter().position(|r| *r == self).unwrap_or(0) as u32 + 1
    }

    pub fn from_code(code: u32) -> Option<Self> {
        Self::ALL.get((code as usize).checked_sub(1)?).copied()
    }
}

/// One alarm's state change.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Change {
    /// Fault 1..=4.
    pub fault: usize,
    pub from: AlarmState,
    pub to: AlarmState,
}

/// Why a shelve ended by itself.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ShelveEnd {
    /// Its time was up.
    Expired,
    /// A one-shot shelve: the alarm cleared.
    Cleared,
}

/// What the board reports beside the detector's own events.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Notice {
    /// A shelve ended by itself.
    Unshelved { change: Change, why: ShelveEnd },
    /// A fault started chattering (`started`: `raises` within the window), or stopped.
    Chattering {
        fault: usize,
        raises: usize,
        started: bool,
    },
    /// A flood started (`alarms` announced within the window), or ended.
    Flood { alarms: usize, started: bool },
}

/// The limits of alarm management (`[alarms]` of the configuration).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AlarmPolicy {
    /// Longest an operator may shelve an alarm for [s] (ISA-18.2: shelving is timed and
    /// bounded, so nobody forgets a suppressed alarm).
    pub max_shelve_s: f64,
    /// A fault raised this many times within `chatter_window_s` is reported chattering.
    pub chatter_raises: usize,
    pub chatter_window_s: f64,
    /// More than this many alarms announced within `flood_window_s` is reported as a
    /// flood (EEMUA 191: 10 in 10 minutes); it ends at half as many.
    pub flood_alarms: usize,
    pub flood_window_s: f64,
}

impl Default for AlarmPolicy {
    fn default() -> Self {
        Self {
            max_shelve_s: MAX_SHELVE_S,
            chatter_raises: CHATTER_RAISES,
            chatter_window_s: CHATTER_WINDOW_S,
            flood_alarms: FLOOD_ALARMS,
            flood_window_s: FLOOD_WINDOW_S,
        }
    }
}

/// A value of `[alarms]` or `[journal]` out of its range; the message names the key.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{key} = {value}: {why}")]
pub struct PolicyError {
    pub key: &'static str,
    pub value: String,
    pub why: &'static str,
}

pub(crate) fn positive_s(key: &'static str, v: f64) -> Result<(), PolicyError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(PolicyError {
            key,
            value: v.to_string(),
            why: "must be a duration > 0 [s]",
        })
    }
}

impl AlarmPolicy {
    pub fn validate(&self) -> Result<(), PolicyError> {
        positive_s("alarms.max_shelve_s", self.max_shelve_s)?;
        positive_s("alarms.chatter_window_s", self.chatter_window_s)?;
        positive_s("alarms.flood_window_s", self.flood_window_s)?;
        let at_least = |key, v: usize, min| {
            if v >= min {
                Ok(())
            } else {
                Err(PolicyError {
                    key,
                    value: v.to_string(),
                    why: "must be at least 2",
                })
            }
        };
        at_least("alarms.chatter_raises", self.chatter_raises, 2)?;
        at_least("alarms.flood_alarms", self.flood_alarms, 2)
    }
}

/// One fault's alarm.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Alarm {
    pub state: AlarmState,
    /// The detector finds the fault now (whatever the state says about announcing it).
    pub active: bool,
    pub shelve: Option<Shelve>,
    pub chattering: bool,
    /// Times of its raises within the chatter window [s].
    raises_s: VecDeque<f64>,
}

/// The four alarms, and the flood count over all of them. Serialised into the
/// aggregator's state, so a restarted aggregator keeps acknowledgements and shelves.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct AlarmBoard {
    #[serde(skip)]
    policy: AlarmPolicy,
    alarms: [Alarm; FAULTS],
    /// Times alarms were announced within the flood window [s].
    announced_s: VecDeque<f64>,
    flood: bool,
}

fn drop_before(q: &mut VecDeque<f64>, from_s: f64) {
    while q.front().is_some_and(|t| *t <= from_s) {
        q.pop_front();
    }
}

impl AlarmBoard {
    pub fn new(policy: AlarmPolicy) -> Self {
        Self {
            policy,
            ..Self::default()
        }
    }

    /// A board saved by a predecessor, under the policy of this run.
    pub fn resumed(saved: AlarmBoard, policy: AlarmPolicy) -> Self {
        Self { policy, ..saved }
    }

    pub fn policy(&self) -> &AlarmPolicy {
        &self.policy
    }

    pub fn states(&self) -> [AlarmState; FAULTS] {
        self.alarms.clone().map(|a| a.state)
    }

    /// Fault `fault` (1..=4)'s alarm.
    pub fn alarm(&self, fault: usize) -> Option<&Alarm> {
        self.alarms.get(fault.checked_sub(1)?)
    }

    /// Whether events of fault `fault` are announced (not shelved, not out of service).
    pub fn announcing(&self, fault: usize) -> bool {
        self.alarm(fault).is_none_or(|a| a.state.announcing())
    }

    pub fn flood(&self) -> bool {
        self.flood
    }

    /// The detector's verdict after an event: `active[j]` is fault j + 1 present.
    pub fn observe(&mut self, active: [bool; FAULTS], now_s: f64) -> Vec<Notice> {
        let mut out = self.tick(now_s);
        for (j, &now_active) in active.iter().enumerate() {
            let fault = j + 1;
            let a = &mut self.alarms[j];
            if now_active == a.active {
                continue;
            }
            a.active = now_active;
            if now_active {
                a.raises_s.push_back(now_s);
                a.state = match a.state {
                    AlarmState::Normal | AlarmState::RtnUnacknowledged => {
                        AlarmState::Unacknowledged
                    }
                    other => other,
                };
                if a.state == AlarmState::Unacknowledged {
                    out.extend(self.announce(now_s));
                }
                let a = &mut self.alarms[j];
                drop_before(&mut a.raises_s, now_s - self.policy.chatter_window_s);
                if !a.chattering && a.raises_s.len() >= self.policy.chatter_raises {
                    a.chattering = true;
                    out.push(Notice::Chattering {
                        fault,
                        raises: a.raises_s.len(),
                        started: true,
                    });
                }
            } else {
                let from = a.state;
                a.state = match (a.state, a.shelve) {
                    (AlarmState::Unacknowledged, _) => AlarmState::RtnUnacknowledged,
                    (AlarmState::Acknowledged, _) => AlarmState::Normal,
                    (AlarmState::Shelved, Some(Shelve::OneShot)) => AlarmState::Normal,
                    (other, _) => other,
                };
                if from == AlarmState::Shelved && a.state == AlarmState::Normal {
                    a.shelve = None;
                    out.push(Notice::Unshelved {
                        change: Change {
                            fault,
                            from,
                            to: a.state,
                        },
                        why: ShelveEnd::Cleared,
                    });
                }
            }
        }
        out
    }

    /// An alarm announced at `now_s`: counted towards a flood.
    fn announce(&mut self, now_s: f64) -> Option<Notice> {
        self.announced_s.push_back(now_s);
        drop_before(&mut self.announced_s, now_s - self.policy.flood_window_s);
        let n = self.announced_s.len();
        if !self.flood && n > self.policy.flood_alarms {
            self.flood = true;
            return Some(Notice::Flood {
                alarms: n,
                started: true,
            });
        }
        None
    }

    /// What time passing ends: timed shelves, chattering, a flood.
    pub fn tick(&mut self, now_s: f64) -> Vec<Notice> {
        let mut out = Vec::new();
        for j in 0..FAULTS {
            let a = &mut self.alarms[j];
            if let Some(Shelve::Until { until_s }) = a.shelve {
                if now_s >= until_s {
                    let from = a.state;
                    a.shelve = None;
                    a.state = AlarmState::fresh(a.active);
                    let change = Change {
                        fault: j + 1,
                        from,
                        to: a.state,
                    };
                    if a.state == AlarmState::Unacknowledged {
                        out.extend(self.announce(now_s));
                    }
                    out.push(Notice::Unshelved {
                        change,
                        why: ShelveEnd::Expired,
                    });
                }
            }
            let a = &mut self.alarms[j];
            drop_before(&mut a.raises_s, now_s - self.policy.chatter_window_s);
            if a.chattering && a.raises_s.len() < self.policy.chatter_raises {
                a.chattering = false;
                out.push(Notice::Chattering {
                    fault: j + 1,
                    raises: a.raises_s.len(),
                    started: false,
                });
            }
        }
        drop_before(&mut self.announced_s, now_s - self.policy.flood_window_s);
        if self.flood && self.announced_s.len() <= self.policy.flood_alarms / 2 {
            self.flood = false;
            out.push(Notice::Flood {
                alarms: self.announced_s.len(),
                started: false,
            });
        }
        out
    }

    /// An operator's action on fault `fault` (1..=4). Refused, nothing changes. Done,
    /// the change, and what it set off (an alarm announced again may start a flood).
    pub fn act(
        &mut self,
        fault: usize,
        action: Action,
        now_s: f64,
    ) -> Result<(Change, Vec<Notice>), Refusal> {
        let mut notices = self.tick(now_s);
        let max_shelve_s = self.policy.max_shelve_s;
        let a = fault
            .checked_sub(1)
            .and_then(|j| self.alarms.get_mut(j))
            .ok_or(Refusal::UnknownFault)?;
        let from = a.state;
        let oos = from == AlarmState::OutOfService;
        match action {
            Action::Acknowledge => {
                a.state = match from {
                    AlarmState::Unacknowledged => AlarmState::Acknowledged,
                    AlarmState::RtnUnacknowledged => AlarmState::Normal,
                    AlarmState::OutOfService => return Err(Refusal::OutOfService),
                    _ => return Err(Refusal::NothingToAcknowledge),
                }
            }
            Action::Shelve(for_s) => {
                if oos {
                    return Err(Refusal::OutOfService);
                }
                a.shelve = Some(match for_s {
                    Some(s) if !(s.is_finite() && s > 0.0) => return Err(Refusal::ShelveDuration),
                    Some(s) if s > max_shelve_s => return Err(Refusal::ShelveTooLong),
                    Some(s) => Shelve::Until { until_s: now_s + s },
                    None if !a.active => return Err(Refusal::OneShotNotActive),
                    None => Shelve::OneShot,
                });
                a.state = AlarmState::Shelved;
            }
            Action::Unshelve => {
                if from != AlarmState::Shelved {
                    return Err(Refusal::NotShelved);
                }
                a.shelve = None;
                a.state = AlarmState::fresh(a.active);
            }
            Action::OutOfService => {
                if oos {
                    return Err(Refusal::AlreadyOutOfService);
                }
                a.shelve = None;
                a.state = AlarmState::OutOfService;
            }
            Action::InService => {
                if !oos {
                    return Err(Refusal::NotOutOfService);
                }
                a.state = AlarmState::fresh(a.active);
            }
        }
        let to = a.state;
        let returned = to == AlarmState::Unacknowledged && from != to;
        if returned {
            notices.extend(self.announce(now_s));
        }
        Ok((Change { fault, from, to }, notices))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use AlarmState::*;

    const LEAK: usize = 4;

    fn only(fault: usize) -> [bool; FAULTS] {
        let mut a = [false; FAULTS];
        a[fault - 1] = true;
        a
    }

    fn board() -> AlarmBoard {
        AlarmBoard::new(AlarmPolicy::default())
    }

    fn state(b: &AlarmBoard, fault: usize) -> AlarmState {
        b.alarm(fault).unwrap().state
    }

    #[test]
    fn raise_ack_clear_ends_normal() {
        let mut b = board();
        b.observe(only(LEAK), 1.0);
        assert_eq!(state(&b, LEAK), Unacknowledged);
        assert_eq!(state(&b, 1), Normal, "the other alarms are untouched");
        let (c, _) = b.act(LEAK, Action::Acknowledge, 2.0).unwrap();
        assert_eq!((c.from, c.to), (Unacknowledged, Acknowledged));
        b.observe([false; 4], 3.0);
        assert_eq!(state(&b, LEAK), Normal);
        assert_eq!(
            b.act(LEAK, Action::Acknowledge, 4.0),
            Err(Refusal::NothingToAcknowledge)
        );
    }

    #[test]
    fn raise_clear_ack_waits_in_rtn_unacknowledged() {
        let mut b = board();
        b.observe(only(LEAK), 1.0);
        b.observe([false; 4], 2.0);
        assert_eq!(state(&b, LEAK), RtnUnacknowledged);
        let (c, _) = b.act(LEAK, Action::Acknowledge, 3.0).unwrap();
        assert_eq!((c.from, c.to), (RtnUnacknowledged, Normal));
        // Raised again before anyone acknowledged: a new, unacknowledged alarm.
        b.observe(only(2), 4.0);
        b.observe([false; 4], 5.0);
        b.observe(only(2), 6.0);
        assert_eq!(state(&b, 2), Unacknowledged);
    }

    #[test]
    fn a_timed_shelve_suppresses_then_expires_and_the_alarm_returns() {
        let mut b = board();
        b.observe(only(LEAK), 0.0);
        let (c, _) = b.act(LEAK, Action::Shelve(Some(60.0)), 10.0).unwrap();
        assert_eq!(c.to, Shelved);
        assert!(!b.announcing(LEAK));
        b.observe([false; 4], 20.0);
        b.observe(only(LEAK), 30.0);
        assert_eq!(
            state(&b, LEAK),
            Shelved,
            "raised while shelved: still shelved"
        );
        assert!(b.tick(69.9).is_empty(), "not yet");
        let n = b.tick(70.0);
        assert_eq!(
            n,
            vec![Notice::Unshelved {
                change: Change {
                    fault: LEAK,
                    from: Shelved,
                    to: Unacknowledged
                },
                why: ShelveEnd::Expired
            }],
            "still active when the shelve ends: announced again"
        );
        assert!(b.announcing(LEAK));
    }

    #[test]
    fn a_shelve_is_bounded_and_positive() {
        let mut b = board();
        assert_eq!(
            b.act(1, Action::Shelve(Some(MAX_SHELVE_S + 1.0)), 0.0),
            Err(Refusal::ShelveTooLong)
        );
        assert_eq!(
            b.act(1, Action::Shelve(Some(0.0)), 0.0),
            Err(Refusal::ShelveDuration)
        );
        assert_eq!(
            b.act(1, Action::Shelve(Some(f64::NAN)), 0.0),
            Err(Refusal::ShelveDuration)
        );
        assert_eq!(state(&b, 1), Normal);
        assert_eq!(
            b.act(5, Action::Acknowledge, 0.0),
            Err(Refusal::UnknownFault)
        );
        assert_eq!(
            b.act(0, Action::Acknowledge, 0.0),
            Err(Refusal::UnknownFault)
        );
    }

    #[test]
    fn a_one_shot_shelve_ends_when_the_alarm_clears() {
        let mut b = board();
        assert_eq!(
            b.act(LEAK, Action::Shelve(None), 0.0),
            Err(Refusal::OneShotNotActive)
        );
        b.observe(only(LEAK), 1.0);
        b.act(LEAK, Action::Shelve(None), 2.0).unwrap();
        assert_eq!(state(&b, LEAK), Shelved);
        let n = b.observe([false; 4], 3.0);
        assert_eq!(
            n,
            vec![Notice::Unshelved {
                change: Change {
                    fault: LEAK,
                    from: Shelved,
                    to: Normal
                },
                why: ShelveEnd::Cleared
            }]
        );
        b.observe(only(LEAK), 4.0);
        assert_eq!(
            state(&b, LEAK),
            Unacknowledged,
            "the next raise is announced"
        );
    }

    #[test]
    fn unshelve_and_service_return_the_alarm_to_what_its_fault_says() {
        let mut b = board();
        assert_eq!(b.act(3, Action::Unshelve, 0.0), Err(Refusal::NotShelved));
        b.act(3, Action::Shelve(Some(100.0)), 0.0).unwrap();
        let (c, _) = b.act(3, Action::Unshelve, 1.0).unwrap();
        assert_eq!(c.to, Normal, "not active: back to normal");
        b.act(3, Action::OutOfService, 2.0).unwrap();
        assert_eq!(
            b.act(3, Action::Acknowledge, 2.5),
            Err(Refusal::OutOfService)
        );
        assert_eq!(
            b.act(3, Action::Shelve(Some(1.0)), 2.5),
            Err(Refusal::OutOfService)
        );
        b.observe(only(3), 3.0);
        assert_eq!(state(&b, 3), OutOfService);
        assert!(!b.announcing(3));
        assert_eq!(
            b.act(3, Action::OutOfService, 3.5),
            Err(Refusal::AlreadyOutOfService)
        );
        let (c, _) = b.act(3, Action::InService, 4.0).unwrap();
        assert_eq!(c.to, Unacknowledged, "active when back in service");
        assert_eq!(
            b.act(3, Action::InService, 5.0),
            Err(Refusal::NotOutOfService)
        );
    }

    #[test]
    fn three_raises_within_a_minute_are_chattering_until_they_stop() {
        let mut b = board();
        let mut notices = Vec::new();
        for (i, t) in [0.0, 20.0, 40.0].into_iter().enumerate() {
            notices.extend(b.observe(only(2), t));
            notices.extend(b.observe([false; 4], t + 1.0));
            assert_eq!(notices.is_empty(), i < 2, "{i}: {notices:?}");
        }
        assert_eq!(
            notices,
            vec![Notice::Chattering {
                fault: 2,
                raises: 3,
                started: true
            }]
        );
        assert!(b.alarm(2).unwrap().chattering);
        // The first raise leaves the window at 60 s: two in the last minute.
        let n = b.tick(60.0);
        assert_eq!(
            n,
            vec![Notice::Chattering {
                fault: 2,
                raises: 2,
                started: false
            }]
        );
    }

    #[test]
    fn two_raises_a_minute_apart_are_not_chattering() {
        let mut b = board();
        let mut n = Vec::new();
        for t in [0.0, 61.0, 122.0, 183.0] {
            n.extend(b.observe(only(1), t));
            n.extend(b.observe([false; 4], t + 0.5));
        }
        assert!(n.is_empty(), "{n:?}");
    }

    #[test]
    fn more_than_ten_alarms_in_ten_minutes_is_a_flood_which_ends_at_five() {
        let mut b = board();
        let mut n = Vec::new();
        // Eleven announcements, 50 s apart, cycling over the four faults.
        for i in 0..11 {
            let t = 50.0 * i as f64;
            n.extend(b.observe(only(i % 4 + 1), t));
            n.extend(b.observe([false; 4], t + 1.0));
            let flood = n.iter().any(|x| matches!(x, Notice::Flood { .. }));
            assert_eq!(flood, i == 10, "after {} alarms: {n:?}", i + 1);
        }
        assert!(b.flood());
        assert!(n.contains(&Notice::Flood {
            alarms: 11,
            started: true
        }));
        // At t = 750 s those of 0..150 s have left the window: 7 remain, more than 5.
        assert!(!b
            .tick(750.0)
            .iter()
            .any(|x| matches!(x, Notice::Flood { .. })));
        let end = b.tick(1000.0);
        assert_eq!(
            end,
            vec![Notice::Flood {
                alarms: 2,
                started: false
            }]
        );
    }

    #[test]
    fn a_shelved_alarm_does_not_count_towards_a_flood() {
        let mut b = board();
        b.act(1, Action::OutOfService, 0.0).unwrap();
        let mut n = Vec::new();
        for i in 0..20 {
            n.extend(b.observe(only(1), i as f64 * 15.0));
            n.extend(b.observe([false; 4], i as f64 * 15.0 + 1.0));
        }
        assert!(
            !n.iter().any(|x| matches!(x, Notice::Flood { .. })),
            "{n:?}"
        );
        assert!(
            n.iter().any(|x| matches!(x, Notice::Chattering { .. })),
            "chattering is about the fault, shelved or not"
        );
    }

    #[test]
    fn codes_and_names_round_trip() {
        for s in AlarmState::ALL {
            assert_eq!(AlarmState::from_code(s.code()), Some(s));
            assert_eq!(s.name().parse::<AlarmState>(), Ok(s));
        }
        assert_eq!(AlarmState::from_code(0), None);
        assert!("acked".parse::<AlarmState>().is_err());
        for r in Refusal::ALL {
            assert_eq!(Refusal::from_code(r.code()), Some(r));
        }
    }

    #[test]
    fn a_saved_board_resumes_its_shelves() {
        let mut b = board();
        b.observe(only(LEAK), 0.0);
        b.act(LEAK, Action::Shelve(Some(10.0)), 1.0).unwrap();
        let saved = b.clone();
        let mut r = AlarmBoard::resumed(saved, AlarmPolicy::default());
        assert_eq!(r.states(), b.states());
        assert_eq!(r.tick(11.0).len(), 1, "the shelve still expires");
    }

    #[test]
    fn a_policy_out_of_range_names_its_key() {
        let p = AlarmPolicy {
            chatter_window_s: 0.0,
            ..AlarmPolicy::default()
        };
        assert!(p
            .validate()
            .unwrap_err()
            .to_string()
            .starts_with("alarms.chatter_window_s = 0"));
        let p = AlarmPolicy {
            flood_alarms: 1,
            ..AlarmPolicy::default()
        };
        assert!(p
            .validate()
            .unwrap_err()
            .to_string()
            .contains("flood_alarms"));
        AlarmPolicy::default().validate().unwrap();
    }
}
