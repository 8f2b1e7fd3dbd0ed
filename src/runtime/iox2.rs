//! The iceoryx2 transport: shared-memory publish-subscribe between the world and robot
//! processes on one host, with no broker or daemon.
//!
//! - **Services** (all `[u8]` slice payloads, so one service carries a 7-byte and an
//!   18 kB block alike; samples start 8-aligned): `fedaif/<run>/control/<i>` (world →
//!   robot i), `fedaif/<run>/actions/<i>` (robot i → world), and one block stream per party,
//!   `fedaif/<run>/blocks/world`, `.../blocks/robot<i>`, `.../blocks/tap<k>`, each read by
//!   the world and the robots, and the world's observer stream `fedaif/<run>/observe`
//!   ([`OBSERVE`]), the only one taps read. The run identifier keeps two teams on one
//!   host apart.
//! - **One publisher per stream**: a block stream and a robot's actions stream admit one
//!   publisher, its owner's, so no other process can publish on a robot's streams while
//!   that robot runs ([`TransportError::PublisherTaken`] names the holder). Every
//!   received block and action carries its [`Origin`]: the stream's party and the
//!   publisher's `UniquePublisherId`, which receivers check against the publisher the
//!   world admitted (a robot's Hello names its block publisher and arrives on its
//!   actions stream; the world's Roster messages announce the block publishers).
//! - **Zero copy**: a message is written once, in place, into a loaned sample, and read in
//!   place from the received sample.
//! - **Wake-ups**: every endpoint owns a doorbell event service `fedaif/<run>/bell/<name>`
//!   and blocks on its listener; a publisher rings the bells of the endpoints the message
//!   is for (every subscriber of the topic, or only the addressees given to
//!   [`Transport::publish_to`]), so an idle process uses no CPU. Opt-in
//!   ([`Iox2::set_spin`]): busy-poll the subscribers for a bounded time before blocking
//!   (spin-then-block), or only busy-poll.
//! - **Nothing is dropped silently**: a subscriber holds [`BUFFER`] samples from each
//!   publisher, safe overflow is off, and a publisher that cannot deliver for [`DELIVERY_TIMEOUT`]
//!   (a peer stopped reading) fails with an error instead of overwriting. A tolerant
//!   team ([`OnFull::Skip`]) instead gives up on that one subscriber after
//!   [`SKIP_AFTER`] and delivers to the others: the stalled peer has lost the message
//!   and repairs it, or rejoins, once it reads again.
//! - **Observers cannot hold a team up**: the world copies every block it reads (and its
//!   own) onto the observer stream while an observer is connected; that stream has safe
//!   overflow on, so an observer that falls behind (or is stopped) loses its oldest
//!   samples, counted from the sequence numbers ([`Observer`], `fedaif tap`,
//!   `scripts/tap.py`), and no publisher of the team ever waits for it.
//! - **Sizing** ([`Sizing`]): services are sized for the team (publishers, subscribers,
//!   nodes), with room for [`EXTRA_TAPS`] observers; a team's publishers preallocate one fixed segment whose
//!   samples hold the testbed's largest block (or control message), so the shared memory
//!   of a team grows as n² (the formula is in `docs/wire-format.md`, "Reading a live
//!   team"), not with iceoryx2's 255 segments of a growing publisher.
//! - **Files**: every node uses the prefix [`PREFIX`] under iceoryx2's default root; dead
//!   nodes left by a crash are cleaned by the next launcher or world ([`cleanup_dead_nodes`]).

use std::time::{Duration, Instant};

use iceoryx2::identifiers::UniqueNodeId;
use iceoryx2::node::NodeView;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::{BackpressureAction, BackpressureInfo};
use iceoryx2::prelude::*;

use super::transport::{Addressee, Fill, Origin, Topic, Transport, TransportError};

/// The file prefix of every fedaif node and service.
pub const PREFIX: &[u8] = b"fedaif_";
/// Samples a subscriber can hold from each of its publishers before that publisher
/// waits for it. A robot publishes at most four blocks a round (two anticipated, two
/// realized) and one snapshot an episode, and no party runs more than a round ahead of
/// another, so a strict team never fills it; a tolerant team's bursts of repairs may,
/// and then skip the full subscriber, which repairs in its turn.
pub const BUFFER: usize = 64;
/// How long a publisher waits for a full subscriber before it reports an error.
pub const DELIVERY_TIMEOUT: Duration = Duration::from_secs(2);
/// How long a tolerant publisher waits for a full subscriber before it skips it.
pub const SKIP_AFTER: Duration = Duration::from_millis(10);

/// What a publisher does when a subscriber's buffer stays full.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OnFull {
    /// Fail the publish after [`DELIVERY_TIMEOUT`] (strict teams: nothing is lost silently).
    Fail,
    /// Skip that subscriber after [`SKIP_AFTER`], deliver to the rest (tolerant teams).
    Skip,
}

/// Observers (taps) a team admits: subscribers of its [observer stream](OBSERVE), and
/// block streams of their own (`blocks/tap<k>`, which the team reads and refuses).
pub const EXTRA_TAPS: usize = 4;

/// The observer stream's name within a run: `fedaif/<run>/observe`. The world publishes
/// on it a copy of every block it reads (and of its own), each after an
/// [`OBSERVED_HEADER`]; taps subscribe to it and to nothing else of the team's blocks.
/// Safe overflow is on: an observer that falls behind loses its oldest samples (it counts
/// them from the gaps in the sequence numbers) and never holds up the world, which
/// copies only while an observer is connected.
pub const OBSERVE: &str = "observe";
/// Bytes before the block in a sample of the observer stream: `seq u64` (the world's
/// count of samples it put on the stream, from 0), `len u32` (the block's bytes),
/// `stream u16` (whose block stream it came from: 0 the world's own, 1 + i robot i's,
/// `0x8000 + k` tap k's), `0u16`, `publisher u128` (the id of the publisher it came
/// from), all little-endian.
pub const OBSERVED_HEADER: usize = 32;
/// Samples an observer's subscriber holds before the oldest is overwritten.
pub const OBSERVER_BUFFER: usize = BUFFER;

/// How a team's services and publishers are sized. Every party of a team must use the
/// same `team` (the services' capacities); the sample sizes are each publisher's own.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Sizing {
    /// Robots in the team.
    pub team: usize,
    /// The largest block this endpoint publishes, in bytes: its block publisher
    /// preallocates one segment of samples this large (a larger loan is an error).
    /// `None`: start at 256 bytes and grow by powers of two (iceoryx2 then keeps up to
    /// 255 segments' bookkeeping per connection: for small teams and benchmarks only).
    pub max_block: Option<usize>,
    /// The largest control or action message this endpoint publishes, in bytes (`None`:
    /// grow on demand, as for blocks).
    pub max_control: Option<usize>,
}

impl Sizing {
    /// A team of `team` robots whose publishers grow on demand.
    pub fn team(team: usize) -> Self {
        Self {
            team,
            max_block: None,
            max_control: None,
        }
    }

    /// Nodes that may open a service of the team: the world, the robots, a restarted
    /// robot whose predecessor is not yet cleaned up, and the taps.
    pub fn nodes(&self) -> usize {
        self.team + 2 + EXTRA_TAPS
    }

    /// Subscribers every block stream admits: the world, the robots, and one more for a
    /// robot whose dead predecessor is not yet cleaned up. Taps do not read the block
    /// streams: they read the world's [observer stream](OBSERVE).
    pub fn block_ports(&self) -> usize {
        self.team + 2
    }

