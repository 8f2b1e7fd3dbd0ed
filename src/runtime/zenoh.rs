//! The Zenoh transport (cargo feature `zenoh`): the world and the robots exchange the same
//! fixed-layout messages as over iceoryx2, byte for byte, through Zenoh sessions, so a
//! team can span hosts.
//!
//! - **Key expressions** carry the run identifier and, like the iceoryx2 service names,
//!   one stream per sender: `fedaif/<run>/control/<i>` (world → robot i: a host receives
//!   only the control messages of its own robots), `fedaif/<run>/actions/<i>` (robot i →
//!   world), `fedaif/<run>/blocks/world` and `fedaif/<run>/blocks/robot<i>` (blocks, read
//!   by the world and every robot through `fedaif/<run>/blocks/*`).
//!   [`Transport::publish_to`] on [`Topic::Control`] puts the message on each addressee's
//!   key; on the other topics the addressees are only a wake-up hint.
//! - **Origins**: Zenoh cannot name a sample's publisher, but the key names its stream:
//!   a receiver hands on a sample from `blocks/robot<i>` or `actions/<i>` as
//!   [`Origin::Robot`] and from `blocks/world` as [`Origin::World`], all with the one id
//!   [`STREAM_ID`] (which every endpoint announces as its publisher), and a sample on a
//!   key of no party (`blocks/intruder`, `blocks/robot99` in a team of 3) as
//!   [`Origin::Observer`], which every receiver refuses. So the checks above the
//!   transport hold as over iceoryx2: a block in robot 1's name on robot 2's stream is a
//!   retransmission, taken only when its digest is the one in the world's manifest. Who
//!   may put on a key is the network configuration's to say: with Zenoh's access control
//!   binding each robot's TLS certificate to its own keys (`fedaif zenoh-tls`), a stream
//!   has one sender, as an iceoryx2 service with one publisher does; without it, anyone
//!   who reaches the team may put on any key.
//! - **Nothing is dropped in a strict team**: publishers use reliable delivery (Zenoh's
//!   default) and [`CongestionControl::Block`]; every message is sent at once
//!   (`express`, no batching). A subscriber hands each sample to one FIFO channel of
//!   [`CAPACITY`] messages per endpoint, which [`Transport::poll`] drains; when it is full
//!   Zenoh waits, it does not drop. A reader that stops reading makes a strict publisher
//!   wait until Zenoh closes the link (after its `wait_before_close`, 5 s by default); the
//!   team then fails on its phase timeout, as over iceoryx2 (where the publish fails with
//!   [`TransportError::Stalled`]). Tolerant teams block too: Zenoh's
//!   [`CongestionControl::Drop`] drops any message, control messages included, after a
//!   millisecond of a full queue, which the protocol does not repair (a soak under load
//!   ended with ledgers unlike the data log); a dead robot's link closes at once, so it
//!   never holds a publisher. A robot cut off from the network does hold the world's
//!   publishers (and, since the world forwards every block, the team) until Zenoh closes
//!   its link: in a tolerant team after a quarter of the phase timeout, not Zenoh's 5 s
//!   ([`ZenohOptions::tolerant_phase`]), and a robot that lost touch opens a new session
//!   before it says Hello again ([`Transport::reconnect`]).
//! - **Own messages**: publishers deliver to remote subscribers only, so an endpoint
//!   never receives what it published.
//! - **Connecting** ([`ZenohOptions`]): without a configuration file the world is a Zenoh
//!   peer that listens on one loopback TCP endpoint (`--zenoh-listen`, by default
//!   `tcp/127.0.0.1:<port>` with the port derived from the run identifier,
//!   [`default_port`]) and every robot is a Zenoh client that connects to it, with
//!   multicast scouting off: a star that works on one host and in a sandbox
//!   without multicast, in which every message passes through the world's session (which
//!   receives every block anyway). `--zenoh-config FILE` replaces that default with
//!   Zenoh's own configuration (JSON5, as Zenoh reads it: mode, listen and connect
//!   endpoints, scouting); `--zenoh-listen`, when given as well, is added to the world's
//!   listen endpoints and to each robot's connect endpoints. A robot keeps trying to
//!   connect for the team's startup timeout (unless the file sets `connect.timeout_ms`),
//!   and opening a session never takes longer than that timeout and [`OPEN_GRACE`]: an
//!   unreachable endpoint is an error that says so, not a hang.
//! - **The handshake**: Zenoh drops what is published before a matching subscriber is
//!   known, so a robot's first Hellos may be lost; a robot says Hello every 20 ms until
//!   the world answers, and declares its subscribers before its first Hello, so the
//!   world's Start reaches it. Nothing relies on iceoryx2's shared-memory state: there are
//!   no dead nodes to clean up and no service sizing.
//! - **Signals**: [`Transport::poll`] returns [`TransportError::Interrupted`] within
//!   [`SIGNAL_CHECK`] of SIGINT or SIGTERM (the flag of [`super::iox2::stop_requested`]).

