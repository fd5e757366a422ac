//! A live view: every key of a session, bridged to a Foxglove WebSocket
//! server so the Foxglove app can show a simulation (or a replay) while it
//! runs.
//!
//! Each key becomes a channel with the same topic and schema the recorder
//! writes to MCAP (`/sim/ego`, protobuf, the message's FileDescriptorSet),
//! so one Foxglove layout serves logs and live sessions. Messages are
//! stamped with their simulation time and the server advertises the `time`
//! capability, so Foxglove's clock follows the simulation, as it does for a
//! ROS bridge running on simulated time. The latest message of every channel
//! is kept and sent to a client when it subscribes, so a viewer that
//! connects late still gets what is published once per episode (route,
//! scenario, the scene).

use std::collections::{HashMap, HashSet};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use foxglove::websocket::{Capability, ChannelView, Client, ServerListener};
use foxglove::{ChannelBuilder, Context, PartialMetadata, RawChannel, Schema, WebSocketServer};
use mineloop_protocol::schema::descriptor_set_for;
use mineloop_protocol::{Attachment, ConfigError, KeyError, Keys, Topic, ZenohArgs, zenoh_config};
use zenoh::Wait;

use crate::record::DEFAULT_LISTEN;

/// Default WebSocket port: the one Foxglove's "Open connection" dialog
/// suggests.
pub const DEFAULT_PORT: u16 = 8765;

/// How long the view stays up after the episode's final status, so that
/// clients' queues drain.
const END_LINGER: Duration = Duration::from_secs(1);

/// What to bridge and where to serve it.
#[derive(Clone, Debug)]
pub struct LiveOptions {
    /// Session id: bridges `mineloop/<session>/**`.
    pub session: String,
    /// Address the WebSocket server binds (loopback by default).
    pub host: String,
    /// WebSocket port; 0 picks a free one (see [`LiveView::port`]).
    pub port: u16,
    /// Zenoh endpoints and configuration.
    pub zenoh: ZenohArgs,
    /// Stop after this much wall-clock time.
    pub max_duration: Option<Duration>,
    /// Stop once a finished `EpisodeStatus` has been forwarded (after a
    /// short linger so clients receive it).
    pub until_episode_end: bool,
}

/// A live view that could not start or failed while running.
#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    /// The session id is not a valid key chunk.
    #[error("{error}")]
    Session {
        /// The key-scheme error (names the rejected id).
        error: KeyError,
    },
    /// The Zenoh configuration could not be built.
    #[error("{error}")]
    Config {
        /// The configuration error.
        error: ConfigError,
    },
    /// A Zenoh operation failed.
    #[error("zenoh: {what} failed: {message}")]
    Zenoh {
        /// What was being done.
        what: String,
        /// Zenoh's error message.
        message: String,
    },
    /// A command-line argument is out of range.
    #[error("{what}")]
    Argument {
        /// The argument and what is wrong with it.
        what: String,
    },
    /// The WebSocket server could not start (e.g. the port is taken).
    #[error("starting the Foxglove WebSocket server on {host}:{port}: {message}")]
    Server {
        /// Bound address.
        host: String,
        /// Requested port.
        port: u16,
        /// The server's error.
        message: String,
    },
}

/// What a finished live view forwarded.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LiveSummary {
    /// Messages forwarded.
    pub messages: u64,
    /// Channels advertised.
    pub channels: usize,
}

/// A channel and the latest message on it (bytes and simulation time).
struct Latest {
    channel: Arc<RawChannel>,
    last: Option<(Vec<u8>, u64)>,
}

/// Channels by Foxglove channel id, shared with the server's listener.
type Channels = Arc<Mutex<HashMap<u64, Latest>>>;

/// Sends a channel's latest message to a client that just subscribed.
struct SendLatest(Channels);

impl ServerListener for SendLatest {
    fn on_subscribe(&self, client: Client, channel: ChannelView) {
        let channels = self.0.lock().unwrap_or_else(PoisonError::into_inner);
        if let Some(Latest {
            channel: c,
            last: Some((bytes, time)),
        }) = channels.get(&u64::from(channel.id()))
        {
            c.log_with_meta_to_sink(
                bytes,
                PartialMetadata::with_log_time(*time),
                client.sink_id(),
            );
        }
    }
}

/// A running Foxglove WebSocket server fed by one Zenoh session.
pub struct LiveView {
    keys: Keys,
    context: Arc<Context>,
    server: foxglove::WebSocketServerHandle,
    channels: Channels,
    by_key: HashMap<String, Arc<RawChannel>>,
    unforwardable: HashSet<String>,
    session: zenoh::Session,
    messages: u64,
}

