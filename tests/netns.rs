//! The Zenoh transport between hosts: the world and every robot in a network namespace of
//! its own, each joined by a veth pair to a bridge (in one more namespace), the parties
//! started by hand with `ip netns exec <namespace> fedaif world|robot ... --transport
//! zenoh --zenoh-listen tcp/<the world's address>:<port>`.
//!
//! 1. A strict team completes two episodes across the bridge and equals the in-process
//!    run of the same seed bit for bit (rewards, actions, final natural parameters).
//! 2. A tolerant team plays for a set time ([`SCHEDULE`]) under *real* link faults, which
//!    the test adds and removes inside the namespaces one at a time: loss of 20% of robot
//!    0's TCP packets both ways (netem where the kernel has it, else nftables rules on the
//!    ingress of each end of its veth pair), a slow link for robot 1 (a `tbf` qdisc on
//!    both ends), robot 2's link cut (`ip link set ... down`) for 8 s, longer than the
//!    phase timeout; and all the while under the *injected* faults of fedaif's own fault
//!    injector (loss, delays by rounds, duplicates, reordering). The team goes on while
//!    robot 2 is cut off, robot 2 comes back when its link does, and after repair every
//!    robot's belief is the centralized posterior (1e-12, f64 encoding) and every ledger
//!    the data log. The test prints which faults were real and which injected, what each
//!    does at the application level, and what it measured.
//!
//! Needs the rights to create network namespaces (root, or CAP_SYS_ADMIN and
//! CAP_NET_ADMIN), and netem or nftables for the loss: without them it prints SKIPPED and
//! passes. Every command and every wait is bounded; a guard stops every process it
//! started and deletes its namespaces (and with them the veths and the bridge), also when
//! the test fails, and the test checks afterwards that nothing is left. Names carry the
//! test's pid (`fns<pid>...`), and what a killed earlier run left is removed first.
//! `FEDAIF_NETNS_LOGS=DIR` keeps the processes' output and the world's results in DIR.
#![cfg(feature = "zenoh")]

mod common;

use std::fmt::Write as _;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use fedaif::testbed::rocksample::RockSample;

/// The limit of every `ip`, `tc` and `nft` command.
const CMD_LIMIT: Duration = Duration::from_secs(10);
/// What names of namespaces, links and the bridge start with (then the test's pid).
const PREFIX: &str = "fns";
/// The bridge's subnet: the world is .1, robot i is .(11 + i).
const SUBNET: &str = "10.77.0";
const ROBOTS: usize = 3;
/// Loss on robot 0's link, percent of the packets in each direction.
const LOSS_PERCENT: u32 = 20;
/// The slow link of robot 1: tbf's settings, in both directions.
const TBF: [&str; 6] = ["rate", "256kbit", "burst", "4kb", "latency", "200ms"];

/// The world of the tolerant run ends after the episode during which this many seconds
/// (after the handshake) have passed. A tolerant robot that hears nothing from the world
/// waits three phase timeouts (18 s) before it concludes it lost touch and says Hello
/// again, so robot 2, cut off at 19 s, says Hello at about 37 s: this leaves it about
/// 10 s to be admitted and to play episodes again.
const STOP_AFTER: f64 = 48.0;
/// A robot silent this long is presumed dead (tolerant run): less than the cut. In a
/// tolerant team Zenoh closes a link that holds a publisher up after a quarter of it
/// (1.5 s; `wait_before_close`, 5 s by Zenoh's default, with which the world's
/// forwarding to a cut-off robot stalled the whole team for 5 s).
const PHASE_TIMEOUT: f64 = 6.0;
/// Injected faults: the robots' fault injector options.
const INJECTED: [&str; 7] = ["--drop", "0.1", "--delay", "2", "--dup", "0.1", "--reorder"];

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// Run a command to its end within [`CMD_LIMIT`]: its stdout, or what went wrong.
fn sh(argv: &[&str]) -> Result<String, String> {
    let what = argv.join(" ");
    let child = Command::new(argv[0])
        .args(&argv[1..])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| format!("`{what}`: {e}"))?;
    let pid = child.id();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let _ = tx.send(child.wait_with_output());
    });
    match rx.recv_timeout(CMD_LIMIT) {
        Ok(Ok(o)) if o.status.success() => Ok(text(&o.stdout)),
        Ok(Ok(o)) => Err(format!("`{what}`: {}: {}", o.status, text(&o.stderr).trim())),
        Ok(Err(e)) => Err(format!("`{what}`: {e}")),
        Err(_) => {
            signal(pid, rustix::process::Signal::KILL);
            Err(format!("`{what}` did not finish within {CMD_LIMIT:?}"))
        }
    }
}

/// Run a command inside namespace `ns`.
fn in_ns(ns: &str, argv: &[&str]) -> Result<String, String> {
    sh(&[&["ip", "netns", "exec", ns][..], argv].concat())
}

fn signal(pid: u32, sig: rustix::process::Signal) {
    if let Some(p) = rustix::process::Pid::from_raw(pid as i32) {
        let _ = rustix::process::kill_process(p, sig);
    }
}

fn alive(pid: u32) -> bool {
    Path::new(&format!("/proc/{pid}")).exists()
}

/// The pid in a name of this test's scheme (`fns<pid>...`), if it is one.
fn owner(name: &str) -> Option<u32> {
    let digits: String = name
        .strip_prefix(PREFIX)?
        .chars()
        .take_while(char::is_ascii_digit)
        .collect();
    digits.parse().ok()
}

/// The namespaces whose names `ip netns list` shows.
fn namespaces() -> Vec<String> {
    sh(&["ip", "netns", "list"])
        .unwrap_or_default()
        .lines()
        .filter_map(|l| l.split_whitespace().next().map(str::to_string))
        .collect()
}

/// The links of the test's own (root) namespace.
fn root_links() -> Vec<String> {
    sh(&["ip", "-o", "link", "show"])
        .unwrap_or_default()
        .lines()
        .filter_map(|l| l.split(": ").nth(1))
        .map(|n| n.split('@').next().unwrap_or(n).to_string())
        .collect()
}