use std::path::PathBuf;
use std::time::{Duration, Instant};

use ::zenoh::Wait;
use ::zenoh::pubsub::{Publisher, Subscriber};
use ::zenoh::qos::CongestionControl;
use ::zenoh::sample::Locality;
use crossbeam_channel::{Receiver, RecvTimeoutError, Sender, TryRecvError, bounded};

use super::iox2::{Role, install_stop_flag, stop_requested};
use super::transport::{Addressee, Fill, Origin, Topic, Transport, TransportError};

/// Messages an endpoint's receive channel holds before Zenoh waits for the reader. A
/// strict team never has more than a few rounds' messages in flight (a robot publishes at
/// most four blocks a round); this leaves room for a tolerant team's bursts of repairs.
pub const CAPACITY: usize = 4096;
/// How often a waiting [`Transport::poll`] looks for a termination request.
pub const SIGNAL_CHECK: Duration = Duration::from_millis(50);
/// What opening a session may take beyond the connect timeout before it is an error.
pub const OPEN_GRACE: Duration = Duration::from_secs(2);
/// The publisher id of every Zenoh stream (see the module's docs): the key names the
/// stream, and the network configuration says who may put on it.
pub const STREAM_ID: u128 = u128::from_le_bytes(*b"fedaif zenoh key");
/// Keepalives per lease on a TLS link (Zenoh's `transport/link/tx/keep_alive`, 4 by
/// default), unless the configuration file sets it: see [`ZenohOptions::zenoh_config`].
pub const TLS_KEEP_ALIVE: u32 = 100;
/// The range of the default ports: below Linux's ephemeral ports (32768 and up).
const PORTS: std::ops::Range<u16> = 20_000..32_000;

/// The loopback port of run `run`'s world when no endpoint is given: a hash of the run
/// identifier into 20000..32000.
pub fn default_port(run: &str) -> u16 {
    let hash = run.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x100_0000_01b3)
    });
    PORTS.start + (hash % u64::from(PORTS.end - PORTS.start)) as u16
}

/// How an endpoint's Zenoh session is configured.
#[derive(Debug, Clone)]
pub struct ZenohOptions {
    /// Zenoh's configuration file (JSON5), instead of fedaif's default star.
    pub config: Option<PathBuf>,
    /// The world's endpoint: the world listens on it, the robots connect to it. Default
    /// without a file: `tcp/127.0.0.1:<default_port(run)>`.
    pub endpoint: Option<String>,
    /// How long a robot tries to reach the world (the team's startup timeout).
    pub connect_timeout: Duration,
    /// A tolerant team's phase timeout (`None`: a strict team). Unless the file says
    /// otherwise, a link that keeps a publisher waiting is closed after a quarter of it
    /// (0.5 to 5 s; Zenoh's `wait_before_close`, 5 s by default) and a silent link after
    /// the phase timeout (1 to 10 s; Zenoh's lease, 10 s by default): a robot cut off
    /// from the world holds the team up for that long, not for Zenoh's defaults.
    pub tolerant_phase: Option<Duration>,
}