    /// An upper estimate of the bytes of shared memory the team's services occupy when
    /// every party is connected (the formula of `docs/wire-format.md`; pages of 4 KiB).
    pub fn footprint(&self) -> u64 {
        let page = |b: u64| b.div_ceil(4096) * 4096;
        let n = self.team as u64;
        let ports = self.block_ports() as u64;
        let buf = BUFFER as u64;
        // Samples one publisher preallocates: max_subscribers · (buffer + 2 borrowed) + 2 loaned.
        let samples = |subs: u64| subs * (buf + 2) + 2;
        // A sample: the payload rounded up to 8, and iceoryx2's per-sample header (≤ 64 B).
        let sample = |len: Option<usize>| (len.unwrap_or(256) as u64).div_ceil(8) * 8 + 64;
        // A connection: one used-chunk flag per sample and two index queues of the buffer.
        let connection = |subs: u64| page(samples(subs) + 16 * (buf + 3) + 256);
        let blocks = (n + 1) * (page(samples(ports) * sample(self.max_block)) + (n + 1) * connection(ports));
        let ctl_subs = 1 + EXTRA_TAPS as u64;
        let control = n * (page(samples(ctl_subs) * sample(self.max_control)) + connection(ctl_subs));
        let actions = n * (page(samples(ctl_subs) * sample(self.max_control)) + connection(ctl_subs));
        let taps = EXTRA_TAPS as u64;
        let observed = page(samples(taps) * sample(self.max_block.map(|b| b + OBSERVED_HEADER))) + connection(taps);
        blocks + control + actions + observed
    }
}

/// Which party an endpoint is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// The world server.
    World,
    /// Robot `i`.
    Robot(usize),
    /// An observer of the team's blocks (a tap), which may also publish blocks (tests
    /// use it to inject hostile ones). Observer `k` of [`EXTRA_TAPS`].
    Tap(usize),
}

impl Role {
    fn bell(self) -> String {
        match self {
            Self::World => "world".into(),
            Self::Robot(i) => format!("r{i}"),
            Self::Tap(k) => format!("tap{k}"),
        }
    }
}

/// Set, and never cleared, by SIGINT or SIGTERM once an endpoint has been opened.
/// iceoryx2 remembers only the last signal it caught, so a termination request followed
/// by another signal (SIGCONT after SIGTERM, say) while the process computes would be
/// lost until the next phase timeout; this flag keeps it.
static STOP: std::sync::OnceLock<std::sync::Arc<std::sync::atomic::AtomicBool>> = std::sync::OnceLock::new();

/// Register the sticky termination flag (once per process). signal-hook chains the
/// handler that was there before (iceoryx2's), so both see every signal.
pub(crate) fn install_stop_flag() {
    STOP.get_or_init(|| {
        let flag = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
            if let Err(e) = signal_hook::flag::register(sig, std::sync::Arc::clone(&flag)) {
                tracing::warn!("cannot keep termination requests ({e}); relying on iceoryx2's signal handling");
            }
        }
        flag
    });
}

/// Whether SIGINT or SIGTERM has arrived since an endpoint was opened.
pub fn stop_requested() -> bool {
    STOP.get().is_some_and(|f| f.load(std::sync::atomic::Ordering::SeqCst))
}

/// The iceoryx2 configuration fedaif uses (default root, fedaif prefix). The first call
/// also makes it iceoryx2's global configuration ([`install_global_config`]).
pub fn config() -> Config {
    install_global_config();
    fedaif_config()
}

/// Make fedaif's configuration iceoryx2's global one, once per process. iceoryx2 falls
/// back on the global configuration where it has no other, notably to clean up a dead
/// node whose details file is gone (a process killed while its node was removed): with
/// the default (prefix `iox2_`) it would look for the wrong files, never remove the
/// node, and warn "No config file was loaded" in every process. iceoryx2 takes a global
/// configuration only from a file, so this writes one into the temporary directory,
/// named by a hash of its contents (a file already there is the same), and loads it.
pub fn install_global_config() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let installed = (|| -> Option<()> {
            let text = toml::to_string(&fedaif_config()).ok()?;
            let hash = text.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
                (h ^ u64::from(b)).wrapping_mul(0x100_0000_01b3)
            });
            let path = std::env::temp_dir().join(format!("fedaif-iceoryx2-{hash:016x}.toml"));
            if std::fs::read_to_string(&path).ok().as_deref() != Some(text.as_str()) {
                let tmp = path.with_extension(format!("{}.tmp", std::process::id()));
                std::fs::write(&tmp, &text).ok()?;
                std::fs::rename(&tmp, &path).ok()?;
            }
            use std::os::unix::ffi::OsStrExt;
            let file = FilePath::new(path.as_os_str().as_bytes()).ok()?;
            Config::setup_global_config_from_file(&file).ok().map(|_| ())
        })();
        if installed.is_none() {
            tracing::debug!("iceoryx2's global configuration is its default (fedaif's could not be installed)");
        }
    });
}

fn fedaif_config() -> Config {
    let mut c = Config::default();
    c.global.prefix = FileName::new(PREFIX).expect("a valid file prefix");
    // Dead nodes are cleaned by one process at a time ([`cleanup_dead_nodes`], called by
    // the launcher before it starts a team and by the world when it starts): several
    // processes of a starting team cleaning the same dead node at once race, and can
    // leave a half-removed node behind.
    c.global.node.cleanup_dead_nodes_on_creation = false;
    c.global.service.cleanup_dead_nodes_on_open = false;
    c
}

fn io<E: std::error::Error + Send + Sync + 'static>(what: &'static str) -> impl FnOnce(E) -> TransportError {
    move |e| TransportError::Iceoryx2 {
        what,
        source: Box::new(e),
    }
}

/// Wait until the doorbell `listener` has a ring to read or `timeout` has passed, to the
/// microsecond. (iceoryx2's `Listener::timed_wait` sets the socket's receive timeout,
/// which the kernel rounds to its clock ticks: a wait of 0.2 ms took 8 ms here, so every
/// short wait of a tolerant robot cost a whole tick or two.) `ppoll` on the listener's
/// descriptor sleeps on a high-resolution timer instead. The ring is left for the
/// caller's `try_wait` to consume. A signal ends the wait early (the caller checks it).
fn wait_readable(listener: &Listener<ipc::Service>, timeout: Duration) -> Result<(), TransportError> {
    use rustix::event::{PollFd, PollFlags, Timespec, poll};
    // SAFETY: the descriptor belongs to `listener`, which outlives this call, and it is
    // only polled here, never closed or read.
    let fd = unsafe { std::os::fd::BorrowedFd::borrow_raw(listener.file_descriptor().native_handle()) };
    let mut fds = [PollFd::new(&fd, PollFlags::IN)];
    let ts = Timespec {
        tv_sec: timeout.as_secs() as i64,
        tv_nsec: i64::from(timeout.subsec_nanos()),
    };
    match poll(&mut fds, Some(&ts)) {
        Ok(_) | Err(rustix::io::Errno::INTR) => Ok(()),
        Err(e) => Err(io("waiting on the doorbell")(std::io::Error::from(e))),
    }
}

/// Remove what crashed fedaif processes left behind (dead nodes and their services).
/// Returns the number of dead nodes cleaned.
pub fn cleanup_dead_nodes() -> Result<usize, TransportError> {
    let cfg = config();
    let mut cleaned = 0;
    let mut failure = None;
    Node::<ipc::Service>::list(&cfg, |state| {
        if let NodeState::Dead(view) = state {
            match view.try_remove_stale_resources() {
                Ok(_) => cleaned += 1,
                // Another process cleaned it first: nothing left to do.
                Err(iceoryx2::node::NodeCleanupFailure::ResourcesAlreadyCleanedUp) => {}
                Err(e) => failure = Some(e),
            }
        }
        CallbackProgression::Continue
    })
    .map_err(io("listing iceoryx2 nodes"))?;
    match failure {
        Some(f) => Err(TransportError::Cleanup(f)),
        None => Ok(cleaned),
    }
}

type Pub = Publisher<ipc::Service, [u8], ()>;
type Sub = Subscriber<ipc::Service, [u8], ()>;
type Factory = iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, [u8], ()>;
/// Written by a publisher's backpressure handler: the id of the subscriber port whose
/// full buffer made it give up.
type Stall = std::sync::Arc<std::sync::Mutex<Option<u128>>>;

