//! A crossroads as a user meets it (`haul-road-junction`: the crossing
//! road has the right of way, and one of its machines is timed to arrive
//! with the ego): the expert gives way and scores 100, the route follower,
//! which does not look, runs into the junction ahead of that machine and
//! is charged for failing to yield. The log carries the junction in the
//! route and the crossing road's machines in the ground truth. At a
//! T-junction (`haul-road-t-junction`) the arm's machines turn onto the
//! road, in the log as a user replays it, and the expert still scores
//! 100, also on the T-junction exported as a map. Turning left across the
//! oncoming lane (`haul-road-left-turn`, an oncoming machine timed to meet
//! the ego), the expert waits for it and turns onto the crossing road; the
//! route follower turns in front of it.

use std::path::Path;
use std::time::Duration;

use mineloop_protocol::v1;
use mineloop_tests::{Run, infraction_kinds, score_log};

/// The route the simulator published (`sim/route`).
fn route_of(messages: &[mineloop_recorder::LoggedMessage]) -> v1::Route {
    messages
        .iter()
        .find(|m| m.topic == "/sim/route")
        .map(|m| mineloop_protocol::decode(&m.data).expect("route"))
        .expect("a route")
}

/// Every lane a machine drove on in the ground truth (`gt/agents`).
fn agent_lanes(
    messages: &[mineloop_recorder::LoggedMessage],
) -> std::collections::BTreeSet<String> {
    messages
        .iter()
        .filter(|m| m.topic == "/gt/agents")
        .flat_map(|m| {
            let a: v1::AgentStates = mineloop_protocol::decode(&m.data).expect("agents");
            a.agents.into_iter().map(|a| a.lane).collect::<Vec<_>>()
        })
        .collect()
}

fn events(log: &Path) -> Vec<v1::EpisodeEvent> {
    mineloop_recorder::read_messages(log)
        .expect("log")
        .iter()
        .filter(|m| m.topic == "/sim/events")
        .map(|m| mineloop_protocol::decode(&m.data).expect("event"))
        .collect()
}

#[test]
fn the_expert_gives_way_at_the_junction_and_the_route_follower_fails_to_yield() {
    let (_run, messages, j) = expert_yields("junction-expert", "haul-road-junction");
    // The route names the junction and who gives way there.
    assert!(j.give_way && j.id == "junction-1", "{j:?}");
    assert!(j.s_entry > 200.0 && j.s_exit - j.s_entry > 25.0, "{j:?}");
    // The crossing road's machines are in the ground truth, and the ego
    // stood at the line while one went through the box: its speed fell to
    // a stop short of the box, with a crossing machine then in the box.
    let crossing_seen = messages
        .iter()
        .filter(|m| m.topic == "/gt/agents")
        .any(|m| {
            let a: v1::AgentStates = mineloop_protocol::decode(&m.data).expect("agents");
            a.agents.iter().any(|a| a.lane.starts_with("crossing-"))
        });
    assert!(crossing_seen, "no crossing-road machine in gt/agents");
    let stopped_short = messages
        .iter()
        .filter(|m| m.topic == "/sim/navigation")
        .zip(messages.iter().filter(|m| m.topic == "/sim/ego"))
        .any(|(n, e)| {
            let n: v1::NavigationCommand = mineloop_protocol::decode(&n.data).expect("nav");
            let e: v1::EgoState = mineloop_protocol::decode(&e.data).expect("ego");
            e.speed < 0.3 && n.progress_m > j.s_entry - 40.0 && n.progress_m < j.s_entry
        });
    assert!(
        stopped_short,
        "the expert never stood at the junction's line"
    );

    // The route follower drives through at its cruise speed.
    let (run, e) = follower_fails_to_yield_once("junction-follower", "haul-road-junction");
    assert!(e.agent_id > 0, "{e:?}");
    assert!(
        e.subject == "haul-truck" || e.subject == "light-vehicle",
        "{e:?}"
    );
    assert!(e.detail.contains("junction-1"), "{e:?}");
    let s = score_log(&run.log);
    assert!(
        infraction_kinds(&s).contains(&"failed-to-yield".into()),
        "{s}"
    );
    assert!(s["driving_score"].as_f64().expect("ds") <= 70.0, "{s}");
}