impl ZenohOptions {
    /// The default star on loopback, robots trying for `connect_timeout`.
    pub fn loopback(connect_timeout: Duration) -> Self {
        Self {
            config: None,
            endpoint: None,
            connect_timeout,
            tolerant_phase: None,
        }
    }

    /// The endpoint the world listens on, by these options, for run `run` (`None`: only
    /// the configuration file says).
    pub fn world_endpoint(&self, run: &str) -> Option<String> {
        match (&self.endpoint, &self.config) {
            (Some(e), _) => Some(e.clone()),
            (None, None) => Some(format!("tcp/127.0.0.1:{}", default_port(run))),
            (None, Some(_)) => None,
        }
    }

    /// The Zenoh configuration of the endpoint of `role` in run `run`.
    pub fn zenoh_config(&self, run: &str, role: Role) -> Result<::zenoh::Config, TransportError> {
        let bad = |what: String| move |e: ::zenoh::Error| zenoh_error(what, e);
        if let Some(e) = &self.endpoint {
            check_endpoint(e)?;
        }
        let mut c = match &self.config {
            Some(path) => {
                // Zenoh's own reader: JSON5 or YAML by the file's extension. Its errors do
                // not always name the file.
                std::fs::metadata(path).map_err(|e| TransportError::Zenoh {
                    what: format!("reading the Zenoh configuration {}", path.display()),
                    reason: e.to_string(),
                })?;
                ::zenoh::Config::from_file(path).map_err(bad(format!("the Zenoh configuration {}", path.display())))?
            }
            None => {
                let mut c = ::zenoh::Config::default();
                let mode = if matches!(role, Role::World) { "peer" } else { "client" };
                let set = [
                    ("mode", format!("\"{mode}\"")),
                    ("scouting/multicast/enabled", "false".into()),
                ];
                for (key, value) in set {
                    c.insert_json5(key, &value)
                        .map_err(bad(format!("setting {key} in the Zenoh configuration")))?;
                }
                c
            }
        };
        if let Some(endpoint) = self.world_endpoint(run) {
            let key = if matches!(role, Role::World) {
                "listen/endpoints"
            } else {
                "connect/endpoints"
            };
            let mut endpoints: Vec<String> = match c.get_json(key) {
                Ok(json) => serde_json::from_str(&json).unwrap_or_default(),
                Err(_) => Vec::new(),
            };
            if !endpoints.contains(&endpoint) {
                endpoints.push(endpoint.clone());
            }
            let list = serde_json::to_string(&endpoints).expect("strings serialize");
            c.insert_json5(key, &list)
                .map_err(bad(format!("the Zenoh endpoint {endpoint:?} (--zenoh-listen)")))?;
        }
        // Bounded connecting: keep trying for the connect timeout, then fail, unless the
        // file says otherwise.
        let unset = |c: &::zenoh::Config, key: &str| c.get_json(key).map_or(true, |v| v == "null");
        let ms = self.connect_timeout.as_millis().min(i64::MAX as u128).to_string();
        for (key, value) in [
            ("connect/timeout_ms", ms.as_str()),
            ("connect/exit_on_failure", "true"),
            (
                "connect/retry",
                "{ period_init_ms: 50, period_max_ms: 500, period_increase_factor: 2 }",
            ),
        ] {
            if unset(&c, key) {
                c.insert_json5(key, value)
                    .map_err(bad(format!("setting {key} in the Zenoh configuration")))?;
            }
        }
        // Zenoh 1.10's TLS link can hold a written message until the link's next write
        // (strict teams over TLS on loopback stalled until their phase timeout in 7 of 13
        // runs here; in none of 26 with this): keepalives on an idle link every
        // hundredth of the lease (100 ms by default) push it out, unless the file says.
        let endpoints = ["listen/endpoints", "connect/endpoints"]
            .iter()
            .filter_map(|k| c.get_json(k).ok())
            .collect::<String>();
        let mut ours = Vec::new();
        if endpoints.contains("\"tls/") {
            ours.push(("transport/link/tx/keep_alive", TLS_KEEP_ALIVE.to_string()));
        }
        if let Some(phase) = self.tolerant_phase {
            let close = (phase / 4).clamp(Duration::from_millis(500), Duration::from_secs(5));
            let lease = phase.clamp(Duration::from_secs(1), Duration::from_secs(10));
            ours.push((
                "transport/link/tx/queue/congestion_control/block/wait_before_close",
                close.as_micros().to_string(),
            ));
            ours.push(("transport/link/tx/lease", lease.as_millis().to_string()));
        }
        // A value the file left at Zenoh's default is fedaif's to choose.
        let defaults = ::zenoh::Config::default();
        for (key, value) in ours {
            if c.get_json(key).ok() == defaults.get_json(key).ok() {
                c.insert_json5(key, &value)
                    .map_err(bad(format!("setting {key} in the Zenoh configuration")))?;
            }
        }
        Ok(c)
    }
}

