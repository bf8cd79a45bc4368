//! What the view publishes for what it reads on the bus: the channels of
//! `tms_records::channels`, as JSON, with their log times. Pure: no bus, no server.

use tms_bus_schema::{alarm_kind, flags, AlarmMsg, HealthMsg, ObserverFrame, SensorSample};
use tms_plant::{Measurement, Vector2, Vector6};
use tms_records::channels::{
    observer_messages, to_json, AlarmStatesMessage, Channel, SampleMessage,
};
use tms_records::journal::entry;

/// One message for one channel; its log time is `t_s`, the feed time it is about.
#[derive(Debug, Clone, PartialEq)]
pub struct Out {
    pub channel: Channel,
    pub t_s: f64,
    pub json: Vec<u8>,
}

/// The alarm states go out when an event changes them and at least this often besides,
/// so a client that connects later sees the alarm list within this long [ns].
pub const STATES_EVERY_NS: u64 = 1_000_000_000;

/// What the view knows between messages: where the stream is, and the alarm states.
#[derive(Debug, Clone, Default)]
pub struct Frames {
    pipeline: String,
    t_s: f64,
    k: u64,
    states: [u32; 4],
    states_sent_ns: Option<u64>,
    /// The aggregator's end of stream arrived.
    pub ended: bool,
}

impl Frames {
    pub fn new(pipeline: &str) -> Self {
        Self {
            pipeline: pipeline.to_string(),
            ..Self::default()
        }
    }

    /// A sample of the tap on `/tms/samples`; nothing for the end-of-stream marker.
    pub fn sample(&mut self, s: &SensorSample) -> Option<Out> {
        if s.flags & flags::END_OF_STREAM != 0 {
            return None;
        }
        let m = Measurement {
            k: s.seq as usize,
            t_s: s.t_s,
            y: Vector6::from_row_slice(&s.y),
            u: Vector2::from_row_slice(&s.u),
        };
        Some(Out {
            channel: Channel::Samples,
            t_s: s.t_s,
            json: to_json(&SampleMessage::new(s.seq, &m)),
        })
    }

    /// A decided sample's frame: one message per observer, and the alarm states when
    /// they changed or are due (at `now_ns`).
    pub fn observers(&mut self, f: &ObserverFrame, now_ns: u64) -> Vec<Out> {
        self.t_s = f.t_s;
        self.k = f.k;
        let mut out: Vec<Out> = observer_messages(f)
            .iter()
            .enumerate()
            .map(|(j, m)| Out {
                channel: Channel::Observer(j),
                t_s: f.t_s,
                json: to_json(m),
            })
            .collect();
        let due = self
            .states_sent_ns
            .is_none_or(|t| now_ns.saturating_sub(t) >= STATES_EVERY_NS);
        if f.alarm_state != self.states || due {
            self.states = f.alarm_state;
            out.push(self.states_out(None, now_ns));
        }
        out
    }

    /// A journaled event: a detection event on `/tms/alarms` (as `diagnose` writes it),
    /// and every event's line with the states after it on `/tms/alarm_states`.
    pub fn alarm(&mut self, m: &AlarmMsg, now_ns: u64) -> Vec<Out> {
        if m.kind == alarm_kind::END_OF_STREAM {
            self.ended = true;
            return Vec::new();
        }
        let mut out = Vec::new();
        if matches!(
            m.kind,
            alarm_kind::RAISE | alarm_kind::CLEAR | alarm_kind::ESTIMATE
        ) {
            out.push(Out {
                channel: Channel::Alarms,
                t_s: m.t_s,
                json: to_json(&tms_records::alarm_record(m)),
            });
        }
        if m.t_s > self.t_s {
            (self.t_s, self.k) = (m.t_s, m.k);
        }
        self.states = m.alarm_state;
        let line = entry(m, &self.pipeline).map(|e| e.human());
        out.push(self.states_out(line, now_ns));
        out
    }

    /// A health event on `/tms/health`, at the feed time of the last frame.
    pub fn health(&self, h: &HealthMsg) -> Out {
        Out {
            channel: Channel::Health,
            t_s: self.t_s,
            json: to_json(&tms_records::health_record(h)),
        }
    }

