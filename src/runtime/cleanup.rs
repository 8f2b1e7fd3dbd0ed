//! Clean-up of what earlier fedaif runs left in iceoryx2's folders, bounded in time and
//! interruptible: half-created shared-memory files, node entries without a monitor, dead
//! nodes, unfinished services and services no live node uses, and the files of ports
//! whose processes are all gone (listeners, connections, data segments) that iceoryx2's
//! clean-up of dead nodes did not remove. Only names with fedaif's prefix are
//! touched, and nothing of a live process: a file or node entry is stale when the process
//! its name carries is gone, a half-created file also when it has stayed so for
//! [`STALE_AGE`], and a service when no node uses it (or it was never finished) and it is
//! older than that, or than [`DEAD_CREATOR_AGE`] when a dead node was making or using it.
//!
//! The layout (iceoryx2 0.10, Linux): shared memory in `/dev/shm/fedaif_<hash>_<ids>.<kind>`
//! (`.data`, `.connection`, `.dynamic`, `.event_mgmt`, ...), node entries in
//! `/tmp/iceoryx2/nodes/<node id>/` beside their monitor `fedaif_<node id>.node_monitor`,
//! static service files in `/tmp/iceoryx2/services/`. Node and port ids are 128-bit
//! numbers whose bits 64 to 95 are the pid of the process that made them. A
//! shared-memory file is write-only until its creator has initialized it: one that stays
//! so belongs to a creator that died, and iceoryx2 itself would wait for it forever.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant, SystemTime};

use iceoryx2::prelude::*;

use super::iox2::{PREFIX, cleanup_dead_nodes, config};

/// How long a half-created file or entry of a live process may stay so before it counts
/// as stale (creating one takes microseconds).
pub const STALE_AGE: Duration = Duration::from_secs(10);

/// How long a launcher or world waits for the clean-up before it starts its run anyway.
pub const CLEANUP_LIMIT: Duration = Duration::from_secs(10);

/// The shared-memory folder iceoryx2 uses on Linux.
pub const SHM_DIR: &str = "/dev/shm";

/// What a clean-up removed, and what it could not.
#[derive(Debug, Default, Clone)]
pub struct Cleaned {
    /// Half-created files removed: shared memory and unfinished service files.
    pub half_created: usize,
    /// Files of ports whose processes are gone (listeners, connections, data segments).
    pub dead_ports: usize,
    /// Node entries without a monitor or details removed.
    pub orphan_nodes: usize,
    /// Dead nodes removed by iceoryx2 (with their ports and connections).
    pub dead_nodes: usize,
    /// Services that no node uses any more, removed.
    pub orphan_services: usize,
    /// What could not be removed, and why.
    pub left: Vec<(PathBuf, String)>,
}

impl Cleaned {
    /// Anything removed at all.
    pub fn removed(&self) -> usize {
        self.half_created + self.dead_ports + self.orphan_nodes + self.dead_nodes + self.orphan_services
    }

    /// Whether `result`, a removal of `path`, removed it: a path already gone was not,
    /// and any other failure is recorded in [`Cleaned::left`].
    fn gone(&mut self, path: &Path, result: std::io::Result<()>) -> bool {
        match result {
            Ok(()) => true,
            Err(err) if err.kind() == std::io::ErrorKind::NotFound => false,
            Err(err) => {
                self.left.push((path.to_path_buf(), err.to_string()));
                false
            }
        }
    }
}

/// [`PREFIX`] as text.
const PREFIX_STR: &str = match std::str::from_utf8(PREFIX) {
    Ok(p) => p,
    Err(_) => panic!("the iceoryx2 file prefix is ASCII"),
};

/// How a bounded clean-up ended.
#[derive(Debug)]
pub enum Outcome {
    /// Finished in time.
    Done(Cleaned),
    /// Still running at the limit (it goes on in the background; the run starts anyway).
    TimedOut(Duration),
    /// `stop` was raised (SIGINT or SIGTERM) while waiting.
    Interrupted,
}

