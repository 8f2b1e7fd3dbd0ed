//! The world's side of a team: it owns the truth, announces each round and its
//! commitment order, takes each robot's action and returns its observation, and keeps
//! the data log from which the centralized posterior is computed; it never sends a
//! robot the truth. It runs [`crate::round::play_episode`], the round loop the
//! in-process experiment runs, with the robots reached through messages. It also
//! watches the increment blocks on the team's topic, so that it can count them, their
//! sizes, and the ones that fail validation, and keeps every realized block of the
//! episode, the archive from which it tells the robots what exists (the manifest after
//! each round) and answers repair requests that the robots could not satisfy among
//! themselves.
//!
//! In tolerant mode ([`TeamSpec::tolerant`]) a robot that stays silent for the phase
//! timeout is presumed dead and the team goes on without it (its commitment slot and its
//! actions are skipped); a robot that says Hello again (restarted) is admitted at the
//! next round start, and rebuilds the shared belief by repair. The centralized posterior
//! it is checked against counts the observations of every realized message that was
//! published (a robot killed mid-round never published those of that round).

mod report;
mod server;
mod watch;

pub use report::{Clocks, EpisodeReport, Histograms, KindStats, Resilience, Sample, WorldReport, resilience_summary};

use std::collections::{BTreeMap, BTreeSet};
use std::time::{Duration, Instant};

use super::protocol::{Body, Handshake, Kind, Message, Start, id_digest, monotonic_ns};
use super::spec::Phase;
use super::{RuntimeError, TeamSpec};
use crate::family::ConjugateFamily;
use crate::round::{Referee, RoundInfo, play_episode};
use crate::testbed::{Testbed, TestbedWorld};
use crate::wire::BlockKind;
use server::{Member, Remote, Server, other_settings};
use watch::Watch;

/// The end of a round at the world: collect the robots' RoundDone, wait until the
/// realized messages they published are seen, announce the manifest, record latencies.
fn end_round<T: Testbed>(r: &mut Remote<'_, '_, T>, info: &RoundInfo) -> Result<(), RuntimeError> {
    let sv = &mut *r.sv;
    let round = sv.spec.global_round(sv.episode, info.round);
    // Closes the round's span, opened at its start (drops after "round end").
    let _round = super::trace::closing();
    let _span = super::trace::span("round end", Some(round));
    let alive = sv.alive();
    let done = sv.collect(
        r.t,
        &|| format!("end of round {round}"),
        &alive,
        Kind::RoundDone,
        round,
        &|_| true,
    )?;
    let mut reports = BTreeMap::new();
    for (&robot, c) in &done {
        if let Body::RoundDone(d) = &c.body {
            sv.members[usize::from(robot)].current = d.report.counters;
            reports.insert(robot, *d);
        }
    }
    // Every robot that finished the round published its realized message before saying
    // so: wait until the world has seen them, then announce.
    let finished: Vec<u16> = info
        .order
        .iter()
        .map(|&i| i as u16)
        .filter(|i| reports.contains_key(i))
        .collect();
    let wait_until = Instant::now() + sv.spec.timeout(Phase::Fusion);
    while finished.iter().any(|&i| !sv.w.has_realized(i, round)) && Instant::now() < wait_until {
        sv.pump(r.t, Duration::from_millis(5))?;
    }
    let manifest = sv.w.manifest(round);
    sv.manifests.insert(round, manifest.clone());
    for i in sv.alive() {
        let body = Body::Manifest(manifest.clone());
        sv.send(r.t, &Message::new(i, sv.team(), round, body))?;
    }
    // Latencies of complete rounds only (a robot that died took its timestamps with it).
    let coordinated = matches!(sv.spec.arm().planning, crate::experiment::Planning::Coordinated(_));
    // A robot's reading on the world's clock (as it is when every process reads one).
    let on_world = |i: usize, t: u64| match sv.clocks {
        Clocks::Shared => Some(t),
        Clocks::Estimated => sv.members[i].clock.map(|c| c.to_world(t)),
    };
    if coordinated && info.order.iter().all(|i| reports.contains_key(&(*i as u16))) {
        // (receipt of the last predecessor's message, publish of its own), robot by robot.
        let times: Option<Vec<(u64, u64)>> = info
            .order
            .iter()
            .map(|&i| {
                let d = &reports[&(i as u16)];
                Some((on_world(i, d.t_recv_ns)?, on_world(i, d.t_send_ns)?))
            })
            .collect();
        if let Some(times) = times {
            if let Some(&(_, last)) = times.last() {
                sv.w.hist
                    .commitment
                    .saturating_record(last.saturating_sub(r.round_start));
            }
            for w in times.windows(2) {
                sv.w.hist.hop.saturating_record(w[1].0.saturating_sub(w[0].1));
            }
        }
    }
    for d in reports.values() {
        sv.w.hist.fusion.saturating_record(d.fuse_ns);
    }
    Ok(())
}