/// Open (or create) the publish-subscribe service `fedaif/<run>/<topic>`.
fn pubsub(
    node: &Node<ipc::Service>,
    run: &str,
    topic: &str,
    publishers: usize,
    subscribers: usize,
    nodes: usize,
) -> Result<Factory, TransportError> {
    let sname = format!("fedaif/{run}/{topic}");
    node.service_builder(&ServiceName::new(&sname).map_err(io("service name"))?)
        .publish_subscribe::<[u8]>()
        // No payload alignment beyond u8's: iceoryx2 pads every element of a slice to the
        // payload alignment (8 would reserve 8 bytes per byte). Samples start 8-aligned
        // all the same (after iceoryx2's 8-aligned header), and readers never assume it.
        .max_publishers(publishers)
        .max_subscribers(subscribers)
        .max_nodes(nodes)
        .subscriber_max_buffer_size(BUFFER)
        .history_size(0)
        .enable_safe_overflow(false)
        .open_or_create()
        .map_err(io("opening a publish-subscribe service"))
}

/// Open (or create) the observer stream `fedaif/<run>/observe`: one publisher (the
/// world's), [`EXTRA_TAPS`] subscribers, safe overflow on.
fn observe_service(node: &Node<ipc::Service>, run: &str, nodes: usize) -> Result<Factory, TransportError> {
    let sname = format!("fedaif/{run}/{OBSERVE}");
    node.service_builder(&ServiceName::new(&sname).map_err(io("service name"))?)
        .publish_subscribe::<[u8]>()
        .max_publishers(1)
        .max_subscribers(EXTRA_TAPS)
        .max_nodes(nodes)
        .subscriber_max_buffer_size(OBSERVER_BUFFER)
        .history_size(0)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(io("opening the observer stream"))
}

/// A publisher on `svc` with the given behaviour towards a subscriber that stops reading.
/// Its samples hold `max_len` bytes (one preallocated segment), or grow from 256 bytes by
/// powers of two when `None`.
fn publisher(svc: &Factory, on_full: OnFull, max_len: Option<usize>, stall: &Stall) -> Result<Pub, TransportError> {
    try_publisher(svc, on_full, max_len, stall).map_err(io("creating a publisher"))
}

/// [`publisher`], with iceoryx2's own error.
fn try_publisher(
    svc: &Factory,
    on_full: OnFull,
    max_len: Option<usize>,
    stall: &Stall,
) -> Result<Pub, PublisherCreateError> {
    let stall = stall.clone();
    let (len, strategy) = match max_len {
        Some(len) => (len.max(8), AllocationStrategy::Static),
        None => (256, AllocationStrategy::PowerOfTwo),
    };
    svc.publisher_builder()
        .initial_max_slice_len(len)
        .allocation_strategy(strategy)
        .set_backpressure_handler(move |i: &BackpressureInfo| match on_full {
            OnFull::Fail if i.elapsed_time > DELIVERY_TIMEOUT => {
                // Remembered so that the failed publish can name the reader.
                if let Ok(mut s) = stall.lock() {
                    *s = Some(i.receiver_port_id);
                }
                BackpressureAction::DiscardDataAndFail
            }
            OnFull::Skip if i.elapsed_time > SKIP_AFTER => BackpressureAction::DiscardData,
            _ => BackpressureAction::Retry,
        })
        .create()
}

/// The one publisher of one of `party`'s streams (its blocks, a robot's actions). If
/// another port holds the stream's only
/// slot, it is either a dead predecessor (a restarted robot: removed with the dead nodes,
/// then the slot is free) or a live process, which is named in the error after
/// [`PUBLISHER_SLOT_WAIT`]: no second publisher can speak for a party.
fn owned_publisher(
    svc: &Factory,
    party: Party,
    on_full: OnFull,
    max_len: Option<usize>,
    stall: &Stall,
) -> Result<Pub, TransportError> {
    let deadline = Instant::now() + PUBLISHER_SLOT_WAIT;
    loop {
        match try_publisher(svc, on_full, max_len, stall) {
            Ok(p) => return Ok(p),
            Err(PublisherCreateError::ExceedsMaxSupportedPublishers) if Instant::now() < deadline => {
                // Another process cleaning the same dead node at once is harmless here:
                // an already-cleaned node is skipped.
                let _ = cleanup_dead_nodes();
                std::thread::sleep(Duration::from_millis(20));
            }
            Err(PublisherCreateError::ExceedsMaxSupportedPublishers) => {
                let mut holders = Vec::new();
                svc.dynamic_config().list_publishers(|d| {
                    holders.push(d.node_id);
                    CallbackProgression::Continue
                });
                let holder = holders
                    .first()
                    .and_then(node_label)
                    .unwrap_or_else(|| "a process that is no longer alive".into());
                return Err(TransportError::PublisherTaken {
                    service: svc.name().as_str().to_string(),
                    party: match party {
                        Party::World => "the world".into(),
                        Party::Robot(i) => format!("robot {i}"),
                        Party::Tap(k) => format!("tap {k}"),
                    },
                    holder,
                });
            }
            Err(e) => return Err(io("creating a publisher")(e)),
        }
    }
}

/// `node "<name>" (pid <pid>)` of the live node `id`, if there is one.
fn node_label(id: &UniqueNodeId) -> Option<String> {
    let mut node = None;
    let _ = Node::<ipc::Service>::list(&config(), |state| {
        if let NodeState::Alive(view) = &state {
            if view.id() == id {
                node = view
                    .details()
                    .as_ref()
                    .map(|d| format!("node \"{}\" (pid {})", d.name().as_str(), d.process_id().value()));
                return CallbackProgression::Stop;
            }
        }
        CallbackProgression::Continue
    });
    node
}

/// Open (or create) the doorbell event service `fedaif/<run>/bell/<who>`.
fn bell(
    node: &Node<ipc::Service>,
    run: &str,
    who: &str,
    team: usize,
    nodes: usize,
) -> Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>, TransportError> {
    let sname = format!("fedaif/{run}/bell/{who}");
    node.service_builder(&ServiceName::new(&sname).map_err(io("service name"))?)
        .event()
        .max_notifiers(team + 2 + EXTRA_TAPS)
        .max_listeners(1)
        .max_nodes(nodes)
        .open_or_create()
        .map_err(io("opening a doorbell service"))
}

/// A stream an endpoint subscribes to: what it carries and whose it is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Stream {
    /// The world's control stream to this robot.
    Control,
    /// Robot i's actions (and Hellos, reports) to the world.
    Actions(usize),
    /// A party's block stream.
    Blocks(Party),
    /// The world's observer stream (taps only): copies of blocks, after a header.
    Observe,
}

/// Whose block stream: every party publishes its blocks on a service of its own.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Party {
    World,
    Robot(usize),
    Tap(usize),
}

impl Party {
    /// The service name's last part: `world`, `robot<i>`, `tap<k>`.
    fn stream(self) -> String {
        match self {
            Party::World => "blocks/world".into(),
            Party::Robot(i) => format!("blocks/robot{i}"),
            Party::Tap(k) => format!("blocks/tap{k}"),
        }
    }

    fn of(role: Role) -> Self {
        match role {
            Role::World => Party::World,
            Role::Robot(i) => Party::Robot(i),
            Role::Tap(k) => Party::Tap(k),
        }
    }
}

impl Stream {
    fn topic(self) -> Topic {
        match self {
            Stream::Control => Topic::Control,
            Stream::Actions(_) => Topic::Actions,
            Stream::Blocks(_) | Stream::Observe => Topic::Blocks,
        }
    }

    /// The origin of a sample of this stream from publisher `id`.
    fn origin(self, id: u128) -> Origin {
        match self {
            Stream::Control | Stream::Observe => Origin::Unchecked,
            Stream::Actions(i) => Origin::Robot(i, id),
            Stream::Blocks(Party::World) => Origin::World(id),
            Stream::Blocks(Party::Robot(i)) => Origin::Robot(i, id),
            Stream::Blocks(Party::Tap(k)) => Origin::Observer(k, id),
        }
    }
}