/// The one line to print when something is left that fedaif cannot remove.
pub const BY_HAND: &str = "when no fedaif team runs, remove them by hand: rm -rf /dev/shm/fedaif_* /tmp/iceoryx2/fedaif_* /tmp/iceoryx2/nodes/*fedaif* /tmp/iceoryx2/services/fedaif_*, and node folders under /tmp/iceoryx2/nodes/ that hold fedaif_ files";

/// Clean up after earlier runs for at most `limit`, returning early when `stop` is raised.
/// The work runs on its own thread: a clean-up stuck inside iceoryx2 never holds up the
/// caller beyond `limit`.
pub fn clean_earlier_runs(limit: Duration, stop: &AtomicBool) -> Outcome {
    let (tx, rx) = std::sync::mpsc::channel();
    let spawned = std::thread::Builder::new()
        .name("fedaif-cleanup".into())
        .spawn(move || {
            let _ = tx.send(clean_now());
        });
    if spawned.is_err() {
        return Outcome::Done(clean_now());
    }
    let start = Instant::now();
    loop {
        if stop.load(Ordering::Relaxed) {
            return Outcome::Interrupted;
        }
        let left = limit.saturating_sub(start.elapsed());
        if left.is_zero() {
            return Outcome::TimedOut(limit);
        }
        match rx.recv_timeout(left.min(Duration::from_millis(20))) {
            Ok(c) => return Outcome::Done(c),
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {}
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => return Outcome::Done(Cleaned::default()),
        }
    }
}

/// Report a bounded clean-up's outcome in at most two lines (`who` names the caller).
pub fn report(who: &str, outcome: &Outcome) {
    match outcome {
        Outcome::Done(c) => {
            if c.removed() > 0 {
                tracing::info!(
                    "{who}: removed what earlier runs left: {} dead iceoryx2 node(s), {} half-removed node entries, {} half-created file(s), {} file(s) of dead ports, {} unused service(s)",
                    c.dead_nodes,
                    c.orphan_nodes,
                    c.half_created,
                    c.dead_ports,
                    c.orphan_services
                );
            }
            if let Some((path, why)) = c.left.first() {
                tracing::warn!(
                    "{who}: could not remove {} file(s) left by earlier runs (first: {}: {why}); {BY_HAND}",
                    c.left.len(),
                    path.display()
                );
            }
        }
        Outcome::TimedOut(limit) => tracing::warn!(
            "{who}: cleaning up after earlier runs took longer than {:.0} s; starting anyway ({BY_HAND})",
            limit.as_secs_f64()
        ),
        Outcome::Interrupted => {}
    }
}

/// Every step, at once, on the calling thread.
pub fn clean_now() -> Cleaned {
    let mut c = Cleaned::default();
    remove_half_created(Path::new(SHM_DIR), &mut c);
    let root = config().global.root_path().to_string();
    let nodes = Path::new(&root).join("nodes");
    // Read before iceoryx2 removes the dead nodes' entries, which hold them.
    let dead_tags = services_of_dead_nodes(&nodes);
    remove_orphan_nodes(&nodes, false, &mut c);
    match cleanup_dead_nodes() {
        Ok(n) => c.dead_nodes = n,
        // What iceoryx2 could not remove, the next step does, or reports.
        Err(e) => tracing::debug!("iceoryx2's clean-up of dead nodes: {e}"),
    }
    remove_orphan_nodes(&nodes, true, &mut c);
    let services = Path::new(&root).join("services");
    remove_half_created_services(&services, &dead_tags, &mut c);
    remove_orphan_services(&services, &dead_tags, &mut c);
    remove_dead_ports(Path::new(&root), &[".event"], &mut c);
    remove_dead_ports(Path::new(SHM_DIR), &[".event_mgmt", ".connection", ".data"], &mut c);
    c
}

/// How old a half-created or unused service that a dead node was creating or opening
/// must be before it is removed: its creator, if alive, finished long before (creating
/// one takes microseconds), and the dead one never will.
pub const DEAD_CREATOR_AGE: Duration = Duration::from_millis(250);