/// Refuse an endpoint that Zenoh cannot parse, and a TCP or UDP one without a
/// `HOST:PORT` address (which Zenoh would only refuse when it tries to connect).
fn check_endpoint(endpoint: &str) -> Result<(), TransportError> {
    let refuse = |why: String| TransportError::Zenoh {
        what: format!("the Zenoh endpoint {endpoint:?} (--zenoh-listen)"),
        reason: format!("{why}; an endpoint is PROTOCOL/HOST:PORT, such as tcp/127.0.0.1:7447"),
    };
    let parsed = endpoint
        .parse::<::zenoh::config::EndPoint>()
        .map_err(|e| refuse(e.to_string()))?;
    if matches!(parsed.protocol().as_str(), "tcp" | "udp") {
        let address = parsed.address().as_str();
        let port_ok = address
            .rsplit_once(':')
            .is_some_and(|(host, port)| !host.is_empty() && port.parse::<u16>().is_ok());
        if !port_ok {
            return Err(refuse(format!("{address:?} is not HOST:PORT")));
        }
    }
    Ok(())
}

/// A Zenoh error as a transport error, without the source location Zenoh appends to its
/// messages (" at /path/file.rs:86.").
fn zenoh_error(what: String, e: ::zenoh::Error) -> TransportError {
    let mut message = e.to_string();
    while let Some(at) = message.rfind(" at ") {
        let tail = message[at + 4..].trim_end_matches('.');
        let located = tail
            .rsplit_once(".rs:")
            .is_some_and(|(_, line)| !line.is_empty() && line.bytes().all(|b| b.is_ascii_digit()));
        if !located {
            break;
        }
        message.truncate(at);
    }
    TransportError::Zenoh { what, reason: message }
}

/// The key expression of `topic` in run `run` (such as `control/1` or `blocks/robot1`).
pub fn key(run: &str, topic: &str) -> String {
    format!("fedaif/{run}/{topic}")
}

/// The stream a sample on `topic` came from, by the last chunk of its key: `world` or
/// `robot<i>` on the blocks, `<i>` on the actions (robots of a team of `team`); any other
/// key is no party's ([`Origin::Observer`], refused by every receiver). Control comes
/// from the world, the only party that puts on a robot's control key.
pub fn origin_of(topic: Topic, chunk: &str, team: usize) -> Origin {
    let robot = |digits: &str| {
        digits
            .parse::<usize>()
            .ok()
            .filter(|i| *i < team && i.to_string() == digits)
    };
    let found = match topic {
        Topic::Control => Some(Origin::World(STREAM_ID)),
        Topic::Blocks if chunk == "world" => Some(Origin::World(STREAM_ID)),
        Topic::Blocks => chunk
            .strip_prefix("robot")
            .and_then(robot)
            .map(|i| Origin::Robot(i, STREAM_ID)),
        Topic::Actions => robot(chunk).map(|i| Origin::Robot(i, STREAM_ID)),
    };
    found.unwrap_or(Origin::Observer(usize::MAX, 0))
}

