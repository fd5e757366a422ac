//! Round trips through the same MCAP writer the recorder uses.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use mineloop_protocol::v1::{Clock, EgoState, EpisodeState, EpisodeStatus};
use mineloop_protocol::{Attachment, Keys, Topic, encode};
use prost::Message;
use prost_types::FileDescriptorSet;

use crate::info::{InfoError, info};
use crate::read::{last_status, read_messages};
use crate::sink::{McapSink, RAW_ENCODING};

fn temp_path(name: &str) -> PathBuf {
    static N: AtomicU64 = AtomicU64::new(0);
    let n = N.fetch_add(1, Ordering::SeqCst);
    std::env::temp_dir()
        .join(format!("mineloop-recorder-unit-{}-{n}", std::process::id()))
        .join(name)
}

fn att(tick: u64, sim_time_ns: u64) -> [u8; 16] {
    Attachment { tick, sim_time_ns }.to_bytes()
}

/// Writes a small session: clock and ego for 3 ticks, two lidars (same
/// schema), an unknown key, an ego without attachment, a final status.
fn write_sample_log(path: &Path) -> Keys {
    let keys = Keys::new("unit-1").expect("valid");
    let mut sink = McapSink::create(path, keys.clone()).expect("create");
    for tick in 1..=3u64 {
        let t = tick * 50_000_000;
        let clock = encode(&Clock {
            dt: 0.05,
            episode_id: format!("ep-{tick}"),
            ..Default::default()
        });
        sink.write(&keys.key(&Topic::Clock), &clock, Some(&att(tick, t)))
            .expect("clock");
        let ego = encode(&EgoState {
            speed: tick as f64,
            ..Default::default()
        });
        sink.write(&keys.key(&Topic::Ego), &ego, Some(&att(tick, t)))
            .expect("ego");
    }
    for id in ["top", "rear"] {
        sink.write(
            &keys.key(&Topic::Lidar(id.into())),
            b"\x0a\x00",
            Some(&att(3, 150_000_000)),
        )
        .expect("lidar");
    }
    // Unknown key, no attachment: raw channel, last sim time.
    sink.write(
        &format!("{}/custom/thing", keys.prefix()),
        b"not protobuf",
        None,
    )
    .expect("raw");
    // Wrong-length attachment counts as none.
    let ego = encode(&EgoState {
        speed: 9.0,
        ..Default::default()
    });
    sink.write(&keys.key(&Topic::Ego), &ego, Some(&[1, 2, 3]))
        .expect("ego");
    let status = encode(&EpisodeStatus {
        state: EpisodeState::Finished as i32,
        ticks: 3,
        ..Default::default()
    });
    sink.write(
        &keys.key(&Topic::Status),
        &status,
        Some(&att(3, 150_000_000)),
    )
    .expect("status");
    assert_eq!(sink.messages(), 11);
    assert_eq!(sink.channels(), 6);
    assert_eq!(sink.last_sim_time_ns(), 150_000_000);
    sink.finish().expect("finish");
    keys
}

#[test]
fn info_reports_channels_schemas_counts_and_times() {
    let path = temp_path("nested/dir/log.mcap");
    write_sample_log(&path);
    let log = info(&path).expect("info");
    assert!(log.from_summary);
    assert_eq!(log.incomplete, None);
    assert_eq!(log.messages, 11);
    assert_eq!(log.start_time, 50_000_000);
    assert_eq!(log.end_time, 150_000_000);
    assert_eq!(log.channels.len(), 6);
    // Two lidars share one PointCloud schema: 4 distinct message types.
    assert_eq!(log.schemas, 4);

    let ego = log.channel("/sim/ego").expect("ego channel");
    assert_eq!(ego.messages, 4);
    assert_eq!(ego.schema.as_deref(), Some("mineloop.v1.EgoState"));
    assert_eq!(ego.message_encoding, "protobuf");
    assert_eq!(ego.key.as_deref(), Some("mineloop/unit-1/sim/ego"));
    assert_eq!(ego.first_log_time, Some(50_000_000));
    assert_eq!(ego.last_log_time, Some(150_000_000));

    let clock = log.channel("/sim/clock").expect("clock channel");
    assert_eq!(clock.messages, 3);
    assert_eq!(clock.schema.as_deref(), Some("mineloop.v1.Clock"));

    let raw = log.channel("/custom/thing").expect("raw channel");
    assert_eq!(raw.schema, None);
    assert_eq!(raw.message_encoding, RAW_ENCODING);
    assert_eq!(raw.messages, 1);

    for id in ["top", "rear"] {
        let c = log
            .channel(&format!("/sensor/lidar/{id}"))
            .expect("lidar channel");
        assert_eq!(c.schema.as_deref(), Some("foxglove.PointCloud"));
    }

    let meta = log.metadata.as_ref().expect("mineloop metadata");
    assert_eq!(meta.get("session").map(String::as_str), Some("unit-1"));
    assert_eq!(
        meta.get("recorder_version").map(String::as_str),
        Some(env!("CARGO_PKG_VERSION"))
    );

    let text = log.to_string();
    for needle in ["/sim/ego", "mineloop.v1.EgoState", "unit-1", "0.100 s"] {
        assert!(text.contains(needle), "{needle:?} missing from:\n{text}");
    }
}