/// The services dead nodes had tags for, as seen by every clean-up of this process: the
/// first one (a launcher's, at its start) sees the tags before iceoryx2 removes the dead
/// nodes, the last one (at its end) removes what was then too young to remove.
static DEAD_TAGS: std::sync::Mutex<std::collections::BTreeSet<String>> =
    std::sync::Mutex::new(std::collections::BTreeSet::new());

/// The hashes of the services that nodes of processes that are gone were creating or
/// using (a node writes a service's tag into its entry before it creates or opens it),
/// with those earlier clean-ups of this process saw.
fn services_of_dead_nodes(nodes: &Path) -> std::collections::BTreeSet<String> {
    let mut seen = DEAD_TAGS.lock().unwrap_or_else(|e| e.into_inner());
    seen.extend(dead_tags_now(nodes));
    seen.clone()
}

fn dead_tags_now(nodes: &Path) -> std::collections::BTreeSet<String> {
    let mut tags = std::collections::BTreeSet::new();
    let Ok(entries) = std::fs::read_dir(nodes) else {
        return tags;
    };
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let Ok(id) = name.parse::<u128>() else {
            continue;
        };
        if alive(pid_of(id)) {
            continue;
        }
        let Ok(files) = std::fs::read_dir(e.path()) else {
            continue;
        };
        for f in files.flatten() {
            let f = f.file_name().to_string_lossy().into_owned();
            if let Some(hash) = f.strip_prefix(PREFIX_STR).and_then(|r| r.strip_suffix(".service_tag")) {
                tags.insert(hash.to_string());
            }
        }
    }
    tags
}

/// Whether a service no node uses, whose static file `meta` describes, is abandoned:
/// older than [`STALE_AGE`], or than [`DEAD_CREATOR_AGE`] when a dead node had its tag.
fn abandoned(meta: &std::fs::Metadata, hash: &str, dead_tags: &std::collections::BTreeSet<String>) -> bool {
    let a = age(meta);
    a >= STALE_AGE || (a >= DEAD_CREATOR_AGE && dead_tags.contains(hash))
}

/// Remove fedaif's static service files that were never finished (still writable: iceoryx2
/// makes them read-only once written), abandoned by their creator ([`abandoned`]). Nothing
/// else of such a service exists yet, and iceoryx2 would make everyone who opens it wait.
fn remove_half_created_services(services: &Path, dead_tags: &std::collections::BTreeSet<String>, c: &mut Cleaned) {
    use std::os::unix::fs::PermissionsExt;
    let Ok(entries) = std::fs::read_dir(services) else {
        return;
    };
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let Some(hash) = name.strip_prefix(PREFIX_STR).and_then(|r| r.strip_suffix(".service")) else {
            continue;
        };
        let Ok(meta) = e.metadata() else {
            continue;
        };
        if !meta.is_file() || meta.permissions().mode() & 0o200 == 0 || !abandoned(&meta, hash, dead_tags) {
            continue;
        }
        let path = e.path();
        c.half_created += usize::from(c.gone(&path, std::fs::remove_file(&path)));
    }
}

/// Remove the files of ports every process of which is gone, after iceoryx2's clean-up
/// of dead nodes (which removes them when it can): event listeners'
/// (`fedaif_<listener id>.event` in iceoryx2's folder, `fedaif_<hash>_<listener id>.event_mgmt`
/// in shared memory), connections between two dead ports
/// (`fedaif_<hash>_<publisher id>_<subscriber id>.connection`) and dead publishers' data
/// segments (`fedaif_<hash>_<publisher id>.data`). A process killed while it created a
/// port, or a clean-up cut short (a 256-robot team's takes longer than
/// [`CLEANUP_LIMIT`], and its process may exit first), leaves them where nothing else
/// looks: thousands of connections, hundreds of MB, after a team of 256. A live
/// subscriber that later fails to connect to such a dead publisher reads on (see
/// `Iox2::drain`).
fn remove_dead_ports(dir: &Path, suffixes: &[&str], c: &mut Cleaned) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if !is_ours(&name) || !suffixes.iter().any(|s| name.ends_with(s)) {
            continue;
        }
        // A socket or a shared-memory file, never a folder.
        if e.file_type().is_ok_and(|t| t.is_dir()) {
            continue;
        }
        let mut ids = ids_in(&name).peekable();
        if ids.peek().is_none() || ids.any(|id| alive(pid_of(id))) {
            continue;
        }
        let path = e.path();
        c.dead_ports += usize::from(c.gone(&path, std::fs::remove_file(&path)));
    }
}