/// A received message: its topic, its stream and its bytes.
type Received = (Topic, Origin, Vec<u8>);

/// One endpoint (the world or a robot) of a team over Zenoh.
pub struct Zenoh {
    session: ::zenoh::Session,
    /// The world's: one control publisher per robot, index i for robot i.
    control: Vec<Publisher<'static>>,
    /// Publishers of the other topics.
    publishers: Vec<(Topic, Publisher<'static>)>,
    _subscribers: Vec<Subscriber<()>>,
    rx: Receiver<Received>,
    team: usize,
    /// Busy-poll budget of [`Transport::poll`] before it blocks.
    spin: Option<Duration>,
    /// What opened the endpoint, to open it again ([`Transport::reconnect`]).
    run: String,
    role: Role,
    options: ZenohOptions,
}

impl std::fmt::Debug for Zenoh {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Zenoh")
            .field("zid", &self.session.zid())
            .field("team", &self.team)
            .finish_non_exhaustive()
    }
}

impl Zenoh {
    /// Open the endpoint of `role` (the world or a robot) in the team `run` of `team`
    /// robots: open the session, declare the subscribers, then the publishers.
    pub fn open(run: &str, role: Role, team: usize, options: &ZenohOptions) -> Result<Self, TransportError> {
        install_stop_flag();
        if let Role::Tap(_) = role {
            return Err(TransportError::Zenoh {
                what: "opening a tap".into(),
                reason: "taps observe a team over iceoryx2 only".into(),
            });
        }
        if let Role::Robot(i) = role {
            if i >= team {
                return Err(TransportError::NoSuchRobot { robot: i, team });
            }
        }
        let config = options.zenoh_config(run, role)?;
        let session = open_session(config, options, run, role)?;
        let (tx, rx) = bounded(CAPACITY);
        let sub = |topic: Topic, name: &str| subscriber(&session, key(run, name), topic, team, tx.clone());
        let congestion = CongestionControl::Block;
        let publisher = |name: &str| -> Result<Publisher<'static>, TransportError> {
            let k = key(run, name);
            session
                .declare_publisher(k.clone())
                .congestion_control(congestion)
                .express(true)
                .allowed_destination(Locality::Remote)
                .wait()
                .map_err(|e| zenoh_error(format!("declaring the publisher on {k}"), e))
        };
        let (subscribers, publishers, control) = match role {
            Role::World => (
                vec![sub(Topic::Actions, "actions/*")?, sub(Topic::Blocks, "blocks/*")?],
                vec![(Topic::Blocks, publisher("blocks/world")?)],
                (0..team)
                    .map(|i| publisher(&format!("control/{i}")))
                    .collect::<Result<Vec<_>, _>>()?,
            ),
            Role::Robot(i) => (
                vec![
                    sub(Topic::Control, &format!("control/{i}"))?,
                    sub(Topic::Blocks, "blocks/*")?,
                ],
                vec![
                    (Topic::Actions, publisher(&format!("actions/{i}"))?),
                    (Topic::Blocks, publisher(&format!("blocks/robot{i}"))?),
                ],
                Vec::new(),
            ),
            Role::Tap(_) => unreachable!("refused above"),
        };
        Ok(Self {
            session,
            control,
            publishers,
            _subscribers: subscribers,
            rx,
            team,
            spin: None,
            run: run.to_string(),
            role,
            options: options.clone(),
        })
    }

    /// How [`Transport::poll`] waits: `None` (the default) blocks on the receive channel;
    /// `Some(d)` busy-polls it for up to `d` first (`Duration::MAX`: only busy-polls).
    pub fn set_spin(&mut self, spin: Option<Duration>) {
        self.spin = spin;
    }

    /// This endpoint's Zenoh session.
    pub fn session(&self) -> &::zenoh::Session {
        &self.session
    }

    fn deliver(&mut self, n: &mut usize, first: Received, on: &mut dyn FnMut(Topic, Origin, &[u8])) {
        on(first.0, first.1, &first.2);
        *n += 1;
        while let Ok((topic, origin, msg)) = self.rx.try_recv() {
            on(topic, origin, &msg);
            *n += 1;
        }
    }
}

