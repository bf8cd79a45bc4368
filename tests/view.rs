//! The live view (`launcher start --view`): a Foxglove WebSocket client (subprotocol
//! `foxglove.sdk.v1`) gets every channel's advertisement and messages from a running
//! pipeline, and a client that never reads costs the pipeline nothing.

mod common;

use common::{free_port, spawn_group, unique_name, wait_exit, Env, Group};
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::net::TcpStream;
use std::time::{Duration, Instant};
use tungstenite::client::IntoClientRequest;
use tungstenite::{Message, WebSocket};

const TOPICS: [&str; 8] = [
    "/tms/samples",
    "/tms/observer/1",
    "/tms/observer/2",
    "/tms/observer/3",
    "/tms/observer/4",
    "/tms/alarms",
    "/tms/health",
    "/tms/alarm_states",
];

/// A client of the view at `port`, connected as soon as the view listens (within 20 s).
fn connect(port: u16) -> WebSocket<TcpStream> {
    let t0 = Instant::now();
    loop {
        if let Ok(stream) = TcpStream::connect(("127.0.0.1", port)) {
            let mut req = format!("ws://127.0.0.1:{port}/")
                .into_client_request()
                .unwrap();
            req.headers_mut()
                .insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().unwrap());
            match tungstenite::client(req, stream) {
                Ok((ws, resp)) => {
                    assert_eq!(
                        resp.headers()["sec-websocket-protocol"],
                        "foxglove.sdk.v1",
                        "the server speaks the Foxglove SDK protocol"
                    );
                    return ws;
                }
                Err(e) => panic!("WebSocket handshake with the view: {e}"),
            }
        }
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "the view did not listen on {port}"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Reads advertisements until every channel of [`TOPICS`] is known; returns them by id.
fn advertised(ws: &mut WebSocket<TcpStream>) -> BTreeMap<u64, Value> {
    let mut channels = BTreeMap::new();
    let t0 = Instant::now();
    while channels.len() < TOPICS.len() {
        assert!(t0.elapsed() < Duration::from_secs(10), "{channels:?}");
        if let Message::Text(t) = ws.read().expect("read") {
            let v: Value = serde_json::from_str(&t).unwrap();
            if v["op"] == "advertise" {
                for c in v["channels"].as_array().unwrap() {
                    channels.insert(c["id"].as_u64().unwrap(), c.clone());
                }
            }
        }
    }
    channels
}

/// Subscribes to every channel: subscription id = channel id.
fn subscribe_all(ws: &mut WebSocket<TcpStream>, channels: &BTreeMap<u64, Value>) {
    let subs: Vec<Value> = channels
        .keys()
        .map(|id| json!({ "id": id, "channelId": id }))
        .collect();
    let msg = json!({ "op": "subscribe", "subscriptions": subs }).to_string();
    ws.send(Message::text(msg)).unwrap();
}

/// A binary message-data frame: (subscription id, log time [ns], JSON payload).
fn message_data(b: &[u8]) -> Option<(u64, u64, Value)> {
    if b.len() < 13 || b[0] != 1 {
        return None;
    }
    let sub = u32::from_le_bytes(b[1..5].try_into().unwrap()) as u64;
    let t = u64::from_le_bytes(b[5..13].try_into().unwrap());
    Some((
        sub,
        t,
        serde_json::from_slice(&b[13..]).expect("JSON payload"),
    ))
}

#[test]
fn a_foxglove_client_gets_every_channel_and_each_observers_statistic_and_threshold() {
    let env = Env::new();
    let name = unique_name("view");
    let port = free_port();
    let addr = format!("127.0.0.1:{port}");
    // 8 s of the reference scenario in real time, a coolant leak from 4 s.
    let mut g = spawn_group(
        &env,
        &name,
        &[
            "start",
            "--name",
            &name,
            "--fault",
            "4",
            "--seed",
            "7",
            "--duration",
            "8",
            "--view",
            &addr,
        ],
    );
    let mut ws = connect(port);
    let channels = advertised(&mut ws);
    let topic_of: BTreeMap<u64, String> = channels
        .iter()
        .map(|(id, c)| (*id, c["topic"].as_str().unwrap().to_string()))
        .collect();
    let mut topics: Vec<&str> = topic_of.values().map(String::as_str).collect();
    topics.sort_unstable();
    let mut want = TOPICS.to_vec();
    want.sort_unstable();
    assert_eq!(topics, want);
    for c in channels.values() {
        // A schema Foxglove plots without setup: JSON messages, a JSON Schema each.
        assert_eq!(c["encoding"], "json", "{c}");
        assert_eq!(c["schemaEncoding"], "jsonschema", "{c}");
        let schema: Value = serde_json::from_str(c["schema"].as_str().unwrap()).unwrap();
        assert_eq!(schema["type"], "object", "{c}");
    }
    subscribe_all(&mut ws, &channels);
    ws.get_ref()
        .set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();

    let mut got: BTreeMap<String, Vec<(u64, Value)>> = BTreeMap::new();
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(30) {
        let all = TOPICS.iter().all(|t| got.contains_key(*t));
        let leak_seen = got
            .get("/tms/observer/4")
            .is_some_and(|m| m.iter().any(|(_, v)| v["ratio"].as_f64() > Some(1.0)));
        let raised = got
            .get("/tms/alarm_states")
            .is_some_and(|m| m.iter().any(|(_, v)| v["coolant_leak"] == "unacknowledged"));
        if all && leak_seen && raised {
            break;
        }
        match ws.read() {
            Ok(Message::Binary(b)) => {
                if let Some((sub, t, v)) = message_data(&b) {
                    got.entry(topic_of[&sub].clone()).or_default().push((t, v));
                }
            }
            Ok(_) => {}
            Err(tungstenite::Error::Io(e))
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) => {}
            Err(e) => panic!("view connection: {e}"),
        }
    }
    let counts: BTreeMap<&String, usize> = got.iter().map(|(t, m)| (t, m.len())).collect();
    for t in TOPICS {
        assert!(got.contains_key(t), "nothing on {t}: {counts:?}");
    }
    // Each observer's statistic against its threshold, decoded; the leak's over it.
    for j in 1..=4 {
        let msgs = &got[&format!("/tms/observer/{j}")];
        let armed: Vec<&Value> = msgs
            .iter()
            .map(|(_, v)| v)
            .filter(|v| v["armed"] == true)
            .collect();
        assert!(!armed.is_empty(), "observer {j} never armed: {counts:?}");
        for v in &armed {
            let (m, th) = (v["statistic"].as_f64(), v["threshold"].as_f64());
            assert!(m.is_some_and(|m| m >= 0.0), "{v}");
            assert!(th.is_some_and(|th| th > 0.0 && th.is_finite()), "{v}");
        }
        // The log time is the feed time.
        let (t, v) = &msgs[msgs.len() - 1];
        assert_eq!(*t, (v["t_s"].as_f64().unwrap() * 1e9).round() as u64);
    }
    let over = |j: usize| {
        got[&format!("/tms/observer/{j}")]
            .iter()
            .filter(|(_, v)| v["ratio"].as_f64() > Some(1.0))
            .count()
    };
    assert!(over(4) > 0, "the leak's observer over its threshold");
    assert!(
        got["/tms/alarms"]
            .iter()
            .any(|(_, v)| v["event"] == "raise" && v["fault"] == 4),
        "{:?}",
        got["/tms/alarms"]
    );
    assert!(got["/tms/alarm_states"]
        .iter()
        .any(|(_, v)| v["coolant_leak"] == "unacknowledged"));
    let st = wait_exit(&mut g, Duration::from_secs(40));
    assert!(st.success(), "launcher: {st}");
    drop(ws);
    drop(g);
    assert!(tms_bus_schema::pipeline_files(&name).is_empty());
}