#[test]
fn at_the_t_junction_the_arms_machines_turn_onto_the_road_and_the_expert_scores_100() {
    let run = Run::expert_completes("tee-expert", "haul-road-t-junction");
    let messages = mineloop_recorder::read_messages(&run.log).expect("log");
    let route = route_of(&messages);
    // The haul road has the right of way: the ego does not give way.
    assert_eq!(route.junctions.len(), 1, "{:?}", route.junctions);
    assert!(!route.junctions[0].give_way, "{:?}", route.junctions);
    a_machine_turned_onto_the_road(&messages);
    assert!(
        events(&run.log)
            .iter()
            .all(|e| e.kind() != v1::EventKind::FailedToYield)
    );
}

/// Asserts that a machine in the log went from a T-junction's arm
/// (`stem-in`) through a turn onto the road.
fn a_machine_turned_onto_the_road(messages: &[mineloop_recorder::LoggedMessage]) {
    // Per machine, the lanes it was on, in order.
    let mut lanes: std::collections::BTreeMap<u32, Vec<String>> = Default::default();
    for m in messages.iter().filter(|m| m.topic == "/gt/agents") {
        let a: v1::AgentStates = mineloop_protocol::decode(&m.data).expect("agents");
        for a in &a.agents {
            let seen = lanes.entry(a.id).or_default();
            if seen.last() != Some(&a.lane) {
                seen.push(a.lane.clone());
            }
        }
    }
    let turned_onto_the_road = lanes.values().any(|l| {
        let at = |id: &str| l.iter().position(|x| x == id);
        let turn = at("turn-stem-forward").or(at("turn-stem-reverse"));
        let road = at("forward").or(at("reverse"));
        matches!((at("stem-in"), turn, road), (Some(a), Some(b), Some(c)) if a < b && b < c)
    });
    assert!(
        turned_onto_the_road,
        "no machine went from stem-in through a turn onto the road: {lanes:?}"
    );
}