/// Handshake: answer every Hello with Start until every robot is Ready.
fn handshake<T: Testbed>(
    sv: &mut Server<'_, T>,
    t: &mut dyn super::Transport,
    referee: &Referee<T>,
) -> Result<(), RuntimeError> {
    let spec = sv.spec;
    let _span = super::trace::span("handshake", None);
    let n = spec.robots();
    let team = spec.team();
    let deadline = Instant::now() + spec.startup_timeout();
    let mut ready = BTreeSet::new();
    // The robots that were sent Start: each roster goes to all of them.
    let mut started: Vec<u16> = Vec::new();
    while ready.len() < n {
        if Instant::now() > deadline {
            let missing: Vec<usize> = (0..n).filter(|i| !ready.contains(&(*i as u16))).collect();
            return Err(RuntimeError::Timeout {
                who: "the world".into(),
                waiting_for: format!("robots {missing:?} to connect"),
            });
        }
        sv.pump(t, Duration::from_millis(20))?;
        for r in 0..team {
            while let Some(msg) = sv.w.pop(Kind::Hello, r, None, &|_| true) {
                let hello_received_ns = monotonic_ns();
                let Body::Hello(hello) = msg.body else {
                    unreachable!("kind checked")
                };
                if !sv.authentic(r, &hello) {
                    continue;
                }
                if hello.fingerprint != spec.fingerprint() {
                    return Err(other_settings(r));
                }
                sv.admit_publisher(r, &hello);
                if !started.contains(&r) {
                    started.push(r);
                }
                sv.announce(t, &started)?;
                let state = referee.world().state(usize::from(r));
                sv.send(
                    t,
                    &Message::new(
                        r,
                        team,
                        0,
                        Body::Start(Start {
                            rejoin: false,
                            nonce: hello.nonce,
                            clock: Handshake {
                                hello_sent_ns: hello.sent_ns,
                                hello_received_ns,
                                sent_ns: monotonic_ns(),
                            },
                            state,
                        }),
                    ),
                )?;
                sv.members[usize::from(r)].nonce = hello.nonce;
                sv.members[usize::from(r)].pid = hello.pid;
            }
            if let Some(msg) = sv.w.pop(Kind::Ready, r, None, &|_| true) {
                ready.insert(r);
                let m = &mut sv.members[usize::from(r)];
                m.alive = true;
                if let Body::Ready(clock) = msg.body {
                    m.clock = Some(clock);
                }
            }
        }
    }
    Ok(())
}

/// Run the world of the team described by `spec` until the episodes end.
pub fn run_world<T: Testbed>(t: &mut dyn super::Transport, spec: &TeamSpec<T>) -> Result<WorldReport, RuntimeError> {
    run_world_for(t, spec, None)
}

/// [`run_world`], ending early after the episode during which `stop_after` has passed.
pub fn run_world_for<T: Testbed>(
    t: &mut dyn super::Transport,
    spec: &TeamSpec<T>,
    stop_after: Option<Duration>,
) -> Result<WorldReport, RuntimeError> {
    run_world_watched(t, spec, stop_after, &mut |_| {})
}

/// How far a run has got, after each episode (for a progress display).
#[derive(Debug, Clone, Copy, Default)]
pub struct Progress {
    /// Episodes completed.
    pub episodes: u64,
    /// Rounds completed.
    pub rounds: u64,
    /// Time since the handshake.
    pub elapsed: Duration,
    /// Robots presumed dead so far (tolerant runs).
    pub crashes: u64,
    /// Robots admitted again so far.
    pub recoveries: u64,
    /// Repair requests seen so far.
    pub requests: u64,
    /// Retransmitted blocks seen so far.
    pub retransmitted: u64,
}