/// Open a Zenoh session, waiting at most the connect timeout and [`OPEN_GRACE`].
fn open_session(
    config: ::zenoh::Config,
    options: &ZenohOptions,
    run: &str,
    role: Role,
) -> Result<::zenoh::Session, TransportError> {
    let limit = options.connect_timeout + OPEN_GRACE;
    let (tx, rx) = std::sync::mpsc::channel();
    // A session whose open outlives the limit is left to its thread; the process fails.
    std::thread::Builder::new()
        .name("zenoh-open".into())
        .spawn(move || {
            let _ = tx.send(::zenoh::open(config).wait());
        })
        .map_err(|e| TransportError::Zenoh {
            what: "starting the thread that opens the Zenoh session".into(),
            reason: e.to_string(),
        })?;
    let endpoint = options.world_endpoint(run);
    let whom = match (&role, &endpoint) {
        (Role::World, Some(e)) => format!("listening on {e}"),
        (_, Some(e)) => format!("reaching the world at {e}"),
        (_, None) => format!(
            "with {}",
            options
                .config
                .as_ref()
                .map_or_else(String::new, |p| p.display().to_string())
        ),
    };
    match rx.recv_timeout(limit) {
        Ok(Ok(s)) => Ok(s),
        Ok(Err(e)) => Err(zenoh_error(
            format!(
                "opening the Zenoh session {whom} (robots try for {:.1} s, the startup timeout){}",
                options.connect_timeout.as_secs_f64(),
                if matches!(role, Role::World) {
                    ""
                } else {
                    "; is the world running, and listening there?"
                }
            ),
            e,
        )),
        Err(_) => Err(TransportError::Zenoh {
            what: format!("opening the Zenoh session {whom}"),
            reason: format!("it did not open within {:.1} s", limit.as_secs_f64()),
        }),
    }
}

/// A subscriber on `key` that hands every sample, as `topic` from the stream its key
/// names ([`origin_of`]), to the endpoint's channel (waiting while the channel is full:
/// nothing is dropped).
fn subscriber(
    session: &::zenoh::Session,
    key: String,
    topic: Topic,
    team: usize,
    tx: Sender<Received>,
) -> Result<Subscriber<()>, TransportError> {
    session
        .declare_subscriber(key.clone())
        .callback(move |sample| {
            let k = sample.key_expr().as_str();
            let origin = origin_of(topic, k.rsplit('/').next().unwrap_or(k), team);
            // The endpoint is gone when the channel is closed: nothing left to deliver to.
            let _ = tx.send((topic, origin, sample.payload().to_bytes().into_owned()));
        })
        .wait()
        .map_err(|e| zenoh_error(format!("declaring the subscriber on {key}"), e))
}

/// Write a message of `len` bytes with `fill` and put it on `publisher`.
fn put(publisher: &Publisher<'static>, buf: &[u8]) -> Result<(), TransportError> {
    publisher
        .put(buf.to_vec())
        .wait()
        .map_err(|e| zenoh_error(format!("publishing on {}", publisher.key_expr()), e))
}

fn filled(len: usize, fill: &mut Fill<'_>) -> Result<Vec<u8>, TransportError> {
    let mut buf = vec![0u8; len];
    fill(&mut buf)?;
    Ok(buf)
}