/// Stop every process inside namespace `ns` (SIGKILL).
fn kill_in_ns(ns: &str) {
    for pid in sh(&["ip", "netns", "pids", ns]).unwrap_or_default().split_whitespace() {
        if let Ok(pid) = pid.parse() {
            signal(pid, rustix::process::Signal::KILL);
        }
    }
}

/// Remove what an earlier run of this test, killed before its guard could, left behind:
/// namespaces, links and scratch directories of pids that no longer run. Returns what it
/// removed.
fn remove_leftovers() -> Vec<String> {
    let me = std::process::id();
    let dead = |name: &str| owner(name).is_some_and(|p| p != me && !alive(p));
    let mut removed = Vec::new();
    let mut stale: Vec<String> = namespaces().into_iter().filter(|n| dead(n)).collect();
    // The bridge's namespace last: the hosts' veths go with their namespaces.
    stale.sort_by_key(|n| n.ends_with("-hub"));
    for ns in stale {
        kill_in_ns(&ns);
        if sh(&["ip", "netns", "del", &ns]).is_ok() {
            removed.push(format!("namespace {ns}"));
        }
    }
    for link in root_links().into_iter().filter(|l| dead(l)) {
        if sh(&["ip", "link", "del", &link]).is_ok() {
            removed.push(format!("link {link}"));
        }
    }
    if let Ok(rd) = std::fs::read_dir(std::env::temp_dir()) {
        for e in rd.flatten() {
            let name = e.file_name().to_string_lossy().to_string();
            if let Some(rest) = name.strip_prefix("fedaif-netns-")
                && rest.parse::<u32>().is_ok_and(|p| p != me && !alive(p))
            {
                let _ = std::fs::remove_dir_all(e.path());
                removed.push(format!("directory {}", e.path().display()));
            }
        }
    }
    removed
}

/// A host of the test network: a namespace with one veth, whose peer is on the bridge.
struct Host {
    /// "the world", "robot 0", ...
    name: String,
    ns: String,
    /// Its end of the veth pair (inside `ns`).
    dev: String,
    /// The other end, on the bridge (inside the hub's namespace).
    peer: String,
    addr: String,
}

/// A process started inside a namespace.
struct Proc {
    name: String,
    child: Child,
    status: Option<ExitStatus>,
    out: PathBuf,
    err: PathBuf,
}

impl Proc {
    fn poll(&mut self) -> Option<ExitStatus> {
        if self.status.is_none() {
            self.status = self.child.try_wait().ok().flatten();
        }
        self.status
    }

    fn stdout(&self) -> String {
        std::fs::read_to_string(&self.out).unwrap_or_default()
    }

    /// The last lines of its output, for a failure's message.
    fn tail(&self) -> String {
        let mut s = format!("--- {} ({:?})\n", self.name, self.status);
        for (path, keep) in [(&self.out, 30), (&self.err, 100)] {
            let t = std::fs::read_to_string(path).unwrap_or_default();
            let lines: Vec<&str> = t.lines().collect();
            for l in &lines[lines.len().saturating_sub(keep)..] {
                let _ = writeln!(s, "  {l}");
            }
        }
        s
    }
}

/// How the loss of robot 0's packets is made.
#[derive(Clone, Copy, PartialEq, Debug)]
enum Loss {
    /// A netem qdisc on both ends of its veth pair.
    Netem,
    /// nftables rules on the ingress of each end of its veth pair.
    Nft,
}

/// The test network and every process on it; dropping it stops them and deletes the
/// namespaces (with the veths and the bridge) and the scratch directory.
struct Lab {
    tag: String,
    hub: String,
    bridge: String,
    /// The world first, then robot 0, 1, ...
    hosts: Vec<Host>,
    /// Namespaces created, in order.
    made: Vec<String>,
    procs: Vec<Proc>,
    dir: PathBuf,
    loss: Loss,
    tbf: bool,
}

/// Why there is no network to test on.
enum Setup {
    Skip(String),
    Fail(String),
}