impl std::fmt::Debug for LiveView {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LiveView")
            .field("session", &self.keys.session())
            .field("port", &self.server.port())
            .field("channels", &self.by_key.len())
            .field("messages", &self.messages)
            .finish_non_exhaustive()
    }
}

fn zenoh_err(what: impl Into<String>) -> impl FnOnce(zenoh::Error) -> LiveError {
    let what = what.into();
    move |e| LiveError::Zenoh {
        what,
        message: e.to_string(),
    }
}

impl LiveView {
    /// Opens the Zenoh session and starts the WebSocket server; nothing is
    /// forwarded until [`LiveView::run`].
    pub fn start(opts: &LiveOptions) -> Result<Self, LiveError> {
        let keys = Keys::new(&opts.session).map_err(|error| LiveError::Session { error })?;
        let config = zenoh_config(&opts.zenoh, DEFAULT_LISTEN)
            .map_err(|error| LiveError::Config { error })?;
        let context = Context::new();
        let channels: Channels = Arc::default();
        let server = WebSocketServer::new()
            .name(format!("mineloop {}", keys.session()))
            .bind(opts.host.clone(), opts.port)
            .capabilities([Capability::Time])
            .listener(Arc::new(SendLatest(Arc::clone(&channels))))
            .context(&context)
            .start_blocking()
            .map_err(|e| LiveError::Server {
                host: opts.host.clone(),
                port: opts.port,
                message: e.to_string(),
            })?;
        let session = zenoh::open(config)
            .wait()
            .map_err(zenoh_err("opening the session"))?;
        Ok(Self {
            keys,
            context,
            server,
            channels,
            by_key: HashMap::new(),
            unforwardable: HashSet::new(),
            session,
            messages: 0,
        })
    }

    /// The port the WebSocket server listens on.
    pub fn port(&self) -> u16 {
        self.server.port()
    }

    /// Forwards every sample of the session until `stop` is set,
    /// `opts.max_duration` elapses or (with `opts.until_episode_end`) the
    /// episode ends, then stops the server and closes the session.
    /// Declares the liveliness token `keys.alive("viewer")` while running.
    pub fn run(mut self, opts: &LiveOptions, stop: &AtomicBool) -> Result<LiveSummary, LiveError> {
        let result = self.forward(opts, stop);
        let summary = LiveSummary {
            messages: self.messages,
            channels: self.by_key.len(),
        };
        // Dropping the shutdown handle lets the server finish in the background.
        drop(self.server.stop());
        if let Err(e) = self.session.close().wait() {
            tracing::warn!(error = %e, "closing the zenoh session");
        }
        result.map(|()| summary)
    }

    fn forward(&mut self, opts: &LiveOptions, stop: &AtomicBool) -> Result<(), LiveError> {
        let subscriber = self
            .session
            .declare_subscriber(self.keys.all())
            .wait()
            .map_err(zenoh_err(format!("subscribing to {}", self.keys.all())))?;
        let alive = self.keys.alive("viewer");
        let token = self
            .session
            .liveliness()
            .declare_token(&alive)
            .wait()
            .map_err(zenoh_err(format!("declaring liveliness token {alive}")))?;
        let started = Instant::now();
        let mut ended_at: Option<Instant> = None;
        loop {
            if stop.load(Ordering::SeqCst) || ended_at.is_some_and(|t| t.elapsed() > END_LINGER) {
                break;
            }
            let Some(wait) = crate::record::next_wait(started, opts.max_duration) else {
                break;
            };
            match subscriber.recv_timeout(wait) {
                Ok(Some(sample)) => {
                    let payload = sample.payload().to_bytes();
                    let attachment = sample.attachment().map(|a| a.to_bytes());
                    let key = sample.key_expr().as_str();
                    self.forward_one(key, &payload, attachment.as_deref());
                    if opts.until_episode_end
                        && ended_at.is_none()
                        && crate::record::is_episode_end(&self.keys, key, &payload)
                    {
                        ended_at = Some(Instant::now());
                    }
                }
                Ok(None) => {}
                Err(e) => return Err(zenoh_err("receiving samples")(e)),
            }
        }
        if let Err(e) = token.undeclare().wait() {
            tracing::warn!(error = %e, "undeclaring the liveliness token");
        }
        Ok(())
    }