impl Transport for Zenoh {
    /// On [`Topic::Control`] (the world's) the message goes to every robot, each on its key.
    fn publish(&mut self, topic: Topic, len: usize, fill: &mut Fill<'_>) -> Result<(), TransportError> {
        if topic == Topic::Control {
            let all: Vec<Addressee> = (0..self.team).map(Addressee::Robot).collect();
            return self.publish_to(topic, &all, len, fill);
        }
        let publisher = self
            .publishers
            .iter()
            .find(|(t, _)| *t == topic)
            .map(|(_, p)| p)
            .ok_or(TransportError::NotPublisher(topic))?;
        let buf = filled(len, fill)?;
        put(publisher, &buf)
    }

    /// On [`Topic::Control`] the message goes to the addressed robots alone, on their
    /// keys; robots outside the team are an error, before anything is sent. On the other
    /// topics, as [`Transport::publish`].
    fn publish_to(
        &mut self,
        topic: Topic,
        to: &[Addressee],
        len: usize,
        fill: &mut Fill<'_>,
    ) -> Result<(), TransportError> {
        if topic != Topic::Control {
            return self.publish(topic, len, fill);
        }
        if self.control.is_empty() {
            return Err(TransportError::NotPublisher(Topic::Control));
        }
        let team = self.team;
        if let Some(Addressee::Robot(i)) = to.iter().find(|a| matches!(a, Addressee::Robot(i) if *i >= team)) {
            return Err(TransportError::NoSuchRobot { robot: *i, team });
        }
        let buf = filled(len, fill)?;
        for i in 0..team {
            if to.contains(&Addressee::Robot(i)) {
                put(&self.control[i], &buf)?;
            }
        }
        Ok(())
    }

    fn poll_from(
        &mut self,
        timeout: Duration,
        on: &mut dyn FnMut(Topic, Origin, &[u8]),
    ) -> Result<usize, TransportError> {
        let check = || {
            if stop_requested() {
                Err(TransportError::Interrupted)
            } else {
                Ok(())
            }
        };
        check()?;
        let start = Instant::now();
        let deadline = start
            .checked_add(timeout)
            .unwrap_or(start + Duration::from_secs(86_400 * 365));
        let mut n = 0;
        if let Some(spin) = self.spin {
            let until = start.checked_add(spin).map_or(deadline, |u| u.min(deadline));
            let mut spins = 0u32;
            loop {
                match self.rx.try_recv() {
                    Ok(first) => {
                        self.deliver(&mut n, first, on);
                        return Ok(n);
                    }
                    Err(TryRecvError::Disconnected) => return Err(TransportError::Closed),
                    Err(TryRecvError::Empty) => {}
                }
                if Instant::now() >= until {
                    break;
                }
                spins = spins.wrapping_add(1);
                if spins % 1024 == 0 {
                    check()?;
                }
                std::hint::spin_loop();
            }
        }
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.rx.recv_timeout(left.min(SIGNAL_CHECK)) {
                Ok(first) => {
                    self.deliver(&mut n, first, on);
                    return Ok(n);
                }
                Err(RecvTimeoutError::Disconnected) => return Err(TransportError::Closed),
                Err(RecvTimeoutError::Timeout) => {
                    check()?;
                    if Instant::now() >= deadline {
                        return Ok(0);
                    }
                }
            }
        }
    }

    /// Every stream's id (see the module's docs).
    fn block_publisher(&self) -> Option<u128> {
        Some(STREAM_ID)
    }

    /// A new session with new declarations; the old one is closed on a thread of its own
    /// (closing waits for links that may be stuck).
    fn reconnect(&mut self) -> Result<(), TransportError> {
        let mut fresh = Self::open(&self.run, self.role, self.team, &self.options)?;
        fresh.spin = self.spin;
        let old = std::mem::replace(self, fresh);
        let _ = std::thread::Builder::new()
            .name("zenoh-close".into())
            .spawn(move || drop(old));
        Ok(())
    }
}