/// [`run_world_for`], calling `progress` after every episode.
pub fn run_world_watched<T: Testbed>(
    t: &mut dyn super::Transport,
    spec: &TeamSpec<T>,
    stop_after: Option<Duration>,
    progress: &mut dyn FnMut(Progress),
) -> Result<WorldReport, RuntimeError> {
    run_world_clocked(t, spec, stop_after, Clocks::Shared, progress)
}

/// [`run_world_watched`], reading the commitment phase and hop on `clocks`.
pub fn run_world_clocked<T: Testbed>(
    t: &mut dyn super::Transport,
    spec: &TeamSpec<T>,
    stop_after: Option<Duration>,
    clocks: Clocks,
    progress: &mut dyn FnMut(Progress),
) -> Result<WorldReport, RuntimeError> {
    let n = spec.robots();
    let mut sv = Server {
        clocks,
        spec,
        w: Watch::new(spec.config(), spec.team()),
        members: vec![Member::default(); n],
        asked: BTreeMap::new(),
        manifests: BTreeMap::new(),
        res: Default::default(),
        running: false,
        episode: 0,
        unauthenticated_hellos: 0,
    };
    handshake(&mut sv, t, &Referee::<T>::new(spec.config(), spec.seed(), spec.trial()))?;
    sv.running = true;
    let began = Instant::now();
    let mut episodes = Vec::with_capacity(spec.episodes().min(1 << 16) as usize);
    let mut total_rounds = 0u64;
    let mut interrupted = false;
    let mut timeline = Vec::new();
    for e in 0..spec.episodes() {
        let mut referee = Referee::<T>::new(spec.config(), spec.seed(), spec.trial() + e);
        sv.episode = e;
        sv.w.first_round = spec.global_round(e, 0);
        sv.w.archive.clear();
        sv.manifests.clear();
        sv.asked.clear();
        let played = play_episode(
            &mut referee,
            &mut Remote {
                sv: &mut sv,
                t: &mut *t,
                round_start: 0,
                step_start: None,
            },
        )
        .and_then(|rounds| {
            let last = e + 1 == spec.episodes() || stop_after.is_some_and(|d| began.elapsed() >= d);
            Ok((rounds, last, end_episode(&mut sv, t, &mut referee, e, rounds, last)?))
        });
        // A termination request ends the run with the report of the episodes completed.
        let (rounds, last, episode) = match played {
            Err(e) if e.is_interrupted() => {
                interrupted = true;
                break;
            }
            r => r?,
        };
        total_rounds += u64::from(rounds);
        episodes.push(episode);
        timeline.push(sample(&sv, episodes.len() as u64, total_rounds, began.elapsed()));
        progress(Progress {
            episodes: episodes.len() as u64,
            rounds: total_rounds,
            elapsed: began.elapsed(),
            crashes: sv.res.crashes,
            recoveries: sv.res.recoveries,
            requests: sv.w.requests_seen,
            retransmitted: sv.w.retransmitted_seen,
        });
        if last {
            break;
        }
    }
    let mut res = sv.res.clone();
    res.retransmitted_seen = sv.w.retransmitted_seen;
    res.relays_unseen = sv.w.relays_unseen;
    res.requests_seen = sv.w.requests_seen;
    for m in &sv.members {
        let mut mine = m.earlier;
        mine.add(&m.current);
        res.robots.add(&mine);
        res.per_robot.push(mine);
    }
    Ok(WorldReport {
        episodes,
        rounds: total_rounds,
        kinds: sv.w.kinds,
        rejected_blocks: sv.w.rejected_blocks,
        rejected_by_cause: sv.w.rejected_by_cause,
        rejected_control: sv.w.rejected_control,
        unauthenticated_hellos: sv.unauthenticated_hellos,
        hist: sv.w.hist,
        elapsed: began.elapsed(),
        resilience: res,
        interrupted,
        timeline,
        clocks,
        offsets: sv.members.iter().map(|m| m.clock).collect(),
    })
}

/// Where the run stands after an episode.
fn sample<T: Testbed>(sv: &Server<'_, T>, episodes: u64, rounds: u64, elapsed: Duration) -> Sample {
    let mut robots = super::RobotCounters::default();
    for m in &sv.members {
        robots.add(&m.earlier);
        robots.add(&m.current);
    }
    Sample {
        elapsed_s: elapsed.as_secs_f64(),
        episodes,
        rounds,
        crashes: sv.res.crashes,
        recoveries: sv.res.recoveries,
        requests: sv.w.requests_seen,
        retransmitted: sv.w.retransmitted_seen,
        archive_answers: sv.res.archive_answers,
        dropped: robots.dropped,
        delayed: robots.delayed,
        duplicated: robots.duplicated,
        skipped: robots.skipped,
    }
}