/// At `--speed max` (1200 s of feed in a few seconds), a client that subscribes to every
/// channel and never reads holds back neither the pipeline (every sample decided, none
/// lost) nor the view: a second client, connected after it, is served to the end of the
/// run. What a view costs in throughput is CPU shared on the machine, not waiting (the
/// view reads the bus only through safe-overflow services), so no speed is asserted here.
#[test]
fn a_client_that_never_reads_holds_back_neither_the_pipeline_nor_the_other_clients() {
    let env = Env::new();
    let name = unique_name("viewmax");
    let port = free_port();
    let addr = format!("127.0.0.1:{port}");
    let feed_s = 1200.0;
    let mut g = spawn_group(
        &env,
        &name,
        &[
            "start",
            "--name",
            &name,
            "--speed",
            "max",
            "--duration",
            "1200",
            "--fault",
            "none",
            "--view",
            &addr,
        ],
    );
    let mut stalled = connect(port);
    let stalled_channels = advertised(&mut stalled);
    subscribe_all(&mut stalled, &stalled_channels);
    let mut live = connect(port);
    let channels = advertised(&mut live);
    subscribe_all(&mut live, &channels);
    live.get_ref()
        .set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    // (data messages, the latest log time of a sample [s]), read until nothing came for
    // 200 ms once the launcher `until_exit` has exited (at once if there is none).
    let read_all = |ws: &mut WebSocket<TcpStream>, mut until_exit: Option<&mut Group>| {
        let (mut data, mut last_t_s) = (0usize, 0.0f64);
        let mut exited = until_exit.is_none();
        let t0 = Instant::now();
        loop {
            if let (false, Some(g)) = (exited, until_exit.as_deref_mut()) {
                exited = g.0.try_wait().unwrap().is_some();
            }
            match ws.read() {
                Ok(Message::Binary(b)) => {
                    if let Some((sub, t_ns, _)) = message_data(&b) {
                        data += 1;
                        if channels[&sub]["topic"] == "/tms/samples" {
                            last_t_s = last_t_s.max(t_ns as f64 * 1e-9);
                        }
                    }
                }
                Ok(_) => {}
                Err(tungstenite::Error::Io(e))
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) =>
                {
                    if exited {
                        break;
                    }
                }
                // The view closed the connection as the pipeline stopped.
                Err(_) => break,
            }
            assert!(
                t0.elapsed() < Duration::from_secs(120),
                "the run never ended"
            );
        }
        (data, last_t_s)
    };
    let (live_data, live_last_t_s) = read_all(&mut live, Some(&mut g));
    let st = wait_exit(&mut g, Duration::from_secs(60));
    assert!(st.success(), "launcher: {st}");
    stalled
        .get_ref()
        .set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    let (stalled_data, _) = read_all(&mut stalled, None);
    eprintln!(
        "data messages: {live_data} to the reading client (its last sample at {live_last_t_s:.1} s \
         of {feed_s} s), {stalled_data} to the one that read only at the end"
    );
    let v: Value = serde_json::from_str(
        &std::fs::read_to_string(env.run_dir.path().join(&name).join("summary.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(
        (v["samples"].as_u64(), v["lost"].as_u64()),
        (Some(600_000), Some(0))
    );
    assert!(
        live_last_t_s > 0.5 * feed_s,
        "the reading client was served only to {live_last_t_s} s of {feed_s} s"
    );
    assert!(stalled_data > 0, "the stalled client was sent nothing");
    drop(g);
    assert!(tms_bus_schema::pipeline_files(&name).is_empty());
}

/// The leaves of a Foxglove layout's mosaic tree: the panels it shows.
fn panels(node: &Value, out: &mut Vec<String>) {
    match node {
        Value::String(id) => out.push(id.clone()),
        Value::Object(o) => {
            panels(&o["first"], out);
            panels(&o["second"], out);
        }
        other => panic!("not a mosaic node: {other}"),
    }
}

/// deploy/foxglove-layout.json opens what a user needs (each observer's statistic and
/// threshold, the alarm list and states, the raw channels), and every message path in it
/// names a field of its channel's schema, so no panel stays empty for a typo.
#[test]
fn the_deploy_layout_plots_fields_the_view_publishes() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../deploy/foxglove-layout.json"
    );
    let layout: Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let configs = layout["configById"].as_object().unwrap();
    let mut shown = Vec::new();
    panels(&layout["layout"], &mut shown);
    for p in &shown {
        assert!(configs.contains_key(p), "panel {p} has no config");
    }
    assert_eq!(shown.len(), configs.len(), "every config is shown once");
    let fields: BTreeMap<String, Value> = tms_records::channels::Channel::LIVE
        .iter()
        .map(|c| {
            let d = c.def();
            let schema: Value = serde_json::from_str(&d.schema).unwrap();
            (d.topic, schema["properties"].clone())
        })
        .collect();
    let mut plotted = Vec::new();
    for (id, c) in configs {
        let topic_paths = c["paths"]
            .as_array()
            .into_iter()
            .flatten()
            .map(|p| p["value"].as_str().unwrap().to_string());
        for p in topic_paths {
            let (topic, field) = p.rsplit_once('.').unwrap();
            assert!(
                fields[topic].get(field).is_some(),
                "{id}: {p}: no field {field} in {topic}"
            );
            plotted.push(p);
        }
        if let Some(t) = c["topicPath"].as_str() {
            assert!(fields.contains_key(t), "{id}: no topic {t}");
        }
    }
    for j in 1..=4 {
        for f in ["statistic", "threshold"] {
            let p = format!("/tms/observer/{j}.{f}");
            assert!(plotted.contains(&p), "{p} not plotted");
        }
    }
    assert!(plotted.contains(&"/tms/alarm_states.coolant_leak".to_string()));
    assert!(plotted.contains(&"/tms/samples.T_h_out_K".to_string()));
}