/// The block streams endpoint `role` reads: every party's but its own (a tap reads
/// none: it reads the observer stream).
fn block_sources(role: Role, team: usize) -> Vec<Party> {
    if matches!(role, Role::Tap(_)) {
        return Vec::new();
    }
    let me = Party::of(role);
    std::iter::once(Party::World)
        .chain((0..team).map(Party::Robot))
        .chain((0..EXTRA_TAPS).map(Party::Tap))
        .filter(|p| *p != me)
        .collect()
}

impl Party {
    /// The `stream` field of an [`OBSERVED_HEADER`].
    fn code(self) -> u16 {
        match self {
            Party::World => 0,
            Party::Robot(i) => 1 + i as u16,
            Party::Tap(k) => 0x8000 | k as u16,
        }
    }
}

/// The world's side of the observer stream: a copy of every block it reads or publishes,
/// while an observer is connected.
struct Mirror {
    service: Factory,
    publisher: Pub,
    /// Samples put on the stream so far (the next one's `seq`).
    seq: u64,
    /// Blocks too large for the stream's samples (from a tap's publisher, which is not
    /// sized by the team): not copied.
    oversized: u64,
}

impl Mirror {
    /// Whether an observer is connected (otherwise nothing is copied).
    fn wanted(&self) -> bool {
        self.service.dynamic_config().number_of_subscribers() > 0
    }

    /// Put a copy of `block`, read from `party`'s stream and publisher `id`, on the
    /// observer stream. Never fails and never waits: the stream overwrites the oldest
    /// sample of an observer that fell behind.
    fn copy(&mut self, party: Party, id: u128, block: &[u8]) {
        if !self.wanted() {
            return;
        }
        let Ok(mut sample) = self.publisher.loan_slice(OBSERVED_HEADER + block.len()) else {
            self.oversized += 1;
            return;
        };
        let b = sample.payload_mut();
        b[0..8].copy_from_slice(&self.seq.to_le_bytes());
        b[8..12].copy_from_slice(&(block.len() as u32).to_le_bytes());
        b[12..14].copy_from_slice(&party.code().to_le_bytes());
        b[14..16].fill(0);
        b[16..32].copy_from_slice(&id.to_le_bytes());
        b[OBSERVED_HEADER..].copy_from_slice(block);
        match sample.send() {
            Ok(_) => self.seq += 1,
            Err(e) => tracing::debug!("a copy for the observers was not sent: {e:?}"),
        }
    }
}

/// An observer's side of the observer stream: the blocks in order, and how many it lost.
#[derive(Debug, Default)]
struct Watching {
    /// The `seq` expected next.
    next: Option<u64>,
    /// Samples lost to the overflow (gaps in `seq`).
    lost: u64,
    /// Samples too short for their header or their length.
    malformed: u64,
    /// This observer's own block stream (its copies are skipped).
    own: Option<u16>,
}

impl Watching {
    /// The origin and the block of one sample of the observer stream, or `None` for a
    /// malformed sample or a copy of this observer's own block. Counts the samples lost
    /// before it.
    fn take<'a>(&mut self, sample: &'a [u8]) -> Option<(Origin, &'a [u8])> {
        let Some(head) = sample.get(..OBSERVED_HEADER) else {
            self.malformed += 1;
            return None;
        };
        let word = |r: std::ops::Range<usize>| head[r].iter().rev().fold(0u128, |a, &b| a << 8 | u128::from(b));
        let (seq, len, stream, id) = (
            word(0..8) as u64,
            word(8..12) as usize,
            word(12..14) as u16,
            word(16..32),
        );
        if let Some(next) = self.next {
            self.lost += seq.saturating_sub(next);
        }
        self.next = Some(seq.wrapping_add(1));
        let Some(block) = sample.get(OBSERVED_HEADER..OBSERVED_HEADER + len) else {
            self.malformed += 1;
            return None;
        };
        if Some(stream) == self.own {
            return None;
        }
        let origin = match stream {
            0 => Origin::World(id),
            s if s & 0x8000 != 0 => Origin::Observer(usize::from(s & 0x7fff), id),
            s => Origin::Robot(usize::from(s - 1), id),
        };
        Some((origin, block))
    }
}

/// One endpoint (the world or a robot) of a team over iceoryx2.
pub struct Iox2 {
    node: Node<ipc::Service>,
    services: Vec<(Topic, Factory)>,
    /// The service of this endpoint's own block stream.
    own_blocks: Factory,
    publishers: Vec<(Topic, Pub)>,
    /// The world's: one control publisher per robot, index i for robot i.
    control_publishers: Vec<Pub>,
    subscribers: Vec<(Stream, Sub)>,
    listener: Listener<ipc::Service>,
    /// Doorbells: index 0 the world's, index 1 + i robot i's.
    bells: Vec<Notifier<ipc::Service>>,
    team: usize,
    /// Busy-poll budget of [`Transport::poll`] before it blocks on the doorbell.
    spin: Option<Duration>,
    /// Spinning passes over the subscribers so far, across polls: they set when the taps'
    /// streams are read ([`TAP_POLL_EVERY`]) and when a spinning poll checks for signals.
    passes: u32,
    /// This endpoint's own doorbell (index into `bells`), which it never rings.
    own_bell: Option<usize>,
    /// The subscriber port whose full buffer last made a publish fail.
    stall: Stall,
    /// The world's: copies of the blocks for observers.
    mirror: Option<Mirror>,
    /// A tap's: its place in the observer stream.
    watching: Watching,
    /// A block this world published, kept for the observers while one is connected.
    stash: Vec<u8>,
}

impl std::fmt::Debug for Iox2 {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Iox2").field("team", &self.team).finish_non_exhaustive()
    }
}

/// How long a robot whose block service still has a publisher waits for it to go (a
/// dead predecessor being cleaned up) before it reports who holds it.
pub const PUBLISHER_SLOT_WAIT: Duration = Duration::from_secs(2);

impl Iox2 {
    /// Open the endpoint of `role` in the team `run` of `team` robots: create or open the
    /// services, the endpoint's publishers, subscribers and doorbell.
    pub fn open(run: &str, role: Role, team: usize) -> Result<Self, TransportError> {
        Self::open_with(run, role, team, OnFull::Fail)
    }

    /// [`Iox2::open`] with the given behavior towards a subscriber that stops reading.
    pub fn open_with(run: &str, role: Role, team: usize, on_full: OnFull) -> Result<Self, TransportError> {
        Self::open_sized(run, role, Sizing::team(team), on_full)
    }