/// End of an episode: every live robot finishes its repair and reports its belief; the
/// world checks each against the centralized posterior of what was published.
fn end_episode<T: Testbed>(
    sv: &mut Server<'_, T>,
    t: &mut dyn super::Transport,
    referee: &mut Referee<T>,
    e: u64,
    rounds: u32,
    last: bool,
) -> Result<EpisodeReport, RuntimeError> {
    let spec = sv.spec;
    let end_round = spec.global_round(e, spec.rounds());
    let _span = super::trace::span("end of episode", Some(end_round));
    sv.w.current_round = end_round;
    let alive = sv.alive();
    for &i in &alive {
        sv.send(t, &Message::new(i, sv.team(), end_round, Body::Shutdown { last }))?;
    }
    let byes = sv.collect(t, &|| "goodbye".into(), &alive, Kind::Bye, end_round, &|_| true)?;
    // The snapshots travel on the block topic: let it drain.
    let deadline = Instant::now() + spec.timeout(Phase::Round);
    while byes.keys().any(|r| !sv.w.snapshots.contains_key(&(end_round, *r))) && Instant::now() < deadline {
        sv.pump(t, Duration::from_millis(5))?;
    }
    let world = referee.world();
    let central = world.central(&|_, _| true);
    let published: BTreeSet<(u32, u16)> =
        sv.w.archive
            .keys()
            .filter(|k| k.2 == BlockKind::Realized.code())
            .map(|k| (k.0, k.1))
            .collect();
    let first = spec.global_round(e, 0);
    let published_central = world.central(&|robot, local| published.contains(&(first + local, robot as u16)));
    let mut report = EpisodeReport {
        trial: referee.trial(),
        reward: referee.reward(),
        rounds,
        actions: referee
            .take_actions()
            .into_iter()
            .map(|a| a.into_iter().map(|(t, x)| (t, format!("{x:?}"))).collect())
            .collect(),
        reported: Vec::new(),
        final_eta: Vec::new(),
        central,
        published_central,
        kl: 0.0,
        max_deviation: 0.0,
        published: published.len(),
        ledger_mismatch: Vec::new(),
        improper: Vec::new(),
    };
    check_reports(sv, &byes, end_round, &published, &mut report)?;
    report.kl = report
        .final_eta
        .iter()
        .map(|eta| T::kl(spec.config(), eta, &report.central))
        .sum::<f64>()
        / report.final_eta.len().max(1) as f64;
    sv.w.snapshots.retain(|k, _| k.0 > end_round);
    Ok(report)
}

/// Take each reporting robot's counters and belief snapshot and check them: its ledger
/// against the published messages (exact fusion), properness, and the deviation from the
/// centralized posterior of what was published.
fn check_reports<T: Testbed>(
    sv: &mut Server<'_, T>,
    byes: &BTreeMap<u16, Message<T>>,
    end_round: u32,
    published: &BTreeSet<(u32, u16)>,
    report: &mut EpisodeReport,
) -> Result<(), RuntimeError> {
    let spec = sv.spec;
    let digest = id_digest(published.iter().copied());
    let exact = spec.arm().fusion == Some(crate::fusion::FusionRule::Exact);
    let family = T::family(spec.config());
    let dim = family.dim();
    for (r, c) in byes {
        let Body::Bye(rep) = &c.body else {
            unreachable!("kind checked")
        };
        sv.members[usize::from(*r)].current = rep.counters;
        let Some(entries) = sv.w.snapshots.remove(&(end_round, *r)) else {
            if spec.tolerant() {
                continue; // counted as a missing report
            }
            return Err(RuntimeError::NoSnapshot(*r));
        };
        let mut eta = vec![0.0; dim];
        for (k, v) in entries {
            eta[k as usize] = v;
        }
        if exact && (rep.held != published.len() as u64 || rep.digest != digest) {
            report.ledger_mismatch.push(*r);
        }
        if !family.is_proper(&eta) {
            report.improper.push(*r);
        }
        let dev = eta
            .iter()
            .zip(&report.published_central)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        report.max_deviation = report.max_deviation.max(dev);
        report.reported.push(*r);
        report.final_eta.push(eta);
    }
    Ok(())
}