#[test]
fn schemas_are_descriptor_sets_holding_the_message() {
    let path = temp_path("schemas.mcap");
    write_sample_log(&path);
    let bytes = std::fs::read(&path).expect("read");
    let summary = mcap::Summary::read(&bytes)
        .expect("summary parses")
        .expect("summary present");
    let names: BTreeSet<&str> = summary.schemas.values().map(|s| s.name.as_str()).collect();
    assert_eq!(
        names,
        BTreeSet::from([
            "mineloop.v1.Clock",
            "mineloop.v1.EgoState",
            "mineloop.v1.EpisodeStatus",
            "foxglove.PointCloud",
        ])
    );
    assert_eq!(summary.schemas.len(), 4);
    for schema in summary.schemas.values() {
        assert_eq!(schema.encoding, "protobuf");
        let set = FileDescriptorSet::decode(schema.data.as_ref()).expect("descriptor set");
        let (pkg, msg) = schema.name.rsplit_once('.').expect("qualified name");
        assert!(
            set.file
                .iter()
                .any(|f| f.package() == pkg && f.message_type.iter().any(|m| m.name() == msg)),
            "{} not defined in its schema",
            schema.name
        );
    }
    for channel in summary.channels.values() {
        if channel.topic == "/custom/thing" {
            assert!(channel.schema.is_none());
        } else {
            assert_eq!(channel.message_encoding, "protobuf");
            assert!(channel.schema.is_some(), "{}", channel.topic);
        }
    }
}

#[test]
fn read_messages_returns_file_order_times_sequences_and_payloads() {
    let path = temp_path("read.mcap");
    write_sample_log(&path);
    let msgs = read_messages(&path).expect("read");
    assert_eq!(msgs.len(), 11);
    let topics: Vec<&str> = msgs.iter().map(|m| m.topic.as_str()).collect();
    assert_eq!(
        &topics[..6],
        &[
            "/sim/clock",
            "/sim/ego",
            "/sim/clock",
            "/sim/ego",
            "/sim/clock",
            "/sim/ego"
        ]
    );
    let egos: Vec<_> = msgs.iter().filter(|m| m.topic == "/sim/ego").collect();
    assert_eq!(
        egos.iter().map(|m| m.sequence).collect::<Vec<_>>(),
        vec![0, 1, 2, 3]
    );
    assert_eq!(
        egos.iter().map(|m| m.log_time).collect::<Vec<_>>(),
        vec![50_000_000, 100_000_000, 150_000_000, 150_000_000],
        "the ego with a bad attachment takes the last sim time"
    );
    let speeds: Vec<f64> = egos
        .iter()
        .map(|m| EgoState::decode(m.data.as_slice()).expect("ego").speed)
        .collect();
    assert_eq!(speeds, vec![1.0, 2.0, 3.0, 9.0]);
    assert!(
        egos.iter()
            .all(|m| m.schema.as_deref() == Some("mineloop.v1.EgoState"))
    );

    let raw = msgs
        .iter()
        .find(|m| m.topic == "/custom/thing")
        .expect("raw message");
    assert_eq!(raw.data, b"not protobuf");
    assert_eq!(raw.schema, None);
    assert_eq!(raw.log_time, 150_000_000, "no attachment: last sim time");
    assert_eq!(raw.sequence, 0);

    let status = last_status(&path).expect("read").expect("has a status");
    assert_eq!(status.state(), EpisodeState::Finished);
    assert_eq!(status.ticks, 3);
}

#[test]
fn missing_attachment_before_any_time_is_zero_and_time_never_goes_back() {
    let path = temp_path("times.mcap");
    let keys = Keys::new("t").expect("valid");
    let mut sink = McapSink::create(&path, keys.clone()).expect("create");
    let ego = keys.key(&Topic::Ego);
    sink.write(&ego, b"", None).expect("write");
    sink.write(&ego, b"", Some(&att(2, 200))).expect("write");
    // An older stamp is kept as is, but does not rewind the clock.
    sink.write(&ego, b"", Some(&att(1, 100))).expect("write");
    sink.write(&ego, b"", None).expect("write");
    sink.finish().expect("finish");
    let times: Vec<u64> = read_messages(&path)
        .expect("read")
        .iter()
        .map(|m| m.log_time)
        .collect();
    assert_eq!(times, vec![0, 200, 100, 200]);
    assert_eq!(last_status(&path).expect("read"), None);
}

