//! Zenoh defaults shared by every MineLoop process: peer mode, explicit
//! loopback endpoints and multicast scouting off, so nothing leaves the
//! machine and side-by-side runs never discover each other.

use std::path::PathBuf;

/// The Zenoh options every MineLoop binary accepts (flatten into a clap parser).
#[derive(Clone, Debug, Default, clap::Args)]
pub struct ZenohArgs {
    /// Zenoh endpoint to connect to (repeatable), e.g. `tcp/127.0.0.1:7447`.
    #[arg(short = 'e', long = "connect", value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Zenoh endpoint to listen on (repeatable), e.g. `tcp/127.0.0.1:7447`.
    #[arg(short = 'l', long = "listen", value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// A Zenoh configuration file (JSON5). It replaces MineLoop's defaults,
    /// so routers and other machines can be reached; `--connect` and
    /// `--listen` still apply on top of it.
    #[arg(long = "zenoh-config", value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
}

/// Where [`free_loopback_port`] draws ports: below Linux's default
/// ephemeral range (32768 to 60999), from which the kernel gives outgoing
/// connections their own ports.
const LISTEN_PORTS: std::ops::Range<u16> = 20000..32000;

/// A TCP port on 127.0.0.1 that is free now, for a process about to listen
/// on it. It is drawn at random from [`LISTEN_PORTS`] and checked by
/// binding it: a port the kernel hands out for port 0 comes from the
/// ephemeral range, where any outgoing connection (another run's Zenoh
/// peers) may take it before the listener binds it, which was seen once
/// in about a hundred back-to-back runs. Falls back to port 0's answer
/// where no drawn port is free.
pub fn free_loopback_port() -> std::io::Result<u16> {
    use std::hash::{BuildHasher, Hasher};
    let state = std::collections::hash_map::RandomState::new();
    let span = u64::from(LISTEN_PORTS.end - LISTEN_PORTS.start);
    for k in 0..64u64 {
        let mut h = state.build_hasher();
        h.write_u64(k);
        h.write_u32(std::process::id());
        let port = LISTEN_PORTS.start + (h.finish() % span) as u16;
        if std::net::TcpListener::bind(("127.0.0.1", port)).is_ok() {
            return Ok(port);
        }
    }
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

/// A Zenoh configuration that cannot be built.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The configuration file could not be read or parsed.
    #[error("zenoh config file {path}: {message}")]
    File {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// An endpoint is not a valid Zenoh locator.
    #[error("invalid zenoh endpoint {endpoint:?} for {field}: {message}")]
    Endpoint {
        /// `--connect` or `--listen`.
        field: &'static str,
        /// The rejected endpoint.
        endpoint: String,
        /// What went wrong.
        message: String,
    },
    /// A setting was refused by Zenoh.
    #[error("zenoh setting {key}: {message}")]
    Setting {
        /// The configuration key.
        key: &'static str,
        /// What went wrong.
        message: String,
    },
}

fn set(config: &mut zenoh::Config, key: &'static str, value: &str) -> Result<(), ConfigError> {
    config
        .insert_json5(key, value)
        .map_err(|e| ConfigError::Setting {
            key,
            message: e.to_string(),
        })
}

fn endpoints(field: &'static str, list: &[String]) -> Result<String, ConfigError> {
    for e in list {
        e.parse::<zenoh::config::EndPoint>()
            .map_err(|err| ConfigError::Endpoint {
                field,
                endpoint: e.clone(),
                message: err.to_string(),
            })?;
    }
    serde_json::to_string(list).map_err(|e| ConfigError::Setting {
        key: "endpoints",
        message: e.to_string(),
    })
}

/// Builds the Zenoh configuration of a MineLoop process.
///
/// Without `--zenoh-config`: peer mode, multicast scouting off, gossip on
/// (peers learn each other over the links they already have), listening on
/// `--listen` or else on `default_listen` (`tcp/127.0.0.1:0` picks a free
/// loopback port), connecting to `--connect`.
pub fn zenoh_config(
    args: &ZenohArgs,
    default_listen: &[&str],
) -> Result<zenoh::Config, ConfigError> {
    let mut config = match &args.zenoh_config {
        Some(path) => zenoh::Config::from_file(path).map_err(|e| ConfigError::File {
            path: path.clone(),
            message: e.to_string(),
        })?,
        None => {
            let mut c = zenoh::Config::default();
            set(&mut c, "mode", "\"peer\"")?;
            set(&mut c, "scouting/multicast/enabled", "false")?;
            set(&mut c, "scouting/gossip/enabled", "true")?;
            // Reconnect fast when a peer starts after us (lockstep start-up).
            set(
                &mut c,
                "connect/retry",
                "{period_init_ms: 50, period_max_ms: 500, period_increase_factor: 2}",
            )?;
            let listen: Vec<String> = default_listen.iter().map(|s| s.to_string()).collect();
            set(&mut c, "listen/endpoints", &endpoints("--listen", &listen)?)?;
            c
        }
    };
    if !args.listen.is_empty() {
        set(
            &mut config,
            "listen/endpoints",
            &endpoints("--listen", &args.listen)?,
        )?;
    }
    if !args.connect.is_empty() {
        set(
            &mut config,
            "connect/endpoints",
            &endpoints("--connect", &args.connect)?,
        )?;
    }
    Ok(config)
}

/// Publishers declared on first use, one per key, all with MineLoop's QoS:
/// express (no batching delay) and blocking congestion control (a slow
/// subscriber such as the recorder slows the publisher instead of losing
/// samples). Every sample carries its `Attachment`.
pub struct Publishers<'a> {
    session: &'a zenoh::Session,
    pubs: std::collections::HashMap<String, zenoh::pubsub::Publisher<'static>>,
}