impl Lab {
    fn new() -> Result<Self, Setup> {
        let removed = remove_leftovers();
        if !removed.is_empty() {
            println!("removed what an earlier, killed run left: {}", removed.join(", "));
        }
        let tag = format!("{PREFIX}{}", std::process::id());
        let dir = std::env::temp_dir().join(format!("fedaif-netns-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).map_err(|e| Setup::Fail(format!("{}: {e}", dir.display())))?;
        let mut lab = Lab {
            hub: format!("{tag}-hub"),
            bridge: format!("{tag}br"),
            hosts: Vec::new(),
            made: Vec::new(),
            procs: Vec::new(),
            dir,
            loss: Loss::Nft,
            tbf: false,
            tag,
        };
        // The first namespace tells whether this test may make any.
        let hub = lab.hub.clone();
        if let Err(e) = sh(&["ip", "netns", "add", &hub]) {
            return Err(Setup::Skip(format!(
                "cannot create a network namespace ({e}); run as root (CAP_SYS_ADMIN and CAP_NET_ADMIN) with iproute2"
            )));
        }
        lab.made.push(hub.clone());
        if let Err(e) = in_ns(&hub, &["true"]) {
            return Err(Setup::Skip(format!(
                "cannot run a command inside a network namespace ({e})"
            )));
        }
        lab.build().map_err(Setup::Fail)?;
        lab.probe()?;
        Ok(lab)
    }

    /// The bridge, and a namespace and veth pair for each host.
    fn build(&mut self) -> Result<(), String> {
        let (hub, br) = (self.hub.clone(), self.bridge.clone());
        sh(&["ip", "-n", &hub, "link", "add", &br, "type", "bridge"])?;
        sh(&["ip", "-n", &hub, "link", "set", &br, "up"])?;
        let mut hosts = vec![("the world".to_string(), "w".to_string(), 1)];
        hosts.extend((0..ROBOTS).map(|i| (format!("robot {i}"), format!("r{i}"), 11 + i)));
        for (name, short, octet) in hosts {
            let h = Host {
                name,
                ns: format!("{}-{short}", self.tag),
                dev: format!("{}{short}", self.tag),
                peer: format!("{}{short}p", self.tag),
                addr: format!("{SUBNET}.{octet}"),
            };
            assert!(h.peer.len() <= 15, "{} is too long for a link name", h.peer);
            sh(&["ip", "netns", "add", &h.ns])?;
            self.made.push(h.ns.clone());
            sh(&[
                "ip", "link", "add", &h.dev, "netns", &h.ns, "type", "veth", "peer", "name", &h.peer, "netns", &hub,
            ])?;
            sh(&["ip", "-n", &hub, "link", "set", &h.peer, "master", &br, "up"])?;
            sh(&[
                "ip",
                "-n",
                &h.ns,
                "addr",
                "add",
                &format!("{}/24", h.addr),
                "dev",
                &h.dev,
            ])?;
            sh(&["ip", "-n", &h.ns, "link", "set", &h.dev, "up"])?;
            sh(&["ip", "-n", &h.ns, "link", "set", "lo", "up"])?;
            self.hosts.push(h);
        }
        Ok(())
    }

    /// Which real faults this kernel and these tools can make: netem, else nftables, for
    /// the loss (skip without either); tbf for the slow link.
    fn probe(&mut self) -> Result<(), Setup> {
        let (ns, dev) = (self.hosts[1].ns.clone(), self.hosts[1].dev.clone());
        let netem = in_ns(&ns, &["tc", "qdisc", "add", "dev", &dev, "root", "netem", "loss", "1%"]);
        let nft = if netem.is_ok() {
            let _ = in_ns(&ns, &["tc", "qdisc", "del", "dev", &dev, "root"]);
            self.loss = Loss::Netem;
            Ok(String::new())
        } else {
            // The rules the loss needs, on this kernel.
            let file = self.dir.join("probe.nft");
            let r = std::fs::write(&file, loss_rules(&dev, "probe"))
                .map_err(|e| e.to_string())
                .and_then(|()| in_ns(&ns, &["nft", "-f", &file.display().to_string()]));
            let _ = in_ns(&ns, &["nft", "delete", "table", "netdev", "fedaif_loss"]);
            r
        };
        if let (Err(netem), Err(nft)) = (&netem, &nft) {
            return Err(Setup::Skip(format!(
                "no way to lose packets on a link: no netem qdisc ({netem}) and no nftables ({nft}); \
                 install nftables (apt-get install nftables)"
            )));
        }
        let mut tbf = vec!["tc", "qdisc", "add", "dev", &dev, "root", "tbf"];
        tbf.extend(TBF);
        self.tbf = in_ns(&ns, &tbf).is_ok();
        let _ = in_ns(&ns, &["tc", "qdisc", "del", "dev", &dev, "root"]);
        Ok(())
    }

    fn world_endpoint(&self, port: u16) -> String {
        format!("tcp/{}:{port}", self.hosts[0].addr)
    }

    /// Start `args` of the fedaif executable inside host `host`'s namespace. The process
    /// gets SIGTERM if this test process dies (`FEDAIF_LAUNCHER_PID`, as under `fedaif
    /// team`).
    fn spawn(&mut self, host: usize, file: &str, args: &[String]) {
        let out = self.dir.join(format!("{file}.out"));
        let err = self.dir.join(format!("{file}.err"));
        let child = Command::new("ip")
            .args(["netns", "exec", &self.hosts[host].ns, common::exe()])
            .args(args)
            .env("FEDAIF_LAUNCHER_PID", std::process::id().to_string())
            .stdin(Stdio::null())
            .stdout(File::create(&out).expect("a log file"))
            .stderr(File::create(&err).expect("a log file"))
            .spawn()
            .expect("starting ip netns exec");
        self.procs.push(Proc {
            name: format!("{} ({})", self.hosts[host].name, self.hosts[host].ns),
            child,
            status: None,
            out,
            err,
        });
    }

    /// Start the world and the robots of run `run`: `team` are the options all must
    /// agree on, `world` and `robot` those of the world and of every robot.
    fn start_team(&mut self, run: &str, port: u16, team: &[&str], world: &[&str], robot: &[&str]) {
        self.procs.clear();
        let secret = self.dir.join(format!("{run}.secret"));
        fedaif::runtime::secret::RunSecret::create(&secret).expect("the run's secret");
        let endpoint = self.world_endpoint(port);
        let common_args: Vec<String> = ["--run", run, "--robots", &ROBOTS.to_string()]
            .iter()
            .map(|s| s.to_string())
            .chain(["--secret".into(), secret.display().to_string()])
            .chain(["--transport", "zenoh", "--zenoh-listen", &endpoint].map(String::from))
            .chain(team.iter().map(|s| s.to_string()))
            .collect();
        let mut args = vec!["world".to_string()];
        args.extend(common_args.iter().cloned());
        args.extend(world.iter().map(|s| s.to_string()));
        self.spawn(0, &format!("{run}-world"), &args);
        for i in 0..ROBOTS {
            let mut args = vec!["robot".to_string(), "--id".into(), i.to_string()];
            args.extend(common_args.iter().cloned());
            args.extend(robot.iter().map(|s| s.to_string()));
            self.spawn(1 + i, &format!("{run}-r{i}"), &args);
        }
    }

    /// Every process's last output, and what in it points at a known cause.
    fn tails(&self) -> String {
        let mut s: String = self.procs.iter().map(Proc::tail).collect();
        let all: String = self
            .procs
            .iter()
            .flat_map(|p| [&p.out, &p.err])
            .map(|f| std::fs::read_to_string(f).unwrap_or_default())
            .collect();
        let known = [
            (
                "Unable to push non droppable network message",
                "the world's Zenoh closed a robot's transport after its queue to that robot had been full for 5 s \
                 (congestion control Block, Zenoh's wait_before_close); until then its forwarding to every robot \
                 waited (see eclipse-zenoh/zenoh#1876)",
            ),
            (
                "in response to an OpenSyn",
                "a robot's Zenoh session tried to reconnect while the world was still closing its old transport \
                 and was refused (see eclipse-zenoh/zenoh#1886)",
            ),
        ];
        for (needle, why) in known {
            if all.contains(needle) {
                let _ = writeln!(s, "known cause: \"{needle}\" in the output: {why}");
            }
        }
        let episodes = all
            .split("summary over ")
            .nth(1)
            .and_then(|r| r.split_whitespace().next())
            .and_then(|n| n.parse::<u64>().ok());
        if let Some(n) = episodes.filter(|n| *n > 10_000) {
            let _ = writeln!(
                s,
                "known cause: the world played {n} episodes: every robot was presumed dead at once, and a world \
                 with no live robot plays empty episodes without polling for the Hellos that would readmit them"
            );
        }
        s
    }

    /// Fail (with every process's output) if a process of the team has failed.
    fn check_running(&mut self, what: &str) {
        for p in &mut self.procs {
            p.poll();
        }
        if self.procs.iter().any(|p| p.status.is_some_and(|s| !s.success())) {
            panic!("{what}: a process of the team failed\n{}", self.tails());
        }
    }

    /// Wait for the world to end the run within `limit` (fail otherwise, and if a robot
    /// fails first), then up to 15 s for every robot. Returns how long the world took and
    /// what went wrong: processes that failed, and robots still running (which are
    /// stopped).
    fn wait_team(&mut self, began: Instant, limit: Duration, what: &str) -> (Duration, Vec<String>) {
        let deadline = began + limit;
        let world_done = loop {
            for p in &mut self.procs {
                p.poll();
            }
            if self.procs[0].status.is_some() {
                break began.elapsed();
            }
            if self.procs[1..].iter().any(|p| p.status.is_some_and(|s| !s.success())) {
                panic!("{what}: a robot failed\n{}", self.tails());
            }
            if Instant::now() > deadline {
                panic!(
                    "{what}: the world did not end the run within {limit:?}\n{}",
                    self.tails()
                );
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        let deadline = Instant::now() + Duration::from_secs(15);
        while Instant::now() < deadline && self.procs.iter_mut().any(|p| p.poll().is_none()) {
            std::thread::sleep(Duration::from_millis(20));
        }
        let mut problems = Vec::new();
        for p in &self.procs {
            match p.status {
                Some(s) if s.success() => {}
                Some(s) => problems.push(format!("{} exited with {s}", p.name)),
                None => problems.push(format!(
                    "{} still running 15 s after the world ended the run (a robot the world presumed dead \
                     and never admitted again gets no shutdown)",
                    p.name
                )),
            }
        }
        if !problems.is_empty() {
            // Their output, before they are stopped.
            let _ = writeln!(problems[0], "\n{}", self.tails());
            self.stop_all(Duration::from_secs(3));
        }
        (world_done, problems)
    }

    /// Stop every process still running: SIGTERM, SIGKILL after `grace`; then anything
    /// else inside the namespaces.
    fn stop_all(&mut self, grace: Duration) {
        for p in &mut self.procs {
            if p.poll().is_none() {
                signal(p.child.id(), rustix::process::Signal::TERM);
            }
        }
        let deadline = Instant::now() + grace;
        while Instant::now() < deadline && self.procs.iter_mut().any(|p| p.poll().is_none()) {
            std::thread::sleep(Duration::from_millis(10));
        }
        for p in &mut self.procs {
            if p.poll().is_none() {
                let _ = p.child.kill();
                p.status = p.child.wait().ok();
            }
        }
        for ns in &self.made {
            kill_in_ns(ns);
        }
    }

    // The real faults.

    /// Lose [`LOSS_PERCENT`]% of host `h`'s packets, both ways.
    fn loss_on(&self, h: usize) -> Result<(), String> {
        let h = &self.hosts[h];
        let p = format!("{LOSS_PERCENT}%");
        match self.loss {
            Loss::Netem => {
                in_ns(
                    &h.ns,
                    &["tc", "qdisc", "add", "dev", &h.dev, "root", "netem", "loss", &p],
                )?;
                in_ns(
                    &self.hub,
                    &["tc", "qdisc", "add", "dev", &h.peer, "root", "netem", "loss", &p],
                )?;
            }
            Loss::Nft => {
                // Dropped where a wire would lose them: as they arrive at the far end of
                // the veth pair (netdev ingress hooks), not in the sender's own output
                // path, where a dropped packet is an error the sender's TCP sees at once.
                for (ns, dev, dir) in [(&h.ns, &h.dev, "in"), (&self.hub, &h.peer, "out")] {
                    let file = self.dir.join(format!("loss-{dir}.nft"));
                    std::fs::write(&file, loss_rules(dev, dir)).map_err(|e| e.to_string())?;
                    in_ns(ns, &["nft", "-f", &file.display().to_string()])?;
                }
            }
        }
        Ok(())
    }

    /// Remove the loss; returns (packets, lost) into and out of host `h` while it was on.
    fn loss_off(&self, h: usize) -> Result<[(u64, u64); 2], String> {
        let h = &self.hosts[h];
        match self.loss {
            Loss::Netem => {
                // Outgoing from the host: its own qdisc; incoming: the bridge port's.
                let out = qdisc_stats(&h.ns, &h.dev)?;
                let inn = qdisc_stats(&self.hub, &h.peer)?;
                in_ns(&h.ns, &["tc", "qdisc", "del", "dev", &h.dev, "root"])?;
                in_ns(&self.hub, &["tc", "qdisc", "del", "dev", &h.peer, "root"])?;
                // netem's "Sent" counts what passed; lost packets are counted as dropped.
                Ok([
                    (inn.packets + inn.dropped, inn.dropped),
                    (out.packets + out.dropped, out.dropped),
                ])
            }
            Loss::Nft => {
                let mut figures = [(0, 0); 2];
                for (k, (ns, dir)) in [(&h.ns, "in"), (&self.hub, "out")].into_iter().enumerate() {
                    let listing = in_ns(ns, &["nft", "list", "table", "netdev", "fedaif_loss"])?;
                    let count = |comment: &str| -> Result<u64, String> {
                        listing
                            .lines()
                            .find(|l| l.contains(&format!("comment \"{comment}\"")))
                            .and_then(|l| l.split("packets ").nth(1))
                            .and_then(|r| r.split_whitespace().next())
                            .and_then(|n| n.parse().ok())
                            .ok_or_else(|| format!("no counter {comment} in\n{listing}"))
                    };
                    figures[k] = (count(&format!("{dir}-all"))?, count(&format!("{dir}-drop"))?);
                    in_ns(ns, &["nft", "delete", "table", "netdev", "fedaif_loss"])?;
                }
                Ok(figures)
            }
        }
    }

    /// Slow host `h`'s link down, both ways.
    fn tbf_on(&self, h: usize) -> Result<(), String> {
        let h = &self.hosts[h];
        for (ns, dev) in [(&h.ns, &h.dev), (&self.hub, &h.peer)] {
            let mut argv = vec!["tc", "qdisc", "add", "dev", dev.as_str(), "root", "tbf"];
            argv.extend(TBF);
            in_ns(ns, &argv)?;
        }
        Ok(())
    }

    /// Remove the slow link; returns its counters out of and into host `h`.
    fn tbf_off(&self, h: usize) -> Result<[Qdisc; 2], String> {
        let h = &self.hosts[h];
        let out = qdisc_stats(&h.ns, &h.dev)?;
        let inn = qdisc_stats(&self.hub, &h.peer)?;
        in_ns(&h.ns, &["tc", "qdisc", "del", "dev", &h.dev, "root"])?;
        in_ns(&self.hub, &["tc", "qdisc", "del", "dev", &h.peer, "root"])?;
        Ok([out, inn])
    }

    /// Take host `h`'s link down or up.
    fn link(&self, h: usize, up: bool) -> Result<(), String> {
        let h = &self.hosts[h];
        sh(&["ip", "-n", &h.ns, "link", "set", &h.dev, if up { "up" } else { "down" }]).map(|_| ())
    }
}

impl Drop for Lab {
    fn drop(&mut self) {
        self.stop_all(Duration::from_secs(3));
        // The hosts' namespaces first (their veths go with them), the bridge's last.
        for ns in self.made.iter().rev() {
            kill_in_ns(ns);
            if let Err(e) = sh(&["ip", "netns", "del", ns]) {
                eprintln!("netns test: could not delete namespace {ns}: {e}");
            }
        }
        // On request, the processes' output and the world's results are kept.
        if let Some(keep) = std::env::var_os("FEDAIF_NETNS_LOGS") {
            let keep = PathBuf::from(keep);
            let _ = std::fs::create_dir_all(&keep);
            for e in std::fs::read_dir(&self.dir).into_iter().flatten().flatten() {
                if e.path().extension().is_some_and(|x| x == "secret") {
                    continue;
                }
                let _ = std::fs::copy(e.path(), keep.join(e.file_name()));
            }
        }
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// The nftables rules that lose [`LOSS_PERCENT`]% of the TCP packets arriving on `dev`
/// (counting them all, and the lost ones), as `nft -f` reads them; `dir` names the
/// counters.
fn loss_rules(dev: &str, dir: &str) -> String {
    format!(
        "table netdev fedaif_loss {{\n  chain loss {{\n    type filter hook ingress device \"{dev}\" priority filter; policy accept;\n    \
         meta l4proto tcp counter comment \"{dir}-all\"\n    \
         meta l4proto tcp numgen random mod 100 < {LOSS_PERCENT} counter drop comment \"{dir}-drop\"\n  }}\n}}\n"
    )
}

/// A qdisc's counters.
#[derive(Debug, Clone, Copy)]
struct Qdisc {
    bytes: u64,
    packets: u64,
    dropped: u64,
    overlimits: u64,
}

fn qdisc_stats(ns: &str, dev: &str) -> Result<Qdisc, String> {
    let s = in_ns(ns, &["tc", "-s", "qdisc", "show", "dev", dev])?;
    // " Sent 1234 bytes 56 pkt (dropped 0, overlimits 7 requeues 0)"
    let field = |key: &str, before: bool| -> Option<u64> {
        let i = s.find(key)?;
        let word = if before {
            s[..i].split_whitespace().last()?
        } else {
            s[i + key.len()..].split_whitespace().next()?
        };
        word.trim_matches(['(', ',', ')']).parse().ok()
    };
    match (
        field(" bytes", true),
        field(" pkt", true),
        field("dropped ", false),
        field("overlimits ", false),
    ) {
        (Some(bytes), Some(packets), Some(dropped), Some(overlimits)) => Ok(Qdisc {
            bytes,
            packets,
            dropped,
            overlimits,
        }),
        _ => Err(format!("unexpected `tc -s qdisc show dev {dev}`: {s}")),
    }
}

/// TCP's counters of namespace `ns` (from its /proc/net/snmp): (segments sent,
/// segments retransmitted).
fn tcp_counters(ns: &str) -> (u64, u64) {
    let snmp = in_ns(ns, &["cat", "/proc/net/snmp"]).unwrap_or_default();
    let tcp: Vec<Vec<&str>> = snmp
        .lines()
        .filter(|l| l.starts_with("Tcp:"))
        .map(|l| l.split_whitespace().collect())
        .collect();
    let get = |key: &str| -> u64 {
        match &tcp[..] {
            [names, values, ..] => names
                .iter()
                .position(|n| *n == key)
                .and_then(|i| values.get(i))
                .and_then(|v| v.parse().ok())
                .unwrap_or(0),
            _ => 0,
        }
    };
    (get("OutSegs"), get("RetransSegs"))
}

fn read_json(path: &Path) -> serde_json::Value {
    let t = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&t).expect("the world's JSON results")
}

/// The team options of both runs: RockSample RS(7,8), seed 3, from trial 5.
const TEAM: [&str; 4] = ["--seed", "3", "--trial", "5"];

/// A strict team across the bridge equals its in-process run.
fn clean_team(lab: &mut Lab) {
    let run = format!("{}-clean", lab.tag);
    let json = lab.dir.join("clean.json");
    let began = Instant::now();
    let team = [&TEAM[..], &["--episodes", "2"]].concat();
    lab.start_team(&run, 7447, &team, &["--json", &json.display().to_string()], &[]);
    let (took, problems) = lab.wait_team(began, Duration::from_secs(90), "the strict team across namespaces");
    assert!(
        problems.is_empty(),
        "the strict team across namespaces: {}",
        problems.join("\n")
    );
    let report = read_json(&json);
    common::assert_equals_in_process::<RockSample>(&report);
    let note = lab.procs[0].stdout();
    assert!(
        note.contains("offset its handshake estimated") && note.contains("clock offsets (world − robot"),
        "the world's report puts the robots' readings on its clock by estimated offsets: {note}"
    );
    // One clock under every namespace: the estimates say how far off a correction is.
    if let Some(line) = note.lines().find(|l| l.contains("clock offsets (world − robot")) {
        println!("clean: {}", line.trim());
    }
    println!(
        "clean: a strict team of {ROBOTS} robots completed 2 episodes across {} namespaces in {:.1} s \
         (world at {}), equal to the in-process run bit for bit",
        ROBOTS + 1,
        took.as_secs_f64(),
        lab.world_endpoint(7447)
    );
}

/// The stretches of the tolerant run, one real fault at a time with time to recover in
/// between: what is on, from when (seconds after its world starts).
const SCHEDULE: [(&str, f64); 7] = [
    ("no real fault", 0.0),
    ("loss on robot 0's link", 2.0),
    ("no real fault", 10.0),
    ("slow link of robot 1", 13.0),
    ("no real fault", 17.0),
    ("robot 2's link cut", 19.0),
    ("no real fault, all links back", 27.0),
];
/// The stretches of [`SCHEDULE`] with a real fault: the loss, the slow link, the cut.
const LOSS: usize = 1;
const SLOW: usize = 3;
const CUT: usize = 5;

/// What one stretch of the tolerant run saw (episodes by their end, in test time).
#[derive(Default)]
struct Stretch {
    episodes: usize,
    rounds: u64,
    without: [usize; ROBOTS],
}

/// A tolerant team under real and injected faults goes on and repairs.
fn faulty_team(lab: &mut Lab) {
    let run = format!("{}-faults", lab.tag);
    let json = lab.dir.join("faults.json");
    let phase = PHASE_TIMEOUT.to_string();
    let team = [
        &TEAM[..],
        &["--episodes", "1000000", "--tolerate-faults", "--phase-timeout", &phase],
    ]
    .concat();
    let stop_after = STOP_AFTER.to_string();
    let world = ["--json", &json.display().to_string(), "--stop-after", &stop_after];
    let (lossy, slow, cut) = (1, 2, 3);
    let at = |k: usize| SCHEDULE[k].1;
    let loss_how = match lab.loss {
        Loss::Netem => format!("a netem qdisc `loss {LOSS_PERCENT}%` on both ends of its veth pair"),
        Loss::Nft => format!(
            "nftables rules `meta l4proto tcp numgen random mod 100 < {LOSS_PERCENT} drop` on the ingress of each end \
             of its veth pair (this kernel has no netem)"
        ),
    };
    let mut summary = String::new();
    let _ = writeln!(
        summary,
        "faults of the tolerant run (REAL: made by the kernel on the namespaces' links, added and removed by this \
         test, one at a time; INJECTED: by fedaif's fault injector in each robot's transport, all the run):"
    );
    let _ = writeln!(
        summary,
        "  REAL      {:>4}-{:<4} s: loss of {LOSS_PERCENT}% of robot 0's TCP packets, both ways: {loss_how}. Zenoh runs \
         over TCP, so the kernel retransmits (a lost packet that was the last in flight costs Linux's minimum \
         retransmission timeout, 200 ms, and twice as much each time it is lost again): the application sees late \
         messages, never lost ones; a robot whose messages are later than the phase timeout is presumed dead",
        at(LOSS),
        at(LOSS + 1)
    );
    if lab.tbf {
        let _ = writeln!(
            summary,
            "  REAL      {:>4}-{:<4} s: slow link for robot 1, both ways: a tbf qdisc `{}` on both ends of its veth \
             pair. Messages queue behind the rate; packets that would wait longer than the latency bound are dropped \
             and TCP retransmits them: late messages again",
            at(SLOW),
            at(SLOW + 1),
            TBF.join(" ")
        );
    } else {
        let _ = writeln!(summary, "  (none)    slow link: this kernel has no tbf qdisc");
    }
    let _ = writeln!(
        summary,
        "  REAL      {:>4}-{:<4} s: robot 2's link cut (`ip link set {} down`, then up): nothing passes; the world \
         presumes robot 2 dead after the phase timeout ({PHASE_TIMEOUT} s) and the team goes on without it; when the \
         link returns TCP delivers what was queued, robot 2 says Hello again, is admitted and repairs",
        at(CUT),
        at(CUT + 1),
        lab.hosts[cut].dev
    );
    let _ = writeln!(
        summary,
        "  INJECTED  `{}` on every robot: of the blocks a robot receives, 10% are lost (repaired by requests to \
         teammates and to the world's archive), 20% delayed by 2 rounds (folded in late), 10% delivered twice (the \
         copy ignored), and each poll's blocks shuffled",
        INJECTED.join(" ")
    );
    print!("{summary}");

    let began = Instant::now();
    lab.start_team(&run, 7448, &team, &world, &INJECTED);
    let wait_until = |lab: &mut Lab, k: usize| -> f64 {
        while began.elapsed().as_secs_f64() < at(k) {
            let what = format!("the tolerant team, {}", SCHEDULE[k - 1].0);
            lab.check_running(&what);
            if lab.procs[0].status.is_some() {
                panic!("{what}: the world ended the run early\n{}", lab.tails());
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        began.elapsed().as_secs_f64()
    };
    let mut edges = vec![0.0];
    edges.push(wait_until(lab, LOSS));
    let tcp0 = tcp_counters(&lab.hosts[lossy].ns);
    lab.loss_on(lossy).expect("adding the loss");
    edges.push(wait_until(lab, LOSS + 1));
    let lost = lab.loss_off(lossy).expect("removing the loss");
    let tcp0 = delta(tcp0, tcp_counters(&lab.hosts[lossy].ns));
    edges.push(wait_until(lab, SLOW));
    let tcp1 = tcp_counters(&lab.hosts[slow].ns);
    if lab.tbf {
        lab.tbf_on(slow).expect("adding the slow link");
    }
    edges.push(wait_until(lab, SLOW + 1));
    let tbf = lab.tbf.then(|| lab.tbf_off(slow).expect("removing the slow link"));
    let tcp1 = delta(tcp1, tcp_counters(&lab.hosts[slow].ns));
    edges.push(wait_until(lab, CUT));
    lab.link(cut, false).expect("cutting robot 2's link");
    edges.push(wait_until(lab, CUT + 1));
    lab.link(cut, true).expect("restoring robot 2's link");
    let limit = Duration::from_secs_f64(STOP_AFTER + 45.0);
    let (world_took, problems) = lab.wait_team(began, limit, "the tolerant team under faults");
    edges.push(f64::MAX);

    // What the world found (it writes its results before its checks decide its exit).
    if !json.exists() {
        panic!("the world wrote no results: {}\n{}", problems.join("\n"), lab.tails());
    }
    let r = read_json(&json);
    let failures = r["failures"].as_array().expect("failures");
    let episodes = r["episodes"].as_array().expect("episodes");
    let res = &r["resilience"];
    let max_dev = episodes
        .iter()
        .map(|e| e["max_deviation"].as_f64().expect("a deviation"))
        .fold(0.0, f64::max);
    let mismatched = episodes
        .iter()
        .filter(|e| !e["ledger_mismatch"].as_array().unwrap().is_empty())
        .count();

    // The episodes by the time they ended, in this test's time: the world's clock starts
    // at its handshake, which ended `offset` after the start (less what writing its
    // report took at the end: a few milliseconds).
    let total = r["elapsed_s"].as_f64().expect("elapsed");
    let offset = (world_took.as_secs_f64() - total).max(0.0);
    let timeline = r["timeline"].as_array().expect("timeline");
    assert_eq!(timeline.len(), episodes.len());
    let mut stretches: [Stretch; SCHEDULE.len()] = Default::default();
    for (e, s) in episodes.iter().zip(timeline) {
        let end = offset + s["elapsed_s"].as_f64().unwrap();
        let k = edges
            .windows(2)
            .position(|w| end >= w[0] && end < w[1])
            .unwrap_or(SCHEDULE.len() - 1);
        let st = &mut stretches[k];
        st.episodes += 1;
        st.rounds += e["rounds"].as_u64().unwrap();
        let reported: Vec<u64> = e["reported"]
            .as_array()
            .unwrap()
            .iter()
            .filter_map(|v| v.as_u64())
            .collect();
        for (i, w) in st.without.iter_mut().enumerate() {
            if !reported.contains(&(i as u64)) {
                *w += 1;
            }
        }
    }
    let mut figures = String::new();
    let _ = writeln!(
        figures,
        "measured: {} episodes, {} rounds in {total:.1} s after the handshake ({offset:.2} s after the start); the \
         episodes by the stretch in which they ended:",
        episodes.len(),
        r["rounds"]
    );
    for (k, st) in stretches.iter().enumerate() {
        let secs = (edges[k + 1].min(offset + total) - edges[k].max(offset)).max(1e-9);
        let _ = writeln!(
            figures,
            "  {:<30} {:>4.1} s: {:>3} episodes, {:>4} rounds ({:>5.1} rounds/s); ended without the report of robot \
             0/1/2: {:?}",
            SCHEDULE[k].0,
            secs,
            st.episodes,
            st.rounds,
            st.rounds as f64 / secs,
            st.without
        );
    }
    let pct = |(all, lost): (u64, u64)| 100.0 * lost as f64 / all.max(1) as f64;
    let _ = writeln!(
        figures,
        "  real loss ({:?}) on robot 0's link: {} of {} packets lost going in ({:.1}%), {} of {} going out ({:.1}%); \
         robot 0's TCP retransmitted {} of the {} segments it sent meanwhile",
        lab.loss,
        lost[0].1,
        lost[0].0,
        pct(lost[0]),
        lost[1].1,
        lost[1].0,
        pct(lost[1]),
        tcp0.1,
        tcp0.0
    );
    if let Some(q) = tbf {
        let secs = edges[SLOW + 1] - edges[SLOW];
        let [out, inn] = q.map(|q| {
            format!(
                "{} packets, {:.0} kbit/s on average, {} held back by the rate, {} dropped",
                q.packets,
                q.bytes as f64 * 8.0 / 1e3 / secs,
                q.overlimits,
                q.dropped
            )
        });
        let _ = writeln!(
            figures,
            "  real slow link (tbf) of robot 1: out {out}; in {inn}; robot 1's TCP retransmitted {} of the {} segments \
             it sent meanwhile",
            tcp1.1, tcp1.0
        );
    }
    let _ = writeln!(
        figures,
        "  real cut of robot 2's link: down for {:.1} s; over the run the world presumed robots dead {} times and \
         admitted them again {} times",
        edges[CUT + 1] - edges[CUT],
        res["crashes"],
        res["recoveries"]
    );
    let rb = &res["robots"];
    let _ = writeln!(
        figures,
        "  injected: {} blocks lost, {} delayed, {} duplicated; repair: {} requests, {} blocks retransmitted by \
         robots, {} by the world's archive; {} repeats ignored; {} anticipated slots planned without",
        rb["dropped"],
        rb["delayed"],
        rb["duplicated"],
        rb["requests"],
        rb["retransmitted"],
        res["archive_answers"],
        rb["duplicates"],
        rb["skipped"]
    );
    let _ = writeln!(
        figures,
        "  after repair: largest |eta_robot - eta_central| over every episode and robot {max_dev:.3e} (f64, bound \
         1e-12); episodes with a ledger unlike the data log {mismatched}; the world's checks failed {} times",
        failures.len()
    );
    print!("{figures}");

    // Every process ended well, and after repair every belief is the centralized posterior.
    let context = format!("{summary}{figures}{}", lab.tails());
    assert!(problems.is_empty(), "{}\n{summary}{figures}", problems.join("\n"));
    assert!(
        failures.is_empty(),
        "the world's checks failed: {failures:?}\n{context}"
    );
    for e in episodes {
        let (trial, dev) = (&e["trial"], e["max_deviation"].as_f64().unwrap());
        assert!(
            dev <= 1e-12,
            "trial {trial}: |eta_robot - eta_central| = {dev:e} after repair\n{context}"
        );
        assert_eq!(
            e["ledger_mismatch"].as_array().unwrap().len(),
            0,
            "trial {trial}: ledgers\n{context}"
        );
        assert_eq!(
            e["improper"].as_array().unwrap().len(),
            0,
            "trial {trial}: improper\n{context}"
        );
        assert!(
            !e["reported"].as_array().unwrap().is_empty(),
            "trial {trial}: nobody reported\n{context}"
        );
    }
    assert_eq!(res["robots"]["improper"], 0, "{res}");

    // The faults were there and did what they should.
    assert!(
        stretches[0].episodes >= 1,
        "no episode before the real faults\n{context}"
    );
    assert!(lost[0].1 > 0 && lost[1].1 > 0, "the loss lost nothing\n{context}");
    assert!(tcp0.1 > 0, "robot 0's TCP retransmitted nothing under loss\n{context}");
    assert!(stretches[LOSS].episodes >= 1, "no episode ended under loss\n{context}");
    if let Some([out, inn]) = tbf {
        assert!(
            out.packets > 0 && inn.packets > 0,
            "nothing went through the slow link\n{context}"
        );
        assert!(
            out.overlimits + inn.overlimits > 0,
            "the slow link held nothing back\n{context}"
        );
        assert!(
            stretches[SLOW].episodes >= 1,
            "no episode ended on the slow link\n{context}"
        );
    }
    // The team went on while robot 2 was cut off: episodes ended without it.
    assert!(
        stretches[CUT].without[2] >= 1,
        "no episode ended without robot 2 while its link was cut: the team did not go on\n{context}"
    );
    assert!(res["crashes"].as_u64().unwrap() >= 1, "{context}");
    assert!(
        res["recoveries"].as_u64().unwrap() >= 1,
        "robot 2 was never admitted again\n{context}"
    );
    // Robot 2 came back: the last episode has every robot's report (checked above).
    let last = episodes.last().expect("episodes");
    assert_eq!(
        last["reported"].as_array().unwrap().len(),
        ROBOTS,
        "the last episode lacks a robot's report\n{context}"
    );
    for k in ["dropped", "delayed", "duplicated", "requests", "retransmitted"] {
        assert!(rb[k].as_u64().unwrap() > 0, "{k}: {rb}\n{context}");
    }
}

/// The change of TCP's counters (segments sent, retransmitted) from `a` to `b`.
fn delta(a: (u64, u64), b: (u64, u64)) -> (u64, u64) {
    (b.0.saturating_sub(a.0), b.1.saturating_sub(a.1))
}

/// Nothing of the test is left: namespaces, links, processes, files.
fn assert_nothing_left(tag: &str, dir: &Path) {
    let ns: Vec<String> = namespaces().into_iter().filter(|n| n.starts_with(tag)).collect();
    assert!(ns.is_empty(), "namespaces left: {ns:?}");
    let links: Vec<String> = root_links().into_iter().filter(|n| n.starts_with(tag)).collect();
    assert!(links.is_empty(), "links left: {links:?}");
    let procs = common::pids_with(&format!("--run {tag}"));
    assert!(procs.is_empty(), "processes left: {procs:?}");
    assert!(!dir.exists(), "{} left", dir.display());
    for d in [
        std::env::temp_dir(),
        PathBuf::from("/dev/shm"),
        PathBuf::from("/tmp/iceoryx2"),
    ] {
        for e in std::fs::read_dir(&d).into_iter().flatten().flatten() {
            let name = e.file_name().to_string_lossy().to_string();
            assert!(!name.contains(tag), "{} left", e.path().display());
        }
    }
}

/// The world and three robots on four hosts (network namespaces): a strict team equals
/// the in-process run; a tolerant one goes on under real link faults (loss, a slow link,
/// a cut) and injected ones and repairs to the centralized posterior.
#[test]
fn a_team_across_network_namespaces_survives_real_link_faults() {
    let began = Instant::now();
    let lab = match Lab::new() {
        Ok(lab) => lab,
        Err(Setup::Skip(why)) => {
            println!("SKIPPED: the network-namespace test of the Zenoh transport: {why}");
            return;
        }
        Err(Setup::Fail(why)) => panic!("building the test network: {why}"),
    };
    let (tag, dir) = (lab.tag.clone(), lab.dir.clone());
    println!(
        "network: {} hosts (namespaces {}-w, -r0..-r{}) on a bridge in {}, each by a veth pair; subnet {SUBNET}.0/24",
        ROBOTS + 1,
        tag,
        ROBOTS - 1,
        lab.hub
    );
    let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(move || {
        let mut lab = lab;
        clean_team(&mut lab);
        faulty_team(&mut lab);
    }));
    // The guard has run (on success and on failure): check what it left.
    assert_nothing_left(&tag, &dir);
    if let Err(panic) = outcome {
        std::panic::resume_unwind(panic);
    }
    println!(
        "nothing left: no namespace, link, process or file of {tag}; the test took {:.1} s",
        began.elapsed().as_secs_f64()
    );
}