#[test]
fn empty_recording_is_a_valid_file() {
    let path = temp_path("empty.mcap");
    let sink = McapSink::create(&path, Keys::new("e").expect("valid")).expect("create");
    sink.finish().expect("finish");
    let log = info(&path).expect("info");
    assert_eq!(log.messages, 0);
    assert!(log.channels.is_empty());
    assert_eq!(log.duration_s(), 0.0);
    assert!(log.metadata.is_some());
    assert!(read_messages(&path).expect("read").is_empty());
}

#[test]
fn file_without_summary_is_scanned() {
    let path = temp_path("nosummary.mcap");
    write_sample_log(&path);
    let mut bytes = std::fs::read(&path).expect("read");
    // Cut into the summary section: footer and end magic are gone.
    bytes.truncate(bytes.len() - 40);
    let cut = temp_path("cut.mcap");
    std::fs::create_dir_all(cut.parent().expect("parent")).expect("dir");
    std::fs::write(&cut, &bytes).expect("write");
    let log = info(&cut).expect("info of a cut file");
    assert!(!log.from_summary);
    assert_eq!(log.incomplete, None, "the data section is whole");
    assert_eq!(log.messages, 11);
    assert_eq!(log.channel("/sim/ego").map(|c| c.messages), Some(4));
    assert_eq!(
        log.channel("/sim/ego")
            .and_then(|c| c.schema.clone())
            .as_deref(),
        Some("mineloop.v1.EgoState")
    );
    assert_eq!((log.start_time, log.end_time), (50_000_000, 150_000_000));
    assert!(log.metadata.is_some());
}

#[test]
fn file_cut_in_its_data_is_reported_incomplete() {
    let path = temp_path("torn.mcap");
    write_multichunk_log(&path, 40);
    let bytes = std::fs::read(&path).expect("read");
    let torn = temp_path("torn-cut.mcap");
    std::fs::create_dir_all(torn.parent().expect("parent")).expect("dir");
    std::fs::write(&torn, &bytes[..bytes.len() * 3 / 4]).expect("write");
    let log = info(&torn).expect("partial info");
    assert!(log.incomplete.is_some());
    assert!(log.messages > 0 && log.messages < 40, "{}", log.messages);
    assert!(log.to_string().contains("incomplete"));
    // The strict reader refuses it, naming the file.
    let err = read_messages(&torn).expect_err("torn");
    assert!(
        err.to_string().contains(&torn.display().to_string()),
        "{err}"
    );
}

#[test]
fn non_mcap_and_missing_files_are_errors_naming_the_file() {
    let garbage = temp_path("garbage.mcap");
    std::fs::create_dir_all(garbage.parent().expect("parent")).expect("dir");
    std::fs::write(&garbage, b"this is not an mcap file at all, not even close").expect("write");
    let err = info(&garbage).expect_err("garbage");
    assert!(matches!(err, InfoError::NotMcap { .. }), "{err:?}");
    assert!(err.to_string().contains(&garbage.display().to_string()));
    assert!(matches!(
        read_messages(&garbage),
        Err(InfoError::NotMcap { .. })
    ));

    // Right magic, garbage after it.
    let mut bad = mcap::MAGIC.to_vec();
    bad.extend_from_slice(&[0xffu8; 64]);
    std::fs::write(&garbage, &bad).expect("write");
    let err = info(&garbage).expect_err("malformed");
    assert!(matches!(err, InfoError::Malformed { .. }), "{err:?}");

    let missing = temp_path("does-not-exist.mcap");
    let err = info(&missing).expect_err("missing");
    assert!(matches!(err, InfoError::Read { .. }), "{err:?}");
    assert!(err.to_string().contains(&missing.display().to_string()));
}

#[test]
fn status_that_does_not_decode_is_an_error_from_last_status() {
    let path = temp_path("badstatus.mcap");
    let keys = Keys::new("bs").expect("valid");
    let mut sink = McapSink::create(&path, keys.clone()).expect("create");
    sink.write(&keys.key(&Topic::Status), &[0xff, 0xff, 0xff], None)
        .expect("recorded raw anyway");
    sink.finish().expect("finish");
    assert_eq!(
        read_messages(&path).expect("read")[0].data,
        [0xff, 0xff, 0xff]
    );
    let err = last_status(&path).expect_err("undecodable");
    assert!(
        err.to_string().contains("mineloop.v1.EpisodeStatus"),
        "{err}"
    );
}