/// Whether process `pid` runs (a zombie, dead but not yet reaped, does not).
fn alive(pid: u32) -> bool {
    if pid == 0 {
        return false;
    }
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        // The state follows the command name, which is in parentheses.
        Ok(stat) => stat
            .rsplit_once(')')
            .is_none_or(|(_, rest)| !rest.trim_start().starts_with(['Z', 'X'])),
        Err(_) => false,
    }
}

/// The pid carried by an iceoryx2 node or port id (bits 64 to 95).
fn pid_of(id: u128) -> u32 {
    (id >> 64) as u32
}

/// The ids (decimal numbers of 20 digits or more) in a file name.
fn ids_in(name: &str) -> impl Iterator<Item = u128> + '_ {
    name.split(['_', '.'])
        .filter(|p| p.len() >= 20 && p.bytes().all(|b| b.is_ascii_digit()))
        .filter_map(|p| p.parse::<u128>().ok())
}

fn age(meta: &std::fs::Metadata) -> Duration {
    meta.modified()
        .ok()
        .and_then(|m| SystemTime::now().duration_since(m).ok())
        .unwrap_or(Duration::ZERO)
}

fn is_ours(name: &str) -> bool {
    name.as_bytes().starts_with(PREFIX)
}

/// Remove fedaif's shared-memory files that were never initialized (still write-only):
/// those of a port whose process is gone at once, the rest after [`STALE_AGE`].
fn remove_half_created(dir: &Path, c: &mut Cleaned) {
    use std::os::unix::fs::PermissionsExt;
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if !is_ours(&name) {
            continue;
        }
        let Ok(meta) = e.metadata() else {
            continue;
        };
        if !meta.is_file() || meta.permissions().mode() & 0o400 != 0 {
            continue;
        }
        let port_file = name.ends_with(".connection") || name.ends_with(".data");
        let dead_owner = port_file && ids_in(&name).any(|id| !alive(pid_of(id)));
        if dead_owner || age(&meta) >= STALE_AGE {
            let path = e.path();
            c.half_created += usize::from(c.gone(&path, std::fs::remove_file(&path)));
        }
    }
}

/// Remove the node entries of processes that are gone which iceoryx2 cannot clean: with
/// `all` false, those without a monitor (iceoryx2 lists nodes by their monitors) or
/// without a details file (iceoryx2 needs it to find the node's files) — a node killed
/// while it was created or removed; with `all` true, every one still there after
/// iceoryx2's own clean-up (a monitor iceoryx2 does not see as dead). Only entries
/// whose process is gone (no one will finish them) and that hold fedaif files or none;
/// the services they were registered in are removed once no node uses them
/// ([`remove_orphan_services`]).
fn remove_orphan_nodes(nodes: &Path, all: bool, c: &mut Cleaned) {
    let Ok(entries) = std::fs::read_dir(nodes) else {
        return;
    };
    // Node ids: entry folders `<id>`, and monitors `fedaif_<id>.node_monitor*`.
    let mut ids = std::collections::BTreeSet::new();
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let id = name
            .strip_prefix(PREFIX_STR)
            .and_then(|r| r.split('.').next())
            .unwrap_or(&name)
            .to_string();
        if let Ok(n) = id.parse::<u128>() {
            ids.insert((n, id));
        }
    }
    for (id, name) in ids {
        if alive(pid_of(id)) {
            continue;
        }
        let dir = nodes.join(&name);
        let monitor = nodes.join(format!("{PREFIX_STR}{name}.node_monitor"));
        if !all && monitor.exists() && dir.join(format!("{PREFIX_STR}node.details")).exists() {
            continue; // a dead node iceoryx2 cleans
        }
        let files: Vec<String> = std::fs::read_dir(&dir)
            .map(|rd| {
                rd.flatten()
                    .map(|f| f.file_name().to_string_lossy().into_owned())
                    .collect()
            })
            .unwrap_or_default();
        if !files.iter().all(|f| is_ours(f)) {
            continue; // another program's node (other prefix)
        }
        let mut removed = c.gone(&dir, std::fs::remove_dir_all(&dir));
        for suffix in ["node_monitor", "node_monitor_owner_lock", "node_monitor_context"] {
            let f = nodes.join(format!("{PREFIX_STR}{name}.{suffix}"));
            removed |= c.gone(&f, std::fs::remove_file(&f));
        }
        c.orphan_nodes += usize::from(removed);
    }
}