    /// Forwards one sample, advertising its channel on first use. Samples
    /// without a valid attachment get the latest simulation time seen.
    fn forward_one(&mut self, key: &str, payload: &[u8], attachment: Option<&[u8]>) {
        let time = attachment
            .and_then(|a| Attachment::from_bytes(a).ok())
            .map(|a| a.sim_time_ns);
        let channel = match self.by_key.get(key) {
            Some(c) => Arc::clone(c),
            None if self.unforwardable.contains(key) => return,
            None => match self.advertise(key) {
                Some(c) => c,
                None => return,
            },
        };
        let topic = self.keys.topic_of(key);
        if let (Some(t), Some(Topic::Clock)) = (time, &topic) {
            self.server.broadcast_time(t);
        }
        let time = time.unwrap_or(0);
        channel.log_with_meta(payload, PartialMetadata::with_log_time(time));
        let mut channels = self.channels.lock().unwrap_or_else(PoisonError::into_inner);
        if let Some(latest) = channels.get_mut(&u64::from(channel.id())) {
            latest.last = Some((payload.to_vec(), time));
        }
        self.messages += 1;
    }

    fn advertise(&mut self, key: &str) -> Option<Arc<RawChannel>> {
        let topic = crate::sink::topic_of_key(&self.keys, key);
        let schema = self
            .keys
            .topic_of(key)
            .and_then(|t| descriptor_set_for(t.schema_name()).map(|d| (t.schema_name(), d)));
        let builder = ChannelBuilder::new(&topic).context(&self.context);
        let builder = match schema {
            Some((name, data)) => builder
                .message_encoding("protobuf")
                .schema(Schema::new(name, "protobuf", data)),
            // Foxglove needs a schema for anything it decodes; keys outside
            // the protocol are forwarded as opaque bytes.
            None => builder.message_encoding("application/octet-stream"),
        };
        match builder.build_raw() {
            Ok(channel) => {
                tracing::debug!(%topic, key, "advertised");
                self.channels
                    .lock()
                    .unwrap_or_else(PoisonError::into_inner)
                    .insert(
                        u64::from(channel.id()),
                        Latest {
                            channel: Arc::clone(&channel),
                            last: None,
                        },
                    );
                self.by_key.insert(key.to_string(), Arc::clone(&channel));
                Some(channel)
            }
            Err(e) => {
                tracing::warn!(%topic, error = %e, "cannot advertise channel; skipping its messages");
                self.unforwardable.insert(key.to_string());
                None
            }
        }
    }
}

/// Runs a live view of `opts.session` (see [`LiveView::run`] for when it
/// stops); `on_ready` gets the port once the server
/// listens.
pub fn live_view(
    opts: &LiveOptions,
    stop: &AtomicBool,
    on_ready: impl FnOnce(u16),
) -> Result<LiveSummary, LiveError> {
    let view = LiveView::start(opts)?;
    on_ready(view.port());
    view.run(opts, stop)
}

/// The `view` command's arguments, shared by `mineloop view` and
/// `mineloop-recorder view`.
#[derive(Clone, Debug, clap::Args)]
pub struct ViewArgs {
    /// Session id to show (1-64 characters of [A-Za-z0-9_-]).
    #[arg(long, value_name = "ID")]
    pub session: String,
    /// Address the WebSocket server binds.
    #[arg(long, default_value = "127.0.0.1")]
    pub host: String,
    /// WebSocket port (0: a free one, printed at start).
    #[arg(long, default_value_t = DEFAULT_PORT)]
    pub port: u16,
    /// Stop once the episode's final status has been shown.
    #[arg(long)]
    pub until_episode_end: bool,
    /// Stop after this many seconds of wall-clock time.
    #[arg(long, value_name = "SECS")]
    pub max_duration: Option<f64>,
    #[command(flatten)]
    #[allow(missing_docs)]
    pub zenoh: ZenohArgs,
}

/// Runs `view` from its command-line arguments: prints the URL to open in
/// Foxglove once the server listens, and a line of totals at the end.
pub fn view_command(args: &ViewArgs, stop: &AtomicBool) -> Result<LiveSummary, LiveError> {
    let max_duration = match args.max_duration {
        None => None,
        Some(s) => Some(
            Duration::try_from_secs_f64(s)
                .ok()
                .filter(|d| !d.is_zero())
                .ok_or(LiveError::Argument {
                    what: format!("--max-duration {s}: must be a positive number of seconds"),
                })?,
        ),
    };
    let opts = LiveOptions {
        session: args.session.clone(),
        host: args.host.clone(),
        port: args.port,
        zenoh: args.zenoh.clone(),
        max_duration,
        until_episode_end: args.until_episode_end,
    };
    let summary = live_view(&opts, stop, |port| {
        println!(
            "foxglove: open ws://{}:{port} in the Foxglove app (Open connection), session {}",
            opts.host, opts.session
        );
    })?;
    println!(
        "showed {} messages on {} channels",
        summary.messages, summary.channels
    );
    Ok(summary)
}