#[test]
fn damaged_files_are_errors_or_partial_info_never_panics() {
    let path = temp_path("fuzz-src.mcap");
    write_sample_log(&path);
    let good = std::fs::read(&path).expect("read");
    let damaged = temp_path("fuzz.mcap");
    std::fs::create_dir_all(damaged.parent().expect("parent")).expect("dir");
    let mut x: u64 = 0x2545_f491_4f6c_dd1d;
    let mut rand = move || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        x
    };
    let mut outcomes = (0usize, 0usize);
    for round in 0..2000 {
        let mut bytes = good.clone();
        match round % 4 {
            0 => {
                let at = (rand() as usize) % bytes.len();
                bytes[at] ^= 0xff;
            }
            1 => {
                let at = (rand() as usize) % (bytes.len() - 8);
                bytes[at..at + 8].copy_from_slice(&[0xff; 8]);
            }
            2 => bytes.truncate((rand() as usize) % bytes.len()),
            _ => {
                let at = 8 + (rand() as usize) % (bytes.len() - 16);
                bytes[at..at + 8].copy_from_slice(&(rand() >> (rand() % 64)).to_le_bytes());
            }
        }
        std::fs::write(&damaged, &bytes).expect("write");
        match info(&damaged) {
            Ok(_) => outcomes.0 += 1,
            Err(e) => {
                outcomes.1 += 1;
                assert!(
                    e.to_string().contains(&damaged.display().to_string()),
                    "{e}"
                );
            }
        }
        let _ = read_messages(&damaged);
        let _ = last_status(&damaged);
    }
    // Both kinds of outcome occur: the damage is real, and partial files
    // are still summarised.
    assert!(outcomes.0 > 0 && outcomes.1 > 0, "{outcomes:?}");
}

/// A log of `ticks` ego messages of incompressible data (several chunks).
fn write_multichunk_log(path: &Path, ticks: u64) {
    let keys = Keys::new("multi").expect("valid");
    let mut sink = McapSink::create(path, keys.clone()).expect("create");
    let mut x: u64 = 0x9e37_79b9_7f4a_7c15;
    for tick in 0..ticks {
        let payload: Vec<u8> = (0..200_000)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                x as u8
            })
            .collect();
        sink.write(
            &keys.key(&Topic::Ego),
            &payload,
            Some(&att(tick, tick * 100)),
        )
        .expect("write");
    }
    sink.finish().expect("finish");
}

#[test]
fn recover_copies_every_complete_chunk_of_a_cut_log_into_a_complete_file() {
    let path = temp_path("cut-src.mcap");
    write_multichunk_log(&path, 40);
    let original = read_messages(&path).expect("original");
    let bytes = std::fs::read(&path).expect("read");
    let cut = temp_path("cut.mcap");
    std::fs::create_dir_all(cut.parent().expect("parent")).expect("dir");
    std::fs::write(&cut, &bytes[..bytes.len() * 3 / 4]).expect("write");
    let fixed = cut.with_file_name("fixed.mcap");

    let s = crate::recover::recover(&cut, &fixed).expect("recover");
    assert!(s.damage.is_some(), "the cut is reported");
    assert!(s.messages > 0 && s.messages < 40, "{}", s.messages);
    // The result is a complete MCAP (summary section, strict reader) whose
    // messages are a prefix of the original: same bytes, times, sequences.
    let log = info(&fixed).expect("info");
    assert!(log.from_summary && log.incomplete.is_none(), "{log}");
    let recovered = read_messages(&fixed).expect("strict read");
    assert_eq!(recovered.len() as u64, s.messages);
    assert_eq!(recovered[..], original[..recovered.len()]);
    assert_eq!(
        log.metadata.as_ref().map(|m| m["session"].as_str()),
        Some("multi")
    );
    assert!(
        !fixed.with_extension("mcap.partial").exists(),
        "no leftovers"
    );
}

#[test]
fn recover_of_an_intact_log_is_an_identical_copy_and_refuses_in_place() {
    let path = temp_path("intact.mcap");
    write_sample_log(&path);
    let copy = path.with_file_name("copy.mcap");
    let s = crate::recover::recover(&path, &copy).expect("recover");
    assert_eq!(s.damage, None);
    assert_eq!(
        read_messages(&copy).expect("copy"),
        read_messages(&path).expect("orig")
    );
    let before = std::fs::read(&path).expect("read");
    let err = crate::recover::recover(&path, &path).expect_err("in place");
    assert!(err.to_string().contains("is the input"), "{err}");
    assert_eq!(
        std::fs::read(&path).expect("read"),
        before,
        "input untouched"
    );
    // Not an MCAP: a clear error naming the file, nothing written.
    let garbage = path.with_file_name("garbage.bin");
    std::fs::write(&garbage, b"hello").expect("write");
    let out = path.with_file_name("never.mcap");
    let err = crate::recover::recover(&garbage, &out).expect_err("garbage");
    assert!(err.to_string().contains("garbage.bin"), "{err}");
    assert!(!out.exists());
}