    /// [`Iox2::open_with`] with publishers sized by `sizing` (the world and the robots
    /// size theirs from the team specification: see [`Sizing`]).
    pub fn open_sized(run: &str, role: Role, sizing: Sizing, on_full: OnFull) -> Result<Self, TransportError> {
        let team = sizing.team;
        let cfg = config();
        let name = match role {
            Role::World => format!("fedaif-world-{run}"),
            Role::Robot(i) => format!("fedaif-robot{i}-{run}"),
            Role::Tap(k) => format!("fedaif-tap{k}-{run}"),
        };
        let node = NodeBuilder::new()
            .name(&NodeName::new(&name).map_err(io("node name"))?)
            .config(&cfg)
            .create::<ipc::Service>()
            .map_err(io("creating the iceoryx2 node"))?;
        // Install iceoryx2's SIGINT/SIGTERM handler now, so a signal is seen by `poll`,
        // and fedaif's sticky flag beside it.
        let _ = node.wait(Duration::ZERO);
        install_stop_flag();
        let nodes = sizing.nodes();
        let service = |topic: &str, publishers: usize, subscribers: usize| {
            pubsub(&node, run, topic, publishers, subscribers, nodes)
        };
        // One control stream per robot: the world's messages to a robot reach it alone.
        let control: Vec<Factory> = match role {
            Role::World => (0..team)
                .map(|i| service(&format!("control/{i}"), 1, 1 + EXTRA_TAPS))
                .collect::<Result<_, _>>()?,
            Role::Robot(i) => vec![service(&format!("control/{i}"), 1, 1 + EXTRA_TAPS)?],
            Role::Tap(_) => Vec::new(),
        };
        // One actions stream per robot, with room for one publisher: the robot's.
        let actions: Vec<(usize, Factory)> = match role {
            Role::World => (0..team)
                .map(|i| Ok((i, service(&format!("actions/{i}"), 1, 1 + EXTRA_TAPS)?)))
                .collect::<Result<_, TransportError>>()?,
            Role::Robot(i) => vec![(i, service(&format!("actions/{i}"), 1, 1 + EXTRA_TAPS)?)],
            Role::Tap(_) => Vec::new(),
        };
        // One block stream per party, with room for one publisher: its owner's.
        let block_service = |p: Party| service(&p.stream(), 1, sizing.block_ports());
        let me = Party::of(role);
        let own_blocks = block_service(me)?;
        let sources: Vec<(Party, Factory)> = block_sources(role, team)
            .into_iter()
            .map(|p| Ok((p, block_service(p)?)))
            .collect::<Result<_, TransportError>>()?;
        let stall = Stall::default();
        let block_publisher = owned_publisher(&own_blocks, me, on_full, sizing.max_block, &stall)?;
        let control_publisher = |svc: &Factory| publisher(svc, on_full, sizing.max_control, &stall);
        // Subscribers carry the endpoint's name, so that a publisher that finds one stalled
        // can say whose it is.
        let port = PortName::new(&role.bell()).map_err(io("port name"))?;
        let subscriber = |svc: &Factory| {
            svc.subscriber_builder()
                .name(&port)
                .create()
                .map_err(io("creating a subscriber"))
        };
        let mut publishers = vec![(Topic::Blocks, block_publisher)];
        let mut subscribers = Vec::new();
        let mirror = match role {
            Role::World => {
                let service = observe_service(&node, run, nodes)?;
                let len = sizing.max_block.map(|b| b + OBSERVED_HEADER);
                let publisher = owned_publisher(&service, Party::World, OnFull::Skip, len, &stall)?;
                Some(Mirror {
                    service,
                    publisher,
                    seq: 0,
                    oversized: 0,
                })
            }
            Role::Tap(_) => {
                subscribers.push((Stream::Observe, subscriber(&observe_service(&node, run, nodes)?)?));
                None
            }
            Role::Robot(_) => None,
        };
        if let Role::Robot(i) = role {
            let acts = owned_publisher(&actions[0].1, Party::Robot(i), on_full, sizing.max_control, &stall)?;
            publishers.push((Topic::Actions, acts));
            subscribers.push((Stream::Control, subscriber(&control[0])?));
        }
        for (p, svc) in &sources {
            subscribers.push((Stream::Blocks(*p), subscriber(svc)?));
        }
        // The world's subscribers to the robots' actions last: a robot says Hello as soon
        // as it can, and this endpoint reads nothing until it is open.
        if role == Role::World {
            for (i, svc) in &actions {
                subscribers.push((Stream::Actions(*i), subscriber(svc)?));
            }
        }
        let bell_service = |who: &str| bell(&node, run, who, team, nodes);
        let control_publishers = match role {
            Role::World => control.iter().map(control_publisher).collect::<Result<Vec<_>, _>>()?,
            _ => Vec::new(),
        };
        let listener = bell_service(&role.bell())?
            .listener_builder()
            .create()
            .map_err(io("creating the doorbell listener"))?;
        let mut bells = Vec::with_capacity(team + 1);
        for who in std::iter::once(Role::World).chain((0..team).map(Role::Robot)) {
            bells.push(
                bell_service(&who.bell())?
                    .notifier_builder()
                    .create()
                    .map_err(io("creating a doorbell notifier"))?,
            );
        }
        Ok(Self {
            node,
            services: control
                .into_iter()
                .map(|c| (Topic::Control, c))
                .chain(actions.into_iter().map(|(_, f)| (Topic::Actions, f)))
                .chain(sources.into_iter().map(|(_, f)| (Topic::Blocks, f)))
                .collect(),
            own_blocks,
            publishers,
            control_publishers,
            subscribers,
            listener,
            bells,
            team,
            spin: None,
            passes: 0,
            own_bell: match role {
                Role::World => Some(0),
                Role::Robot(i) => Some(1 + i),
                Role::Tap(_) => None,
            },
            stall,
            mirror,
            watching: Watching {
                own: matches!(role, Role::Tap(_)).then(|| me.code()),
                ..Watching::default()
            },
            stash: Vec::new(),
        })
    }

    /// A tap's: the blocks of the observer stream it lost because it fell behind (the
    /// world overwrote them before it read them). Zero for the world and the robots.
    pub fn observed_lost(&self) -> u64 {
        self.watching.lost
    }

    /// How [`Transport::poll`] waits. `None` (the default): block on the doorbell at once.
    /// `Some(d)`: busy-poll the subscribers for up to `d` (bounded by the poll's timeout)
    /// before blocking on the doorbell, trading CPU for the kernel wake-up's latency;
    /// `Some(Duration::MAX)` only busy-polls (a core per waiting process: keep the
    /// spinning processes to fewer than the cores).
    pub fn set_spin(&mut self, spin: Option<Duration>) {
        self.spin = spin;
    }

    /// The busy-poll budget set by [`Iox2::set_spin`].
    pub fn spin(&self) -> Option<Duration> {
        self.spin
    }

    /// Number of subscribers currently connected to `topic`'s service (dead nodes count
    /// until they are cleaned up); for the world's per-robot control streams, the sum. On
    /// [`Topic::Blocks`], the readers of this endpoint's block stream, and this endpoint
    /// itself (every party reads every other's): the parties of the team that read blocks.
    pub fn subscriber_count(&self, topic: Topic) -> usize {
        if topic == Topic::Blocks {
            return self.own_blocks.dynamic_config().number_of_subscribers() + 1;
        }
        self.services
            .iter()
            .filter(|(t, _)| *t == topic)
            .map(|(_, f)| f.dynamic_config().number_of_subscribers())
            .sum()
    }

    /// Read the samples waiting on the endpoint's subscribers: every one, or with `once`
    /// at most one per stream (a spinning pass, which comes back at once: it saves the
    /// `receive` call that finds a stream empty again); with `taps` false, skip the taps'
    /// block streams (see [`TAP_POLL_EVERY`]).
    fn drain(
        &mut self,
        taps: bool,
        once: bool,
        on: &mut dyn FnMut(Topic, Origin, &[u8]),
    ) -> Result<usize, TransportError> {
        let Self {
            subscribers,
            mirror,
            watching,
            ..
        } = self;
        let mut n = 0;
        for (stream, sub) in subscribers.iter() {
            if !taps && matches!(stream, Stream::Blocks(Party::Tap(_))) {
                continue;
            }
            loop {
                let sample = match sub.receive() {
                    Ok(Some(sample)) => sample,
                    Ok(None) => break,
                    // A publisher this subscriber could not connect to (one of a process
                    // that died, whose files are gone): iceoryx2 reports it once and
                    // receives from the others on the next call.
                    Err(iceoryx2::port::ReceiveError::ConnectionFailure(e)) => {
                        tracing::debug!("{stream:?}: a publisher could not be connected ({e:?}); reading on");
                        break;
                    }
                    Err(e) => return Err(io("receiving a sample")(e)),
                };
                let id = sample.origin().value();
                if *stream == Stream::Observe {
                    let Some((origin, block)) = watching.take(sample.payload()) else {
                        continue;
                    };
                    on(Topic::Blocks, origin, block);
                } else {
                    on(stream.topic(), stream.origin(id), sample.payload());
                    if let (Some(m), Stream::Blocks(party)) = (mirror.as_mut(), stream) {
                        m.copy(*party, id, sample.payload());
                    }
                }
                n += 1;
                if once {
                    break;
                }
            }
        }
        Ok(n)
    }

    fn check_signal(&self) -> Result<(), TransportError> {
        if stop_requested() {
            return Err(TransportError::Interrupted);
        }
        match self.node.wait(Duration::ZERO) {
            Ok(()) => Ok(()),
            Err(_) => Err(TransportError::Interrupted),
        }
    }
}