    fn states_out(&mut self, event: Option<String>, now_ns: u64) -> Out {
        self.states_sent_ns = Some(now_ns);
        Out {
            channel: Channel::AlarmStates,
            t_s: self.t_s,
            json: to_json(&AlarmStatesMessage::new(
                self.t_s,
                self.k,
                self.states,
                event,
            )),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::Value;

    fn json(o: &Out) -> Value {
        serde_json::from_slice(&o.json).unwrap()
    }

    fn frame(k: u64, states: [u32; 4]) -> ObserverFrame {
        ObserverFrame {
            k,
            t_s: k as f64 * 2e-3,
            m: [0.1, 0.2, f64::NAN, 0.9],
            threshold: [1.0, 1.0, 1.0, 0.5],
            magnitude: [f64::NAN, f64::NAN, f64::NAN, 0.48],
            magnitude_band: [f64::NAN, f64::NAN, f64::NAN, 0.07],
            above: 0b1000,
            armed: 1,
            live: 0b1011,
            alarm_state: states,
        }
    }

    #[test]
    fn a_frame_is_four_observer_messages_with_statistic_threshold_and_estimate() {
        let mut f = Frames::new("p");
        let out = f.observers(&frame(2275, [1, 1, 1, 2]), 0);
        let obs: Vec<Value> = out
            .iter()
            .filter(|o| matches!(o.channel, Channel::Observer(_)))
            .map(json)
            .collect();
        assert_eq!(obs.len(), 4);
        assert_eq!(obs[3]["statistic"], 0.9);
        assert_eq!(obs[3]["threshold"], 0.5);
        assert!((obs[3]["ratio"].as_f64().unwrap() - 1.8).abs() < 1e-12);
        assert_eq!(obs[3]["above"], true);
        assert_eq!(obs[3]["estimate"], 0.48);
        assert!(obs[2]["statistic"].is_null(), "NaN is null in JSON");
        assert!(obs[0]["estimate"].is_null());
        assert!((out[0].t_s - 4.55).abs() < 1e-12);
    }

    #[test]
    fn alarm_states_go_out_on_a_change_and_once_a_second() {
        let mut f = Frames::new("p");
        let states = |out: &[Out]| {
            out.iter()
                .filter(|o| o.channel == Channel::AlarmStates)
                .map(json)
                .collect::<Vec<_>>()
        };
        assert_eq!(states(&f.observers(&frame(1, [1; 4]), 0)).len(), 1);
        assert!(states(&f.observers(&frame(2, [1; 4]), 20_000_000)).is_empty());
        let raised = states(&f.observers(&frame(3, [1, 1, 1, 2]), 40_000_000));
        assert_eq!(raised[0]["coolant_leak"], "unacknowledged");
        assert_eq!(raised[0]["active"], 1);
        assert!(raised[0]["event"].is_null());
        assert!(states(&f.observers(&frame(4, [1, 1, 1, 2]), 60_000_000)).is_empty());
        assert_eq!(
            states(&f.observers(&frame(5, [1, 1, 1, 2]), 1_040_000_000)).len(),
            1
        );
    }

    #[test]
    fn a_raise_is_an_alarm_and_a_state_line_and_the_end_is_noted() {
        let mut f = Frames::new("p");
        let m = AlarmMsg {
            kind: alarm_kind::RAISE,
            k: 2275,
            t_s: 4.55,
            fault: 4,
            observers: 0b1000,
            live: 0b1111,
            changed: 0b1000,
            alarm_state: [1, 1, 1, 2],
            ..AlarmMsg::default()
        };
        let out = f.alarm(&m, 0);
        assert_eq!(out.len(), 2);
        assert_eq!(out[0].channel, Channel::Alarms);
        assert_eq!(json(&out[0])["event"], "raise");
        let states = json(&out[1]);
        assert_eq!(states["coolant_leak"], "unacknowledged");
        assert!(
            states["event"].as_str().unwrap().contains("coolant-leak"),
            "{states}"
        );
        // An acknowledgement: no detection event, a state line.
        let ack = AlarmMsg {
            kind: alarm_kind::ACK,
            fault: 4,
            alarm_state: [1, 1, 1, 3],
            ..m
        };
        let out = f.alarm(&ack, 0);
        assert_eq!(out.len(), 1);
        assert_eq!(json(&out[0])["coolant_leak"], "acknowledged");
        assert!(!f.ended);
        f.alarm(
            &AlarmMsg {
                kind: alarm_kind::END_OF_STREAM,
                ..AlarmMsg::default()
            },
            0,
        );
        assert!(f.ended);
    }

    #[test]
    fn samples_carry_the_channels_and_the_end_marker_is_not_one() {
        let mut f = Frames::new("p");
        let s = SensorSample {
            seq: 7,
            t_s: 0.014,
            y: [353.0, 343.0, 320.0, 600.0, 32.0, 300.0],
            u: [0.8, 0.75],
            ..SensorSample::default()
        };
        let out = f.sample(&s).unwrap();
        let v = json(&out);
        assert_eq!(
            (v["k"].as_u64(), v["T_h_out_K"].as_f64()),
            (Some(7), Some(343.0))
        );
        assert_eq!(v["u_fan"], 0.75);
        let end = SensorSample {
            flags: flags::END_OF_STREAM,
            ..s
        };
        assert!(f.sample(&end).is_none());
    }
}