/// The T-junction as a user takes it to a map: `mineloop scene export`
/// writes its crossing road as a `crossing_centreline`, and the exported
/// scenario on that map has the same junction: the route names it, the
/// arm's machines turn onto the road, and the expert scores 100.
#[test]
fn the_t_junction_exported_as_a_map_is_driven_as_the_generated_one() {
    let dir = std::env::temp_dir().join(mineloop_tests::unique_session("tee-map"));
    let out = std::process::Command::new(mineloop_tests::bin("mineloop"))
        .args([
            "scene",
            "export",
            "--scenario",
            "haul-road-t-junction",
            "--out",
        ])
        .arg(&dir)
        .output()
        .expect("mineloop runs");
    mineloop_tests::stdout_of_success(&out);
    let geo = std::fs::read_to_string(dir.join("regions.geojson")).expect("regions");
    assert!(
        geo.contains("\"kind\":\"crossing_centreline\""),
        "no crossing road written"
    );
    let scenario = dir.join("scenario.toml").display().to_string();
    let run = Run::expert_completes("tee-map-expert", &scenario);
    let messages = mineloop_recorder::read_messages(&run.log).expect("log");
    let route = route_of(&messages);
    assert_eq!(route.junctions.len(), 1, "{:?}", route.junctions);
    assert!(!route.junctions[0].give_way, "{:?}", route.junctions);
    a_machine_turned_onto_the_road(&messages);
    assert!(
        events(&run.log)
            .iter()
            .all(|e| e.kind() != v1::EventKind::FailedToYield)
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// The built-in road network (`haul-road-network`: a T-junction whose road
/// has the right of way, then a crossroads whose crossing road has it,
/// with a machine timed to meet the ego there): the route names both
/// junctions in order, the expert gives way at the crossroads only and
/// completes the route without failing to yield, machines drive on the
/// arm and on the crossing road, and the route follower, which does not
/// look, fails to yield at the crossroads.
#[test]
fn through_the_road_network_the_expert_gives_way_where_its_road_does() {
    let (_run, failed) = follower_fails_to_yield_once("network-follower", "haul-road-network");
    assert!(failed.detail.contains("junction-2"), "{failed:?}");
    let (_run, messages, route) =
        expert_never_fails_to_yield("network-expert", "haul-road-network");
    let seen: Vec<(&str, bool)> = route
        .junctions
        .iter()
        .map(|j| (j.id.as_str(), j.give_way))
        .collect();
    assert_eq!(seen, [("junction-1", false), ("junction-2", true)]);
    let lanes = agent_lanes(&messages);
    assert!(
        lanes.iter().any(|l| l.starts_with("stem-"))
            && lanes.iter().any(|l| l.starts_with("junction-2/crossing-")),
        "{lanes:?}"
    );
}

/// In the road network, turning left at its second junction
/// (`[route] turn = "left"`, `junction = "junction-2"`): the route goes
/// straight through the T-junction's box and turns through the
/// crossroads' onto its crossing road; the route follower, which does not
/// look, fails to yield there (to the oncoming machine timed to meet it),
/// and the expert gives way and completes the route.
#[test]
fn in_the_road_network_the_expert_turns_left_at_the_second_junction() {
    let dir = std::env::temp_dir().join(mineloop_tests::unique_session("network-left"));
    std::fs::create_dir_all(&dir).expect("dir");
    let base = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../sim-server/scenarios/haul-road-network.toml"),
    )
    .expect("the built-in scenario's file");
    let path = dir.join("network-left.toml");
    std::fs::write(
        &path,
        base.replace("oncoming_per_km = 1.5", "oncoming_per_km = 3.0")
            + "\n[route]\nturn = \"left\"\njunction = \"junction-2\"\n",
    )
    .expect("scenario");
    let scenario = path.display().to_string();
    let (_run, failed) = follower_fails_to_yield_once("network-left-follower", &scenario);
    assert!(failed.detail.contains("junction-2"), "{failed:?}");
    let (_run, _messages, route) = expert_never_fails_to_yield("network-left-expert", &scenario);
    let seen: Vec<(&str, &str, bool)> = route
        .junctions
        .iter()
        .map(|j| (j.id.as_str(), j.lane.as_str(), j.turns))
        .collect();
    assert_eq!(
        seen,
        [
            ("junction-1", "forward", false),
            ("junction-2", "junction-2/turn-forward-crossing-a", true)
        ],
        "{seen:?}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// A map with two junctions on its road, as a user draws one: the exported
/// crossroads (at 250 m) and a second crossing road drawn across the road
/// at 90 m, both with the right of way. The route names both junctions,
/// in the order the ego reaches them; machines drive on both crossing
/// roads; the expert gives way at each and completes the route without
/// failing to yield.
#[test]
fn on_a_map_with_two_junctions_the_expert_gives_way_at_both() {
    use serde_json::{Value, json};
    let dir = std::env::temp_dir().join(mineloop_tests::unique_session("two-junctions"));
    let out = std::process::Command::new(mineloop_tests::bin("mineloop"))
        .args([
            "scene",
            "export",
            "--scenario",
            "haul-road-junction",
            "--out",
        ])
        .arg(&dir)
        .output()
        .expect("mineloop runs");
    mineloop_tests::stdout_of_success(&out);
    let geo_path = dir.join("regions.geojson");
    let mut v: Value =
        serde_json::from_str(&std::fs::read_to_string(&geo_path).expect("regions")).expect("json");
    let features = v["features"].as_array_mut().expect("features");
    let road: Vec<[f64; 3]> = features
        .iter()
        .find(|f| f["properties"]["kind"] == "road_centreline")
        .and_then(|f| f["geometry"]["coordinates"].as_array())
        .expect("road")
        .iter()
        .map(|p| [0, 1, 2].map(|i| p[i].as_f64().expect("number")))
        .collect();
    // The road's point 90 m along it, and its heading.
    let (mut left, mut at) = (90.0, None);
    for w in road.windows(2) {
        let l = (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]);
        if left <= l {
            let t = left / l;
            let h = (w[1][1] - w[0][1]).atan2(w[1][0] - w[0][0]);
            at = Some(([0, 1, 2].map(|i| w[0][i] + t * (w[1][i] - w[0][i])), h));
            break;
        }
        left -= l;
    }
    let (p, heading) = at.expect("the road is longer than 90 m");
    let across = heading + std::f64::consts::FRAC_PI_2;
    let end = |d: f64| json!([p[0] + d * across.cos(), p[1] + d * across.sin(), p[2]]);
    features.push(json!({
        "type": "Feature",
        "properties": {
            "kind": "crossing_centreline",
            "half_width_m": 10.0,
            "speed_limit_kmh": 30.0,
            "priority": "crossing",
        },
        "geometry": {"type": "LineString", "coordinates": [end(-150.0), end(150.0)]},
    }));
    std::fs::write(&geo_path, v.to_string()).expect("edit");
    let scenario = dir.join("scenario.toml").display().to_string();
    let (_run, messages, route) = expert_never_fails_to_yield("two-junctions-expert", &scenario);
    let ids: Vec<&str> = route.junctions.iter().map(|j| j.id.as_str()).collect();
    // The exported box keeps its region's name; the drawn one is numbered.
    assert_eq!(ids, ["junction-2", "junction-1"], "{:?}", route.junctions);
    assert!(
        route.junctions.iter().all(|j| j.give_way),
        "{:?}",
        route.junctions
    );
    assert!(route.junctions[0].s_exit < route.junctions[1].s_entry);
    // Machines on both crossing roads in the ground truth.
    let lanes = agent_lanes(&messages);
    assert!(
        lanes.iter().any(|l| l.starts_with("crossing-"))
            && lanes.iter().any(|l| l.starts_with("junction-1/crossing-")),
        "{lanes:?}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// The ego turns left at a crossroads whose road has the right of way, and
/// gives way to the oncoming machine going straight on: the route turns
/// through the box onto the crossing road, the expert stands short of the
/// box while that machine goes through and completes the route on the
/// crossing road with a score of 100, and the route follower, which does
/// not look, fails to yield to it.
#[test]
fn turning_left_the_expert_gives_way_to_oncoming_traffic_and_the_route_follower_does_not() {
    let (_run, messages, j) = expert_yields("left-turn-expert", "haul-road-left-turn");
    let route = route_of(&messages);
    assert!(j.turns && !j.give_way, "{j:?}");
    assert!(j.lane.starts_with("turn-forward-crossing-"), "{j:?}");
    assert!(j.conflicting_lanes.iter().any(|l| l == "reverse"), "{j:?}");
    // The route ends on the crossing road: its last point is far from the
    // line of its first stretch.
    let pos = |p: &v1::RoutePoint| p.position.expect("position");
    let (a, b, goal) = (
        pos(&route.points[0]),
        pos(&route.points[50]),
        pos(route.points.last().expect("points")),
    );
    let (ux, uy) = ((b.x - a.x) / 50.0, (b.y - a.y) / 50.0);
    let off_line = (-(goal.x - a.x) * uy + (goal.y - a.y) * ux).abs();
    assert!(off_line > 150.0, "the route does not turn: {off_line} m");
    // It stood short of the box while a machine of the oncoming lane went
    // through it, then drove on.
    // Per tick, by the messages' own stamps.
    fn by_tick<M: prost::Message + prost::Name + Default>(
        messages: &[mineloop_recorder::LoggedMessage],
        topic: &str,
        stamp: impl Fn(&M) -> Option<v1::Stamp>,
    ) -> std::collections::BTreeMap<u64, M> {
        messages
            .iter()
            .filter(|m| m.topic == topic)
            .map(|m| {
                let msg: M = mineloop_protocol::decode(&m.data).expect("decodes");
                (stamp(&msg).expect("stamped").tick, msg)
            })
            .collect()
    }
    let nav = by_tick(&messages, "/sim/navigation", |n: &v1::NavigationCommand| {
        n.stamp
    });
    let ego = by_tick(&messages, "/sim/ego", |e: &v1::EgoState| e.stamp);
    let agents = by_tick(&messages, "/gt/agents", |g: &v1::AgentStates| g.stamp);
    assert!(nav.len() > 100, "{} navigation messages", nav.len());
    let waited = nav.iter().any(|(tick, n)| {
        let (Some(e), Some(g)) = (ego.get(tick), agents.get(tick)) else {
            return false;
        };
        let standing = e.speed < 0.3 && n.progress_m > j.s_entry - 40.0 && n.progress_m < j.s_entry;
        let oncoming_in_box = g.agents.iter().any(|a| {
            let p = a.pose.as_ref().and_then(|p| p.position).unwrap_or_default();
            a.lane == "reverse" && in_ring(&j.corners, p.x, p.y)
        });
        standing && oncoming_in_box
    });
    assert!(
        waited,
        "the expert never stood at its line while an oncoming machine crossed"
    );

    let (run, failed) = follower_fails_to_yield_once("left-turn-follower", "haul-road-left-turn");
    // The machine it turned in front of is the oncoming lane's first.
    let agents_at_start: v1::AgentStates = mineloop_recorder::read_messages(&run.log)
        .expect("log")
        .iter()
        .find(|m| m.topic == "/gt/agents")
        .map(|m| mineloop_protocol::decode(&m.data).expect("agents"))
        .expect("agents");
    let lane_of = |id: u32| {
        agents_at_start
            .agents
            .iter()
            .find(|a| a.id == id)
            .map(|a| a.lane.clone())
    };
    assert_eq!(
        lane_of(failed.agent_id).as_deref(),
        Some("reverse"),
        "{failed:?}"
    );
}

/// Runs the expert on `scenario`, which must complete it with a score of
/// 100 and never fail to yield; returns the run, its log's messages and the
/// one junction on its route.
fn expert_yields(
    name: &str,
    scenario: &str,
) -> (
    Run,
    Vec<mineloop_recorder::LoggedMessage>,
    v1::RouteJunction,
) {
    let (run, messages, mut route) = expert_never_fails_to_yield(name, scenario);
    assert_eq!(route.junctions.len(), 1, "{:?}", route.junctions);
    let j = route.junctions.remove(0);
    (run, messages, j)
}

/// Runs the expert on `scenario` to a score of 100 without failing to
/// yield; returns the run, its log's messages and the route.
fn expert_never_fails_to_yield(
    name: &str,
    scenario: &str,
) -> (Run, Vec<mineloop_recorder::LoggedMessage>, v1::Route) {
    let run = Run::expert_completes(name, scenario);
    assert!(
        events(&run.log)
            .iter()
            .all(|e| e.kind() != v1::EventKind::FailedToYield)
    );
    let messages = mineloop_recorder::read_messages(&run.log).expect("log");
    let route = route_of(&messages);
    (run, messages, route)
}

/// Runs the route follower (which does not look) on `scenario` and returns
/// the run and its one failed-to-yield event.
fn follower_fails_to_yield_once(name: &str, scenario: &str) -> (Run, v1::EpisodeEvent) {
    let mut run = Run::start(name, &["--scenario", scenario, "--no-lidar"]);
    run.finish(Duration::from_secs(300));
    let mut failed: Vec<v1::EpisodeEvent> = events(&run.log)
        .into_iter()
        .filter(|e| e.kind() == v1::EventKind::FailedToYield)
        .collect();
    assert_eq!(failed.len(), 1, "{failed:?}");
    (run, failed.remove(0))
}

/// Whether `(x, y)` lies inside the convex polygon `ring`.
fn in_ring(ring: &[mineloop_protocol::foxglove::Point3], x: f64, y: f64) -> bool {
    let n = ring.len();
    let side = |i: usize| {
        let (a, b) = (&ring[i], &ring[(i + 1) % n]);
        (b.x - a.x) * (y - a.y) - (b.y - a.y) * (x - a.x)
    };
    n >= 3 && ((0..n).all(|i| side(i) >= 0.0) || (0..n).all(|i| side(i) <= 0.0))
}