/// Loan `len` bytes from `publisher`, let `fill` write the message, and send it. A fill
/// that fails drops the loan unsent.
fn send_on(publisher: &Pub, len: usize, fill: &mut Fill<'_>) -> Result<(), TransportError> {
    let mut sample = publisher.loan_slice_uninit(len).map_err(io("loaning a sample"))?;
    let payload = sample.payload_mut();
    let (ptr, n) = (payload.as_mut_ptr().cast::<u8>(), payload.len());
    // SAFETY: the loan is `n` bytes of a POSIX shared-memory segment mapped into this
    // process, aligned for `u8` and exclusively ours until sent. Mapped memory always
    // holds defined bytes (zero when the segment was created, an earlier sample's bytes
    // afterwards), so viewing it as `[u8]` reads nothing undefined, and the view ends
    // before the sample is used again. After `fill` has written the message (the
    // `Transport::publish` contract: every byte) the payload is initialized, which is
    // what `assume_init` requires; if `fill` fails, the uninitialized sample is dropped
    // and returns to the pool unsent.
    let sample = unsafe {
        fill(std::slice::from_raw_parts_mut(ptr, n))?;
        sample.assume_init()
    };
    sample.send().map_err(io("sending a sample"))?;
    Ok(())
}

impl Iox2 {
    /// A failed publish that a full subscriber caused becomes [`TransportError::Stalled`],
    /// naming that subscriber, its service and its process.
    fn name_stall(&self, sent: Result<(), TransportError>) -> Result<(), TransportError> {
        let stalled = self.stall.lock().ok().and_then(|mut s| s.take());
        match (sent, stalled) {
            (Err(TransportError::Iceoryx2 { .. }), Some(port)) => Err(self.stalled(port)),
            (sent, _) => sent,
        }
    }

    /// Who holds the subscriber port `port` of one of this endpoint's services.
    fn stalled(&self, port: u128) -> TransportError {
        let mut found = None;
        for svc in self.services.iter().map(|(_, f)| f).chain([&self.own_blocks]) {
            svc.dynamic_config().list_subscribers(|d| {
                if d.subscriber_id.value() == port {
                    found = Some((
                        svc.name().as_str().to_string(),
                        d.subscriber_name.as_str().to_string(),
                        d.node_id,
                    ));
                    return CallbackProgression::Stop;
                }
                CallbackProgression::Continue
            });
            if found.is_some() {
                break;
            }
        }
        let Some((service, name, node_id)) = found else {
            return TransportError::Stalled {
                service: "a fedaif service".into(),
                subscriber: format!("subscriber port {port:#x}, which has since left"),
            };
        };
        let node = node_label(&node_id);
        let port_name = if name.is_empty() {
            "an unnamed subscriber (not a fedaif endpoint: an observer such as scripts/tap.py)".to_string()
        } else {
            format!("subscriber \"{name}\"")
        };
        TransportError::Stalled {
            service,
            subscriber: format!(
                "{port_name} of {}",
                node.unwrap_or_else(|| "a process that is no longer alive".into())
            ),
        }
    }

    /// Send on `topic`, then ring the doorbell of every endpoint `k` (index into
    /// `bells`) subscribed to `topic` for which `ring(k)`. On [`Topic::Control`] the
    /// message goes to the robots `k − 1` for which `ring(k)`, each on its own stream.
    fn send(
        &mut self,
        topic: Topic,
        len: usize,
        fill: &mut Fill<'_>,
        ring: impl Fn(usize) -> bool,
    ) -> Result<(), TransportError> {
        if topic == Topic::Control {
            if self.control_publishers.is_empty() {
                return Err(TransportError::NotPublisher(Topic::Control));
            }
            for i in 0..self.team {
                if ring(1 + i) {
                    let sent = send_on(&self.control_publishers[i], len, fill);
                    self.name_stall(sent)?;
                    self.bells[1 + i].notify().map_err(io("ringing a doorbell"))?;
                }
            }
            return Ok(());
        }
        let publisher = self
            .publishers
            .iter()
            .find(|(t, _)| *t == topic)
            .map(|(_, p)| p)
            .ok_or(TransportError::NotPublisher(topic))?;
        let observed = topic == Topic::Blocks && self.mirror.as_ref().is_some_and(Mirror::wanted);
        let sent = if observed {
            // Keep a copy of what `fill` writes, for the observers.
            let stash = &mut self.stash;
            send_on(publisher, len, &mut |buf: &mut [u8]| {
                fill(buf)?;
                stash.clear();
                stash.extend_from_slice(buf);
                Ok(())
            })
        } else {
            send_on(publisher, len, fill)
        };
        let id = publisher.id().value();
        self.name_stall(sent)?;
        if observed && let Some(m) = self.mirror.as_mut() {
            m.copy(Party::World, id, &self.stash);
        }
        // The endpoints subscribed to the topic: the world (0) and the robots (1..=team).
        let subscribed = match topic {
            Topic::Actions => 0..=0,
            Topic::Control | Topic::Blocks => 0..=self.team,
        };
        for k in subscribed {
            if Some(k) != self.own_bell && ring(k) {
                self.bells[k].notify().map_err(io("ringing a doorbell"))?;
            }
        }
        Ok(())
    }
}

impl Transport for Iox2 {
    fn block_publisher(&self) -> Option<u128> {
        self.publishers
            .iter()
            .find(|(t, _)| *t == Topic::Blocks)
            .map(|(_, p)| p.id().value())
    }

    fn publish(&mut self, topic: Topic, len: usize, fill: &mut Fill<'_>) -> Result<(), TransportError> {
        self.send(topic, len, fill, |_| true)
    }

    /// Rings only the doorbells of the addressees (that subscribe to `topic`), and on
    /// [`Topic::Control`] delivers to them alone; robots outside the team are an error,
    /// before anything is sent.
    fn publish_to(
        &mut self,
        topic: Topic,
        to: &[Addressee],
        len: usize,
        fill: &mut Fill<'_>,
    ) -> Result<(), TransportError> {
        let team = self.team;
        if let Some(Addressee::Robot(i)) = to.iter().find(|a| matches!(a, Addressee::Robot(i) if *i >= team)) {
            return Err(TransportError::NoSuchRobot { robot: *i, team });
        }
        self.send(topic, len, fill, |k| {
            to.iter().any(|a| match a {
                Addressee::World => k == 0,
                Addressee::Robot(i) => k == 1 + i,
            })
        })
    }

    fn poll_from(
        &mut self,
        timeout: Duration,
        on: &mut dyn FnMut(Topic, Origin, &[u8]),
    ) -> Result<usize, TransportError> {
        self.check_signal()?;
        let start = Instant::now();
        let deadline = start + timeout;
        if let Some(spin) = self.spin {
            // Busy-poll without touching the doorbell: a ring left pending costs at most
            // one spurious wake-up of the blocking loop below, which consumes it first.
            let until = start.checked_add(spin).map_or(deadline, |u| u.min(deadline));
            loop {
                let taps = self.passes % TAP_POLL_EVERY == 0;
                self.passes = self.passes.wrapping_add(1);
                let n = self.drain(taps, true, on)?;
                if n > 0 {
                    return Ok(n);
                }
                if Instant::now() >= until {
                    break;
                }
                if self.passes % 1024 == 0 {
                    self.check_signal()?;
                }
                std::hint::spin_loop();
            }
        }
        loop {
            // Consume the doorbell first, then drain: a ring after the drain is not lost.
            self.listener.try_wait(|_| {}).map_err(io("reading the doorbell"))?;
            let n = self.drain(true, false, on)?;
            if n > 0 {
                return Ok(n);
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(0);
            }
            wait_readable(&self.listener, left.min(Duration::from_millis(100)))?;
            self.check_signal()?;
        }
    }
}

/// How often a spinning poll reads the taps' block streams: once every this many passes
/// over the subscribers (and every pass of a blocking poll). Taps' blocks are refused
/// anyway, and read in full when read; skipping their (normally empty) streams halves
/// the `receive` calls of a spinning pass, which set the spinning hop's latency.
pub const TAP_POLL_EVERY: u32 = 64;

