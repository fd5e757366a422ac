//! The live Foxglove view: `mineloop run --view PORT` serves the session over
//! the Foxglove WebSocket protocol. A real WebSocket client speaks that
//! protocol to it the way the Foxglove app does (subprotocol
//! `foxglove.sdk.v1`, `advertise` / `subscribe` / binary message data).
//! The layout file shipped for logs is checked against a real log's topics.

use std::collections::{BTreeSet, HashMap};
use std::net::TcpStream;
use std::time::{Duration, Instant};

use base64::Engine;
use mineloop_protocol::decode;
use mineloop_protocol::v1::{EgoState, ScenarioDescription};
use mineloop_tests::{Run, free_port};
use prost::Message;
use tungstenite::client::IntoClientRequest;
use tungstenite::{Message as WsMessage, WebSocket};

/// Connects like the Foxglove app, retrying while the viewer starts.
fn connect(port: u16, limit: Duration) -> WebSocket<TcpStream> {
    let start = Instant::now();
    loop {
        let mut req = format!("ws://127.0.0.1:{port}")
            .into_client_request()
            .expect("request");
        req.headers_mut().insert(
            "Sec-WebSocket-Protocol",
            "foxglove.sdk.v1".parse().expect("header"),
        );
        match TcpStream::connect(("127.0.0.1", port)) {
            Ok(stream) => {
                stream
                    .set_read_timeout(Some(Duration::from_millis(500)))
                    .expect("timeout");
                match tungstenite::client(req, stream) {
                    Ok((ws, resp)) => {
                        let proto = resp
                            .headers()
                            .get("Sec-WebSocket-Protocol")
                            .and_then(|v| v.to_str().ok());
                        assert_eq!(proto, Some("foxglove.sdk.v1"), "negotiated subprotocol");
                        return ws;
                    }
                    Err(e) if start.elapsed() < limit => {
                        eprintln!("handshake: {e}");
                    }
                    Err(e) => panic!("websocket handshake failed: {e}"),
                }
            }
            Err(e) if start.elapsed() > limit => panic!("viewer port {port} never opened: {e}"),
            Err(_) => {}
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

struct Channel {
    topic: String,
    schema_name: String,
    schema: Vec<u8>,
}

#[test]
fn run_with_view_serves_the_session_to_a_foxglove_client() {
    let port = free_port();
    let port_s = port.to_string();
    // Real time, so the episode lasts long enough to watch.
    let mut run = Run::start(
        "view",
        &[
            "--view",
            &port_s,
            "--mode",
            "realtime",
            "--time-limit",
            "6",
            "--lidar-columns",
            "32",
        ],
    );
    let mut ws = connect(port, Duration::from_secs(60));

    let mut channels: HashMap<u64, Channel> = HashMap::new();
    let mut subscription_topic: HashMap<u32, String> = HashMap::new();
    let mut received: HashMap<String, Vec<(u64, Vec<u8>)>> = HashMap::new();
    let mut time_messages = 0usize;
    let mut server_name = None;
    let start = Instant::now();
    let mut next_sub = 1u32;
    while start.elapsed() < Duration::from_secs(60) {
        let msg = match ws.read() {
            Ok(m) => m,
            Err(tungstenite::Error::Io(e))
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                continue;
            }
            // The viewer stops after the episode's end.
            Err(_) => break,
        };
        match msg {
            WsMessage::Text(t) => {
                let v: serde_json::Value = serde_json::from_str(&t).expect("json");
                match v["op"].as_str() {
                    Some("serverInfo") => {
                        server_name = v["name"].as_str().map(String::from);
                    }
                    Some("advertise") => {
                        let mut subs = Vec::new();
                        for c in v["channels"].as_array().expect("channels") {
                            let id = c["id"].as_u64().expect("id");
                            let topic = c["topic"].as_str().expect("topic").to_string();
                            assert_eq!(c["encoding"], "protobuf", "{topic}");
                            assert_eq!(c["schemaEncoding"], "protobuf", "{topic}");
                            let schema = base64::engine::general_purpose::STANDARD
                                .decode(c["schema"].as_str().expect("schema"))
                                .expect("base64 schema");
                            channels.insert(
                                id,
                                Channel {
                                    topic: topic.clone(),
                                    schema_name: c["schemaName"].as_str().expect("name").into(),
                                    schema,
                                },
                            );
                            subscription_topic.insert(next_sub, topic);
                            subs.push(serde_json::json!({"id": next_sub, "channelId": id}));
                            next_sub += 1;
                        }
                        let req = serde_json::json!({"op": "subscribe", "subscriptions": subs});
                        ws.send(WsMessage::Text(req.to_string().into()))
                            .expect("subscribe");
                    }
                    // foxglove 0.30.3 sends a channel's advertisement before
                    // it registers the channel for subscriptions, so a fast
                    // client can be told the id is unknown (seen under load).
                    // Ask again, as a client that checks its status
                    // messages would.
                    Some("status") => {
                        let unknown = v["message"]
                            .as_str()
                            .and_then(|m| m.strip_prefix("Unknown channel ID: "))
                            .and_then(|n| n.trim().parse::<u64>().ok());
                        if let Some((id, c)) =
                            unknown.and_then(|id| channels.get(&id).map(|c| (id, c)))
                        {
                            std::thread::sleep(Duration::from_millis(20));
                            subscription_topic.insert(next_sub, c.topic.clone());
                            let req = serde_json::json!({"op": "subscribe", "subscriptions": [{"id": next_sub, "channelId": id}]});
                            ws.send(WsMessage::Text(req.to_string().into()))
                                .expect("subscribe again");
                            next_sub += 1;
                        }
                    }
                    _ => {}
                }
            }
            WsMessage::Binary(b) => match b.first() {
                Some(1) => {
                    let sub = u32::from_le_bytes(b[1..5].try_into().expect("sub id"));
                    let time = u64::from_le_bytes(b[5..13].try_into().expect("time"));
                    let topic = subscription_topic.get(&sub).expect("known subscription");
                    received
                        .entry(topic.clone())
                        .or_default()
                        .push((time, b[13..].to_vec()));
                }
                Some(2) => time_messages += 1,
                _ => {}
            },
            WsMessage::Close(_) => break,
            _ => {}
        }
    }
    let report = run.finish(Duration::from_secs(120));
    assert!(report.contains("termination       timeout"), "{report}");

    assert_eq!(
        server_name.as_deref(),
        Some(format!("mineloop {}", run.session).as_str())
    );
    let topics: BTreeSet<&str> = channels.values().map(|c| c.topic.as_str()).collect();
    for t in [
        "/sim/ego",
        "/sim/clock",
        "/sim/tf",
        "/sim/scenario",
        "/gt/scene",
        "/sensor/lidar/lidar_top",
    ] {
        assert!(topics.contains(t), "{t} advertised: {topics:?}");
    }
    // Each schema is a FileDescriptorSet that defines the advertised message.
    for c in channels.values() {
        let fds = prost_types::FileDescriptorSet::decode(c.schema.as_slice()).expect("fds");
        let defined = fds.file.iter().any(|f| {
            f.message_type
                .iter()
                .any(|m| format!("{}.{}", f.package(), m.name()) == c.schema_name)
        });
        assert!(defined, "{}: schema defines {}", c.topic, c.schema_name);
    }
    // Sent once at the start, possibly before this client subscribed: the
    // viewer hands a new subscriber the latest message.
    let scenario = received.get("/sim/scenario").expect("scenario delivered");
    let scenario = decode::<ScenarioDescription>(&scenario[0].1).expect("scenario decodes");
    assert_eq!(scenario.name, "haul-road-short");
    // Ego states arrive in order, stamped with their simulation time.
    let egos = received.get("/sim/ego").expect("ego delivered");
    assert!(egos.len() >= 10, "{} ego states", egos.len());
    let mut last_tick = None;
    for (time, bytes) in egos {
        let ego = decode::<EgoState>(bytes).expect("ego decodes");
        let stamp = ego.stamp.expect("stamp");
        let ts = stamp.sim_time.expect("sim time");
        let ns = ts.seconds as u64 * 1_000_000_000 + ts.nanos as u64;
        assert_eq!(*time, ns, "message time is the simulation time");
        // The first one may be the latest-value replay of an earlier tick.
        if let Some(t) = last_tick {
            assert!(stamp.tick > t, "ticks increase: {t} then {}", stamp.tick);
        }
        last_tick = Some(stamp.tick);
    }
    assert!(
        time_messages > 0,
        "the server publishes its (simulation) time"
    );
    assert!(
        received.contains_key("/sensor/lidar/lidar_top"),
        "point clouds delivered"
    );
}

/// Topics named in a layout file: 3D panel topics, plot paths and raw
/// message topics.
fn layout_topics(layout: &serde_json::Value) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    for (id, cfg) in layout["configById"].as_object().expect("configById") {
        if let Some(t) = cfg["topics"].as_object() {
            out.extend(t.keys().cloned());
        }
        for p in cfg["paths"].as_array().into_iter().flatten() {
            let v = p["value"].as_str().expect("plot path");
            let topic = v.split('.').next().expect("topic part");
            out.insert(topic.to_string());
        }
        if let Some(t) = cfg["topicPath"].as_str() {
            out.insert(t.to_string());
        }
        for key in ["imageTopic", "calibrationTopic"] {
            if let Some(t) = cfg["imageMode"][key].as_str() {
                out.insert(t.to_string());
            }
        }
        assert!(id.contains('!'), "panel id {id} is TYPE!ID");
    }
    out
}

/// Panel ids in the layout tree.
fn tree_panels(node: &serde_json::Value, out: &mut Vec<String>) {
    match node {
        serde_json::Value::String(s) => out.push(s.clone()),
        serde_json::Value::Object(o) => {
            assert!(
                matches!(o["direction"].as_str(), Some("row" | "column")),
                "split direction: {node}"
            );
            tree_panels(&o["first"], out);
            tree_panels(&o["second"], out);
        }
        other => panic!("unexpected layout node {other}"),
    }
}

#[test]
fn foxglove_layout_names_only_logged_topics() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../launch/foxglove/mineloop.json"
    );
    let layout: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(path).expect("layout file"))
            .expect("layout is JSON");
    let mut panels = Vec::new();
    tree_panels(&layout["layout"], &mut panels);
    let configured: BTreeSet<&String> = layout["configById"]
        .as_object()
        .expect("configById")
        .keys()
        .collect();
    assert_eq!(
        panels.iter().collect::<BTreeSet<_>>(),
        configured,
        "every panel in the tree is configured and every configured panel is shown"
    );

    let mut run = Run::start("layout", &["--time-limit", "3", "--lidar-columns", "32"]);
    run.finish(Duration::from_secs(120));
    let info = mineloop_recorder::info(&run.log).expect("log");
    let mut logged: BTreeSet<String> = info.channels.iter().map(|c| c.topic.clone()).collect();
    // The full suite's topics (four LiDARs, six cameras), from a short
    // light run of its scenario.
    let mut suite = Run::start(
        "layout4",
        &[
            "--scenario",
            "haul-road-full-suite",
            "--time-limit",
            "0.5",
            "--lidar-columns",
            "8",
        ],
    );
    suite.finish(Duration::from_secs(120));
    let suite_info = mineloop_recorder::info(&suite.log).expect("log");
    assert_eq!(
        suite_info
            .channels
            .iter()
            .filter(|c| c.topic.starts_with("/sensor/lidar/"))
            .count(),
        4
    );
    assert_eq!(
        suite_info
            .channels
            .iter()
            .filter(|c| c.topic.ends_with("/compressed"))
            .count(),
        6
    );
    logged.extend(suite_info.channels.iter().map(|c| c.topic.clone()));
    // The cameras' frames are JPEGs of the configured size, on the bundle's
    // keyframes, with a pinhole calibration.
    let msgs = mineloop_recorder::read_messages(&suite.log).expect("suite log");
    let image = msgs
        .iter()
        .find(|m| m.topic == "/sensor/camera/cam_front/compressed")
        .expect("front image");
    let img = decode::<mineloop_protocol::foxglove::CompressedImage>(&image.data).expect("image");
    assert_eq!(img.format, "jpeg");
    assert_eq!(&img.data[..2], &[0xFF, 0xD8], "JPEG start of image");
    let sof = img
        .data
        .windows(2)
        .position(|w| w == [0xFF, 0xC0])
        .expect("baseline frame header");
    let dims = |o: usize| u16::from_be_bytes([img.data[sof + o], img.data[sof + o + 1]]);
    assert_eq!((dims(7), dims(5)), (1920, 1080), "width x height");
    let calib = msgs
        .iter()
        .find(|m| m.topic == "/sensor/camera/cam_front/calibration")
        .map(|m| decode::<mineloop_protocol::foxglove::CameraCalibration>(&m.data).expect("calib"))
        .expect("calibration");
    assert_eq!((calib.width, calib.height, calib.k.len()), (1920, 1080, 9));
    assert!((calib.k[2] - 959.5).abs() < 1e-9 && (calib.k[5] - 539.5).abs() < 1e-9);
    let bundle = msgs
        .iter()
        .find(|m| m.topic == "/sim/bundle")
        .map(|m| decode::<mineloop_protocol::v1::FrameBundle>(&m.data).expect("bundle"))
        .expect("bundle");
    let kinds: Vec<&str> = bundle.captures.iter().map(|c| c.kind.as_str()).collect();
    assert_eq!(
        kinds.iter().filter(|k| **k == "camera").count(),
        6,
        "{kinds:?}"
    );
    assert_eq!(
        kinds.iter().filter(|k| **k == "lidar").count(),
        4,
        "{kinds:?}"
    );
    assert!(bundle.keyframe);
    for t in layout_topics(&layout) {
        assert!(
            logged.contains(&t),
            "layout topic {t} is in the log: {logged:?}"
        );
    }
    // Plot paths name real fields of the logged messages' schemas.
    for (_, cfg) in layout["configById"].as_object().expect("configById") {
        for p in cfg["paths"].as_array().into_iter().flatten() {
            let v = p["value"].as_str().expect("plot path");
            let (topic, field) = v.split_once('.').expect("TOPIC.FIELD");
            let schema = info
                .channel(topic)
                .and_then(|c| c.schema.clone())
                .expect("schema");
            let fds = mineloop_protocol::schema::descriptor_set_for(&schema).expect("descriptor");
            let fds = prost_types::FileDescriptorSet::decode(fds.as_slice()).expect("fds");
            let has_field = fds.file.iter().any(|f| {
                f.message_type.iter().any(|m| {
                    format!("{}.{}", f.package(), m.name()) == schema
                        && m.field.iter().any(|fd| fd.name() == field)
                })
            });
            assert!(has_field, "{schema} has field {field} (plot path {v})");
        }
    }
}