/// Remove fedaif services that no existing node uses (or whose dynamic part was never
/// created) and that are [`abandoned`].
fn remove_orphan_services(services: &Path, dead_tags: &std::collections::BTreeSet<String>, c: &mut Cleaned) {
    let cfg = config();
    let mut orphans = Vec::new();
    let listed = ipc::Service::list(&cfg, |s| {
        let hash = s.static_details.service_hash().to_string();
        if s.dynamic_details.as_ref().is_none_or(|d| d.nodes.is_empty())
            && std::fs::metadata(services.join(format!("{PREFIX_STR}{hash}.service")))
                .is_ok_and(|m| abandoned(&m, &hash, dead_tags))
        {
            use iceoryx2::service::messaging_pattern::MessagingPattern as P;
            use iceoryx2::service::static_config::messaging_pattern::MessagingPattern as S;
            let pattern = match s.static_details.messaging_pattern() {
                S::PublishSubscribe(_) => P::PublishSubscribe,
                S::Event(_) => P::Event,
                S::RequestResponse(_) => P::RequestResponse,
                S::Blackboard(_) => P::Blackboard,
                _ => return CallbackProgression::Continue,
            };
            orphans.push((*s.static_details.name(), pattern));
        }
        CallbackProgression::Continue
    });
    if listed.is_err() || orphans.is_empty() {
        return;
    }
    let Ok(node) = NodeBuilder::new()
        .name(&NodeName::new("fedaif-cleanup").expect("a valid node name"))
        .config(&cfg)
        .create::<ipc::Service>()
    else {
        return;
    };
    for (name, pattern) in orphans {
        // SAFETY: the contract is that no process uses the service: no existing node is
        // registered in it, and it was created longer ago than any creator takes to
        // register its node.
        match unsafe { node.force_remove_service(&name, pattern) } {
            Ok(_) => c.orphan_services += 1,
            Err(e) => c.left.push((PathBuf::from(name.as_str()), format!("{e:?}"))),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A fresh, empty scratch folder of this test process.
    fn scratch(what: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("fedaif-cleanup-{what}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    /// A port or node id of pid 0, which is never alive, and one of this process.
    fn dead_and_live() -> (u128, u128) {
        (5u128 << 96, (u128::from(std::process::id()) << 64) | 1)
    }

    #[test]
    fn ids_carry_the_pid_in_bits_64_to_95() {
        // A port id of pid 3036 as it appears in a connection file's name.
        let id: u128 = (7u128 << 96) | (3036u128 << 64) | (123u128 << 32) | 11149;
        let name = format!(
            "fedaif_b9fc73e5c1f646968758453273c6c65cb372831b_{id}_{}.connection",
            id + 1
        );
        let pids: Vec<u32> = ids_in(&name).map(pid_of).collect();
        assert_eq!(pids, vec![3036, 3036]);
        assert!(ids_in("fedaif_9204dd18_node.0_10_0.global_mgmt").next().is_none());
    }

    #[test]
    fn only_write_only_files_of_fedaif_are_removed() {
        use std::os::unix::fs::PermissionsExt;
        let dir = scratch("unit");
        let (dead, live) = dead_and_live();
        let files = [
            (format!("fedaif_aa_{dead}_{live}.connection"), 0o200, true),
            (format!("fedaif_aa_{live}_{live}.connection"), 0o200, false),
            (format!("fedaif_aa_{dead}_{live}.connection.ok"), 0o600, false),
            (format!("other_aa_{dead}_{live}.connection"), 0o200, false),
        ];
        for (name, mode, _) in &files {
            let p = dir.join(name);
            std::fs::write(&p, b"").unwrap();
            std::fs::set_permissions(&p, std::fs::Permissions::from_mode(*mode)).unwrap();
        }
        let mut c = Cleaned::default();
        remove_half_created(&dir, &mut c);
        for (name, _, removed) in &files {
            assert_eq!(!dir.join(name).exists(), *removed, "{name}");
        }
        assert_eq!(c.half_created, 1);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    fn file_with(path: &Path, mode: u32, age: Duration) {
        use std::os::unix::fs::PermissionsExt;
        let f = std::fs::File::create(path).unwrap();
        f.set_modified(SystemTime::now() - age).unwrap();
        std::fs::set_permissions(path, std::fs::Permissions::from_mode(mode)).unwrap();
    }

    #[test]
    fn unfinished_services_go_when_a_dead_node_was_making_them_or_when_old() {
        let dir = scratch("services");
        let nodes = dir.join("nodes");
        let services = dir.join("services");
        let (dead, live) = dead_and_live();
        for (id, tag) in [(dead, "aaa"), (dead, "eee"), (live, "bbb")] {
            std::fs::create_dir_all(nodes.join(id.to_string())).unwrap();
            std::fs::write(
                nodes.join(id.to_string()).join(format!("fedaif_{tag}.service_tag")),
                b"",
            )
            .unwrap();
        }
        let tags = dead_tags_now(&nodes);
        assert_eq!(tags.iter().map(String::as_str).collect::<Vec<_>>(), ["aaa", "eee"]);
        std::fs::create_dir_all(&services).unwrap();
        let s = Duration::from_secs;
        let files = [
            ("fedaif_aaa.service", 0o600, s(2), true),   // a dead node's, unfinished
            ("fedaif_bbb.service", 0o600, s(2), false),  // a live node's, young
            ("fedaif_ccc.service", 0o600, s(20), true),  // nobody's, old
            ("fedaif_ddd.service", 0o400, s(20), false), // finished (read-only)
            ("fedaif_eee.service", 0o600, Duration::ZERO, false), // just made
            ("other_fff.service", 0o600, s(20), false),  // not fedaif's
        ];
        for (name, mode, age, _) in &files {
            file_with(&services.join(name), *mode, *age);
        }
        let mut c = Cleaned::default();
        remove_half_created_services(&services, &tags, &mut c);
        for (name, _, _, removed) in &files {
            assert_eq!(!services.join(name).exists(), *removed, "{name}");
        }
        assert_eq!(c.half_created, 2);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn ports_of_dead_processes_are_removed() {
        let dir = scratch("ports");
        let (dead, live) = dead_and_live();
        let hash = "b9fc73e5c1f646968758453273c6c65cb372831b";
        let files = [
            (format!("fedaif_{dead}.event"), true),
            (format!("fedaif_{live}.event"), false),
            (format!("fedaif_{hash}_{dead}.event_mgmt"), true),
            (format!("fedaif_{hash}_{live}.event_mgmt"), false),
            (format!("fedaif_{hash}_{dead}_{dead}.connection"), true),
            (format!("fedaif_{hash}_{dead}_{live}.connection"), false),
            (format!("fedaif_{hash}_{live}_{dead}.connection"), false),
            (format!("fedaif_{hash}_{dead}.data"), true),
            (format!("fedaif_{hash}_{live}.data"), false),
            (format!("fedaif_{hash}_{dead}.dynamic"), false),
            (format!("fedaif_{dead}.node_monitor"), false),
            (format!("other_{dead}.event"), false),
            ("fedaif_notanid.event".to_string(), false),
        ];
        for (name, _) in &files {
            std::fs::write(dir.join(name), b"").unwrap();
        }
        let mut c = Cleaned::default();
        remove_dead_ports(&dir, &[".event"], &mut c);
        remove_dead_ports(&dir, &[".event_mgmt", ".connection", ".data"], &mut c);
        for (name, removed) in &files {
            assert_eq!(!dir.join(name).exists(), *removed, "{name}");
        }
        assert_eq!(c.dead_ports, 4);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