impl<'a> Publishers<'a> {
    /// No publisher declared yet.
    pub fn new(session: &'a zenoh::Session) -> Self {
        Self {
            session,
            pubs: Default::default(),
        }
    }

    /// Puts `payload` on `key` with `att`, declaring the publisher first.
    pub fn put(
        &mut self,
        key: &str,
        payload: Vec<u8>,
        att: crate::Attachment,
    ) -> Result<(), zenoh::Error> {
        use zenoh::Wait;
        if !self.pubs.contains_key(key) {
            let p = self
                .session
                .declare_publisher(key.to_string())
                .congestion_control(zenoh::qos::CongestionControl::Block)
                .express(true)
                .wait()?;
            self.pubs.insert(key.to_string(), p);
        }
        self.pubs[key]
            .put(payload)
            .attachment(att.to_bytes().to_vec())
            .wait()
    }
}

/// Processes a session waits for that never appeared.
#[derive(Debug, thiserror::Error)]
pub enum WaitError {
    /// These roles' liveliness tokens were not seen in time.
    #[error(
        "waited {secs:.0} s for {missing:?} on {prefix}/alive/*; start them or drop --wait-for"
    )]
    Missing {
        /// Seconds waited.
        secs: f64,
        /// Roles not seen.
        missing: Vec<String>,
        /// Session prefix.
        prefix: String,
    },
    /// Zenoh refused the liveliness query.
    #[error("zenoh: {0}")]
    Zenoh(String),
}

/// Waits until the liveliness token `alive/<role>` of every role is seen,
/// polling every 50 ms, for at most `timeout`; returns early when `stop` is set.
pub fn wait_for_roles(
    session: &zenoh::Session,
    keys: &crate::Keys,
    roles: &[String],
    timeout: std::time::Duration,
    stop: &std::sync::atomic::AtomicBool,
) -> Result<(), WaitError> {
    use zenoh::Wait;
    let start = std::time::Instant::now();
    let mut missing: Vec<String> = roles.to_vec();
    while !missing.is_empty() && !stop.load(std::sync::atomic::Ordering::Relaxed) {
        let mut still = Vec::new();
        for role in &missing {
            let replies = session
                .liveliness()
                .get(keys.alive(role))
                .timeout(std::time::Duration::from_millis(200))
                .wait()
                .map_err(|e| WaitError::Zenoh(e.to_string()))?;
            let mut seen = false;
            while let Ok(r) = replies.recv() {
                seen |= r.result().is_ok();
            }
            if !seen {
                still.push(role.clone());
            }
        }
        missing = still;
        if !missing.is_empty() && start.elapsed() > timeout {
            return Err(WaitError::Missing {
                secs: timeout.as_secs_f64(),
                missing,
                prefix: keys.prefix(),
            });
        }
        if !missing.is_empty() {
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_free_loopback_port_lies_below_the_ephemeral_range_and_can_be_listened_on() {
        let mut seen = std::collections::BTreeSet::new();
        for _ in 0..20 {
            let port = free_loopback_port().expect("a port");
            assert!(LISTEN_PORTS.contains(&port), "{port}");
            let l = std::net::TcpListener::bind(("127.0.0.1", port)).expect("free");
            drop(l);
            seen.insert(port);
        }
        // Drawn at random, not the same port every time.
        assert!(seen.len() > 10, "{seen:?}");
    }

    #[test]
    fn defaults_turn_multicast_off_and_listen_on_loopback() {
        let cfg = zenoh_config(&ZenohArgs::default(), &["tcp/127.0.0.1:0"]).expect("valid");
        let json = format!("{cfg}");
        let v: serde_json::Value = serde_json::from_str(&json).expect("config is JSON");
        assert_eq!(
            v["scouting"]["multicast"]["enabled"],
            serde_json::json!(false)
        );
        assert_eq!(v["mode"], serde_json::json!("peer"));
        assert_eq!(
            v["listen"]["endpoints"],
            serde_json::json!(["tcp/127.0.0.1:0"])
        );
    }

    #[test]
    fn bad_endpoint_names_the_flag() {
        let args = ZenohArgs {
            connect: vec!["not an endpoint".into()],
            ..Default::default()
        };
        let err = zenoh_config(&args, &[]).expect_err("invalid");
        assert!(err.to_string().contains("--connect"), "{err}");
    }

    #[test]
    fn missing_config_file_names_the_file() {
        let args = ZenohArgs {
            zenoh_config: Some("/nonexistent/zenoh.json5".into()),
            ..Default::default()
        };
        let err = zenoh_config(&args, &[]).expect_err("missing");
        assert!(
            err.to_string().contains("/nonexistent/zenoh.json5"),
            "{err}"
        );
    }
}