/// One block read from the observer stream by an [`Observer`].
#[derive(Debug, Clone, PartialEq)]
pub struct Observed {
    /// Whose stream the world read it from, and from which publisher.
    pub origin: Origin,
    /// The block's bytes (`docs/wire-format.md`).
    pub block: Vec<u8>,
}

/// A read-only observer of a running team (`fedaif tap`): one subscriber of the team's
/// observer stream ([`OBSERVE`]) and nothing else, so it cannot hold up or speak for the
/// team. It has no doorbell: it polls every millisecond while the stream is empty.
pub struct Observer {
    // Dropped before the node.
    subscriber: Sub,
    service: Factory,
    _node: Node<ipc::Service>,
    watching: Watching,
    saw_publisher: bool,
}

impl std::fmt::Debug for Observer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Observer")
            .field("lost", &self.watching.lost)
            .finish_non_exhaustive()
    }
}

impl Observer {
    /// Open the observer stream of the team `run` (never create it), waiting up to
    /// `patience` for a team that is still starting.
    pub fn open(run: &str, patience: Duration) -> Result<Self, TransportError> {
        let node = NodeBuilder::new()
            .name(&NodeName::new(&format!("fedaif-observer{}-{run}", std::process::id())).map_err(io("node name"))?)
            .config(&config())
            .create::<ipc::Service>()
            .map_err(io("creating the iceoryx2 node"))?;
        let _ = node.wait(Duration::ZERO);
        install_stop_flag();
        let sname = format!("fedaif/{run}/{OBSERVE}");
        let name = ServiceName::new(&sname).map_err(io("service name"))?;
        let deadline = Instant::now() + patience;
        let service = loop {
            match node.service_builder(&name).publish_subscribe::<[u8]>().open() {
                Ok(s) => break s,
                Err(_) if Instant::now() < deadline => std::thread::sleep(Duration::from_millis(20)),
                Err(e) => {
                    return Err(TransportError::Iceoryx2 {
                        what: "opening the observer stream (is a team with this run identifier running?)",
                        source: Box::new(e),
                    });
                }
            }
        };
        let subscriber = service
            .subscriber_builder()
            .create()
            .map_err(io("subscribing to the observer stream (every observer slot taken?)"))?;
        Ok(Self {
            subscriber,
            service,
            _node: node,
            watching: Watching::default(),
            saw_publisher: false,
        })
    }

    /// The next block, waiting up to `timeout`; `None` when none came in time.
    pub fn next(&mut self, timeout: Duration) -> Result<Option<Observed>, TransportError> {
        let deadline = Instant::now() + timeout;
        loop {
            if stop_requested() {
                return Err(TransportError::Interrupted);
            }
            while let Some(sample) = self.subscriber.receive().map_err(io("receiving a sample"))? {
                self.saw_publisher = true;
                if let Some((origin, block)) = self.watching.take(sample.payload()) {
                    return Ok(Some(Observed {
                        origin,
                        block: block.to_vec(),
                    }));
                }
            }
            if Instant::now() >= deadline {
                return Ok(None);
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    /// Blocks lost because this observer fell behind (overwritten before it read them),
    /// counted from the first block it read.
    pub fn lost(&self) -> u64 {
        self.watching.lost
    }

    /// Samples of the stream that were too short for their header (none from a world).
    pub fn malformed(&self) -> u64 {
        self.watching.malformed
    }

    /// Whether the team has ended: the world's publisher was there and has gone.
    pub fn team_ended(&mut self) -> bool {
        let live = self.service.dynamic_config().number_of_publishers() > 0;
        self.saw_publisher |= live;
        self.saw_publisher && !live
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_footprint_grows_as_the_square_of_the_team() {
        let f = |team| {
            Sizing {
                team,
                max_block: Some(10_272),
                max_control: Some(14_000),
            }
            .footprint() as f64
        };
        // Doubling a large team about quadruples it (n + 2 subscribers per publisher).
        let ratio = f(128) / f(64);
        assert!((3.0..4.2).contains(&ratio), "{ratio}");
        // Larger samples, more memory.
        let small = Sizing {
            max_block: Some(1_027),
            ..Sizing::team(64)
        };
        assert!(
            small.footprint()
                < Sizing {
                    max_block: Some(10_272),
                    ..small
                }
                .footprint()
        );
    }

    /// A strict publisher that gives up on a reader that stopped says which reader it was.
    #[test]
    fn a_stalled_reader_is_named_in_the_error() {
        let run = format!("stall{}", std::process::id());
        let mut robot = Iox2::open(&run, Role::Robot(0), 1).expect("a robot opens");
        let _world = Iox2::open(&run, Role::World, 1).expect("a world opens and never reads");
        let mut sent = 0;
        let err = loop {
            let r = robot.publish(Topic::Blocks, 8, &mut |b: &mut [u8]| {
                b.fill(0);
                Ok(())
            });
            // The robot's subscribers stay empty: only the world's buffer of the robot's
            // stream fills.
            robot.poll(Duration::ZERO, &mut |_, _| {}).expect("poll");
            match r {
                Ok(()) => sent += 1,
                Err(e) => break e,
            }
            assert!(sent <= BUFFER + 8, "never stalled after {sent} blocks");
        };
        assert_eq!(sent, BUFFER, "the world's buffer holds {BUFFER}");
        match &err {
            TransportError::Stalled { service, subscriber } => {
                assert_eq!(service, &format!("fedaif/{run}/blocks/robot0"));
                assert!(subscriber.contains("\"world\""), "{subscriber}");
                let pid = format!("pid {}", std::process::id());
                assert!(
                    subscriber.contains(&format!("fedaif-world-{run}")) && subscriber.contains(&pid),
                    "{subscriber}"
                );
            }
            other => panic!("not a stall: {other}"),
        }
        assert!(err.to_string().contains("stopped reading"), "{err}");
    }

    /// An observer that stops reading holds up no one: the world's copies overwrite its
    /// oldest samples, and the observer counts what it lost from the sequence numbers.
    #[test]
    fn an_observer_that_stops_reading_loses_the_oldest_and_counts_them() {
        let run = format!("observe{}", std::process::id());
        let mut world = Iox2::open(&run, Role::World, 1).expect("the world opens");
        let mut robot = Iox2::open(&run, Role::Robot(0), 1).expect("robot 0 opens");
        let mut obs = Observer::open(&run, Duration::from_secs(5)).expect("an observer opens");
        let total = 3 * OBSERVER_BUFFER as u64;
        let mut seen = Vec::new();
        for k in 0..total {
            robot
                .publish(Topic::Blocks, 8, &mut |b: &mut [u8]| {
                    b.copy_from_slice(&k.to_le_bytes());
                    Ok(())
                })
                .expect("the robot never waits for the observer");
            // The world reads (and copies) every block; the observer reads none yet.
            let deadline = Instant::now() + Duration::from_secs(5);
            let mut got = 0;
            while got == 0 {
                got = world.poll(Duration::from_millis(20), &mut |_, _| {}).expect("poll");
                assert!(Instant::now() < deadline, "block {k} did not reach the world");
            }
            if k == 0 {
                // The observer reads the first block (its losses count from there), then
                // stops reading.
                let o = obs
                    .next(Duration::from_secs(5))
                    .expect("next")
                    .expect("the first block");
                seen.push(u64::from_le_bytes(o.block[..8].try_into().unwrap()));
            }
        }
        while let Some(o) = obs.next(Duration::from_millis(50)).expect("next") {
            assert_eq!(o.origin, Origin::Robot(0, robot.block_publisher().unwrap()));
            seen.push(u64::from_le_bytes(o.block[..8].try_into().unwrap()));
        }
        // The newest ones, in order; the oldest were overwritten and are counted.
        let kept = seen.len() as u64;
        assert!(kept > OBSERVER_BUFFER as u64 && kept < total, "{kept} of {total}");
        assert_eq!(seen[0], 0);
        assert_eq!(seen[1..], ((total - kept + 1)..total).collect::<Vec<_>>());
        assert_eq!(obs.lost(), total - kept);
        assert_eq!(obs.malformed(), 0);
    }

    /// A party's block stream has room for one publisher: a second endpoint of robot 0
    /// is refused, naming the process that holds the stream; once that one has gone,
    /// the stream is free again.
    #[test]
    fn a_second_publisher_for_a_robots_stream_cannot_be_created() {
        let run = format!("second{}", std::process::id());
        let first = Iox2::open(&run, Role::Robot(0), 2).expect("robot 0 opens");
        let err = Iox2::open(&run, Role::Robot(0), 2).expect_err("a second robot 0 must be refused");
        match &err {
            TransportError::PublisherTaken { service, party, holder } => {
                assert_eq!(service, &format!("fedaif/{run}/blocks/robot0"));
                assert_eq!(party, "robot 0");
                let pid = format!("pid {}", std::process::id());
                assert!(
                    holder.contains(&format!("fedaif-robot0-{run}")) && holder.contains(&pid),
                    "{holder}"
                );
            }
            other => panic!("not refused for the publisher: {other}"),
        }
        drop(first);
        Iox2::open(&run, Role::Robot(0), 2).expect("the stream is free once its publisher has gone");
    }

    /// A robot's actions stream has room for one publisher, the robot's: a process that
    /// opens the service itself (not as robot 0) cannot add a publisher while robot 0
    /// runs, and robot 0's actions reach the world as `Origin::Robot(0, id)`.
    #[test]
    fn a_robots_actions_stream_admits_only_the_robots_publisher() {
        let run = format!("acts{}", std::process::id());
        let mut world = Iox2::open(&run, Role::World, 2).expect("the world opens");
        let mut robot = Iox2::open(&run, Role::Robot(0), 2).expect("robot 0 opens");
        let node = NodeBuilder::new()
            .name(&NodeName::new(&format!("fedaif-intruder-{run}")).unwrap())
            .config(&config())
            .create::<ipc::Service>()
            .expect("a node");
        let svc = pubsub(&node, &run, "actions/0", 1, 1 + EXTRA_TAPS, Sizing::team(2).nodes()).expect("the service");
        match svc.publisher_builder().initial_max_slice_len(64).create() {
            Err(PublisherCreateError::ExceedsMaxSupportedPublishers) => {}
            Err(other) => panic!("refused for another reason: {other:?}"),
            Ok(_) => panic!("a second publisher on robot 0's actions stream was created"),
        }
        robot
            .publish(Topic::Actions, 8, &mut |b: &mut [u8]| {
                b.fill(7);
                Ok(())
            })
            .expect("publish");
        let mut got = Vec::new();
        let deadline = Instant::now() + Duration::from_secs(5);
        while got.is_empty() && Instant::now() < deadline {
            world
                .poll_from(Duration::from_millis(20), &mut |topic, origin, b| {
                    got.push((topic, origin, b.to_vec()))
                })
                .expect("poll");
        }
        let Some((Topic::Actions, Origin::Robot(0, id), bytes)) = got.pop() else {
            panic!("robot 0's action did not arrive as its own: {got:?}");
        };
        assert_eq!(bytes, vec![7; 8]);
        assert_ne!(
            Some(id),
            robot.block_publisher(),
            "its own publisher, not the block stream's"
        );
    }

    /// A spinning pass reads one sample per stream and the taps' streams only every
    /// [`TAP_POLL_EVERY`] passes: nothing may be left behind for it.
    #[test]
    fn a_spinning_endpoint_reads_every_block_of_a_burst_and_of_a_tap() {
        for spin in [Duration::MAX, Duration::from_micros(50)] {
            let run = format!("spinburst{}-{}", std::process::id(), spin.as_micros() % 1000);
            let mut world = Iox2::open(&run, Role::World, 1).expect("the world opens");
            let mut robot = Iox2::open(&run, Role::Robot(0), 1).expect("robot 0 opens");
            let mut tap = Iox2::open(&run, Role::Tap(1), 1).expect("a tap opens");
            robot.set_spin(Some(spin));
            let send = |t: &mut Iox2, byte: u8| {
                t.publish(Topic::Blocks, 8, &mut |b: &mut [u8]| {
                    b.fill(byte);
                    Ok(())
                })
                .expect("publish")
            };
            let mut got = Vec::new();
            let mut polls = 0;
            for burst in 0..3u8 {
                for k in 0..4 {
                    send(&mut tap, 10 + 10 * burst + k);
                    send(&mut world, 100 + 10 * burst + k);
                }
                let want = 8 * (usize::from(burst) + 1);
                let deadline = Instant::now() + Duration::from_secs(5);
                while got.len() < want && Instant::now() < deadline {
                    robot
                        .poll_from(Duration::from_millis(20), &mut |_, origin, b| got.push((b[0], origin)))
                        .expect("poll");
                    polls += 1;
                }
            }
            let mut bytes: Vec<u8> = got.iter().map(|g| g.0).collect();
            bytes.sort_unstable();
            let mut want: Vec<u8> = (0..3u8)
                .flat_map(|b| (0..4).flat_map(move |k| [10 + 10 * b + k, 100 + 10 * b + k]))
                .collect();
            want.sort_unstable();
            assert_eq!(bytes, want, "spin {spin:?}");
            let from_tap = got.iter().filter(|g| matches!(g.1, Origin::Observer(1, _))).count();
            assert_eq!(from_tap, 12, "spin {spin:?}");
            // One sample per stream per spinning pass: a burst takes several polls.
            assert!(polls >= 4 * 3, "{polls} polls");
        }
    }

    /// Every block arrives with its stream and its publisher's id: a robot's as
    /// `Origin::Robot` with the id that robot reports for its Hello, a tap's as
    /// `Origin::Observer`, and the world's as `Origin::World`.
    #[test]
    fn blocks_arrive_with_their_stream_and_publisher() {
        let run = format!("origin{}", std::process::id());
        let mut world = Iox2::open(&run, Role::World, 1).expect("the world opens");
        let mut robot = Iox2::open(&run, Role::Robot(0), 1).expect("robot 0 opens");
        let mut tap = Iox2::open(&run, Role::Tap(1), 1).expect("a tap opens");
        let ids = [&world, &robot, &tap].map(|t| t.block_publisher().expect("an id"));
        assert!(ids[0] != ids[1] && ids[1] != ids[2] && ids[0] != ids[2], "{ids:?}");
        let send = |t: &mut Iox2, byte: u8| {
            t.publish(Topic::Blocks, 8, &mut |b: &mut [u8]| {
                b.fill(byte);
                Ok(())
            })
            .expect("publish")
        };
        send(&mut robot, 1);
        send(&mut tap, 2);
        send(&mut world, 3);
        let collect = |t: &mut Iox2, want: usize| {
            let mut got = Vec::new();
            let deadline = Instant::now() + Duration::from_secs(5);
            while got.len() < want && Instant::now() < deadline {
                t.poll_from(Duration::from_millis(20), &mut |topic, origin, b| {
                    got.push((topic, origin, b[0]))
                })
                .expect("poll");
            }
            got.sort_by_key(|g| g.2);
            got
        };
        assert_eq!(
            collect(&mut world, 2),
            vec![
                (Topic::Blocks, Origin::Robot(0, ids[1]), 1),
                (Topic::Blocks, Origin::Observer(1, ids[2]), 2)
            ]
        );
        assert_eq!(
            collect(&mut robot, 2),
            vec![
                (Topic::Blocks, Origin::Observer(1, ids[2]), 2),
                (Topic::Blocks, Origin::World(ids[0]), 3)
            ]
        );
        // A tap reads the world's and the robots' streams, not the other taps'.
        assert_eq!(
            collect(&mut tap, 2),
            vec![
                (Topic::Blocks, Origin::Robot(0, ids[1]), 1),
                (Topic::Blocks, Origin::World(ids[0]), 3)
            ]
        );
    }
}
