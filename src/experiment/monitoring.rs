//! The paired monitoring experiment (paper, Sec. 8.3 and 8.3.1): the fusion-planning
//! arms through the generic in-process driver ([`crate::round::run_trial_traced`]), and
//! the two geometric baselines, Voronoi and Lawnmower, which exist only here (in
//! process, exact fusion; the rules are in [`crate::testbed::monitoring`]).
//!
//! Per trial and arm it scores the map after every round (RMSE of the posterior mean on
//! the held-out grid against the budget spent), counts co-committed waypoints, measures
//! the gap of the team's belief to the centralized posterior (of the robots' model, and
//! of the dense model when the features are truncated), and counts message entries.

use std::fmt::Write as _;
use std::path::Path;
use std::time::Instant;

use nalgebra::DMatrix;

use super::stats::{MeanCi, Wilcoxon, mean_ci, wilcoxon_signed_rank};
use super::{Arm, TrialMetrics};
use crate::family::{ConjugateFamily, SparseVec};
use crate::plan::{EpistemicMode, PlanConfig, commit};
use crate::testbed::monitoring::codec::Action;
use crate::testbed::monitoring::world::{mean_on_grid, rmse_of, test_features};
use crate::testbed::monitoring::{Explorer, Monitoring, MonitoringConfig, World, dist};
use crate::testbed::{RobotModel, Testbed};
use crate::wire::{Encoding, block_len, payload_bytes};

/// The arms of the paper's monitoring figure, in its order.
pub const MONITORING_ARMS: [&str; 7] = ["NF-NP", "CF-NP", "NF-CP", "CF-CP", "CI-CP", "Voronoi", "Lawnmower"];

/// The budget grid of the RMSE curve.
pub const CURVE_STEP: f64 = 0.25;

/// A monitoring arm.
#[derive(Debug, Clone, PartialEq)]
pub enum MonArm {
    /// A fusion-planning arm of the generic driver.
    Generic(Arm),
    /// Voronoi partition by the robots' positions, greedy inside each cell, exact fusion.
    Voronoi,
    /// Static serpentine sweep of each robot's band of rows, exact fusion.
    Lawnmower,
}

impl MonArm {
    /// Parse an arm name: Voronoi, Lawnmower, or FUSION-PLAN ([`Arm::parse`]).
    pub fn parse(name: &str) -> Result<Self, String> {
        match name {
            "Voronoi" => Ok(Self::Voronoi),
            "Lawnmower" => Ok(Self::Lawnmower),
            _ => match Arm::parse(name, None) {
                Ok(a) if a.oracle || a.fusion.is_none() => {
                    Err(format!("arm {name}: monitoring has no Oracle or Local model"))
                }
                Ok(a) if a.joint => Err(format!("arm {name}: monitoring has no joint planner")),
                Ok(a) => Ok(Self::Generic(a)),
                Err(e) => Err(format!("{e}, or Voronoi, Lawnmower")),
            },
        }
    }

    /// The label.
    pub fn name(&self) -> String {
        match self {
            Self::Generic(a) => a.name.clone(),
            Self::Voronoi => "Voronoi".into(),
            Self::Lawnmower => "Lawnmower".into(),
        }
    }
}

/// What is shared by every trial of an instance: the held-out grid's features.
#[derive(Debug, Clone)]
pub struct Scorer {
    cfg: MonitoringConfig,
    features: DMatrix<f64>,
    dense: DMatrix<f64>,
}

impl Scorer {
    /// The scorer of `cfg`.
    pub fn new(cfg: &MonitoringConfig) -> Self {
        let features = test_features(cfg, false);
        let dense = if cfg.truncate > 0.0 {
            test_features(cfg, true)
        } else {
            features.clone()
        };
        Self {
            cfg: cfg.clone(),
            features,
            dense,
        }
    }

    /// RMSE of the posterior mean of `eta` (robots' features) against `truth`.
    pub fn rmse(&self, truth: &[f64], eta: &[f64]) -> f64 {
        rmse_of(&self.cfg, &self.features, truth, eta)
    }

    /// RMSE of the posterior mean of `eta` under the dense features.
    pub fn rmse_dense(&self, truth: &[f64], eta: &[f64]) -> f64 {
        rmse_of(&self.cfg, &self.dense, truth, eta)
    }

    /// The posterior mean of `eta` on the held-out grid.
    pub fn estimate(&self, eta: &[f64]) -> Vec<f64> {
        mean_on_grid(&self.cfg, &self.features, eta).map_or_else(Vec::new, |v| v.as_slice().to_vec())
    }
}

/// The result of one trial of one arm.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct MonTrial {
    /// Trial index.
    pub trial: u64,
    /// Final RMSE of the team's posterior mean on the held-out grid.
    pub rmse: f64,
    /// Co-committed waypoints in the episode.
    pub co_visits: f64,
    /// Legs (rounds) played.
    pub rounds: f64,
    /// Largest `|η_robot − η_central|` over robots and rounds, relative to the largest
    /// entry of `η_central` (the robots' model).
    pub fusion_error: f64,
    /// Mean over rounds and robots of `KL(q_robot ‖ q_central)` (robots' model; 0 for the
    /// geometric baselines, which fuse exactly, where it is not computed).
    pub kl: f64,
    /// Final `KL(q_robot ‖ q_central, dense)` when the features are truncated (the gap the
    /// sparse model leaves to the dense centralized posterior), else 0.
    pub dense_kl: f64,
    /// RMSE of the dense centralized posterior of all samples taken (the reference map).
    pub central_rmse: f64,
    /// Exact fusion of the same increments sent in the f32 encoding: largest relative
    /// parameter error against the centralized posterior over the rounds.
    pub f32_error: f64,
    /// Its final `KL(q_f32 ‖ q_central)`.
    pub f32_kl: f64,
    /// Its final RMSE minus the centralized posterior's.
    pub f32_rmse_change: f64,
    /// Mean entries per anticipated message (0 when none are sent).
    pub anticipated_entries: f64,
    /// Mean entries per realized evidence block.
    pub realized_entries: f64,
    /// Planning time per round (µs).
    pub plan_us: f64,
    /// `(mean budget spent, RMSE)` after each round, from `(0, prior RMSE)`.
    #[serde(skip)]
    pub curve: Vec<(f64, f64)>,
}

impl MonTrial {
    /// The RMSE at budget `b` of the step curve: after the last round whose mean spent
    /// budget is at most `b`.
    pub fn rmse_at(&self, b: f64) -> f64 {
        self.curve
            .iter()
            .take_while(|(s, _)| *s <= b + 1e-12)
            .last()
            .map_or(f64::NAN, |(_, r)| *r)
    }
}

/// One episode for plotting: the truth and the estimate on the held-out grid, every
/// robot's waypoints in order, and the samples.
#[derive(Debug, Clone, serde::Serialize)]
pub struct EpisodeMap {
    /// Arm.
    pub arm: String,
    /// Trial.
    pub trial: u64,
    /// Held-out grid side.
    pub grid: usize,
    /// Truth on the grid, row by row (y outer).
    pub truth: Vec<f64>,
    /// Posterior mean on the grid at the end.
    pub estimate: Vec<f64>,
    /// The waypoint grid.
    pub waypoints: Vec<[f64; 2]>,
    /// Each robot's path: its start and the waypoints of its legs.
    pub paths: Vec<Vec<[f64; 2]>>,
    /// The samples: robot, x, y, value.
    pub samples: Vec<(usize, f64, f64, f64)>,
}

/// Replays the legs of a traced run on a world of its own, to score each round.
struct Replay<'a> {
    scorer: &'a Scorer,
    world: World,
    truth: Vec<f64>,
    curve: Vec<(f64, f64)>,
    fusion_error: f64,
    paths: Vec<Vec<[f64; 2]>>,
    last_eta: Vec<f64>,
    /// The exact fusion of the same legs' increments with values rounded to f32 as the
    /// f32 wire encoding sends them.
    eta_f32: Vec<f64>,
    f32_error: f64,
}

impl<'a> Replay<'a> {
    fn new(scorer: &'a Scorer, seed: u64, trial: u64) -> Self {
        let cfg = &scorer.cfg;
        let world = World::new(cfg, seed, trial);
        let truth = world.truth_grid();
        let prior = Monitoring::prior(cfg);
        let curve = vec![(0.0, scorer.rmse(&truth, &prior))];
        let paths = (0..cfg.robots)
            .map(|i| vec![cfg.waypoint(world.waypoint_of(i))])
            .collect();
        Self {
            scorer,
            world,
            truth,
            curve,
            fusion_error: 0.0,
            paths,
            eta_f32: prior.clone(),
            last_eta: prior,
            f32_error: 0.0,
        }
    }

    fn leg(&mut self, robot: usize, t: u32, w: usize) -> crate::testbed::monitoring::Obs {
        let before = self.world.waypoint_of(robot);
        let obs = self.world.step(robot, t, Action { waypoint: w });
        if self.world.waypoint_of(robot) != before {
            self.paths[robot].push(self.scorer.cfg.waypoint(w));
        }
        if !obs.samples.is_empty() {
            let cfg = &self.scorer.cfg;
            let data: Vec<(Vec<f64>, f64)> = obs.samples.iter().map(|s| (cfg.features_at(s.x), s.value)).collect();
            let refs: Vec<(&[f64], f64)> = data.iter().map(|(p, y)| (p.as_slice(), *y)).collect();
            for (k, v) in Monitoring::family(cfg).increment(&refs).iter() {
                self.eta_f32[k] += Encoding::F32.round_trip(v);
            }
        }
        obs
    }

    /// After a round's fusion: score and check the robots' beliefs.
    fn end_round(&mut self, etas: &[&[f64]]) {
        let central = self.world.central_where(&|_, _| true);
        let scale = central.iter().fold(1.0f64, |a, b| a.max(b.abs()));
        let rel = |eta: &[f64]| eta.iter().zip(&central).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max) / scale;
        for eta in etas {
            self.fusion_error = self.fusion_error.max(rel(eta));
        }
        self.f32_error = self.f32_error.max(rel(&self.eta_f32));
        let cfg = &self.scorer.cfg;
        let spent = (0..cfg.robots).map(|i| self.world.travelled(i)).sum::<f64>() / cfg.robots as f64;
        // Every robot fuses the same messages alike, so they hold the same bits; score
        // robot 0's belief, and the mean when they differ.
        let rmse = if etas.windows(2).all(|w| w[0] == w[1]) {
            self.scorer.rmse(&self.truth, etas[0])
        } else {
            etas.iter().map(|e| self.scorer.rmse(&self.truth, e)).sum::<f64>() / etas.len() as f64
        };
        self.curve.push((spent, rmse));
        self.last_eta = etas[0].to_vec();
    }

    fn finish(self, trial: u64, arm: &str) -> (MonTrial, EpisodeMap) {
        let cfg = &self.scorer.cfg;
        let dense = self.world.dense_central();
        let central_rmse = self.scorer.rmse_dense(&self.truth, &dense);
        let dense_kl = if cfg.truncate > 0.0 {
            // The sparse posterior as a distribution over the same weights: its mean and
            // precision against the dense model's.
            Monitoring::family(cfg).kl(&self.last_eta, &dense)
        } else {
            0.0
        };
        let map = EpisodeMap {
            arm: arm.to_string(),
            trial,
            grid: cfg.test_grid,
            estimate: self.scorer.estimate(&self.last_eta),
            truth: self.truth.clone(),
            waypoints: (0..cfg.waypoint_count()).map(|w| cfg.waypoint(w)).collect(),
            paths: self.paths,
            samples: self
                .world
                .log()
                .iter()
                .map(|o| (o.robot, o.sample.x[0], o.sample.x[1], o.sample.value))
                .collect(),
        };
        let central = self.world.central_where(&|_, _| true);
        let family = Monitoring::family(cfg);
        let t = MonTrial {
            trial,
            f32_error: self.f32_error,
            f32_kl: family.kl(&self.eta_f32, &central),
            f32_rmse_change: self.scorer.rmse(&self.truth, &self.eta_f32) - self.scorer.rmse(&self.truth, &central),
            rmse: self.curve.last().map_or(f64::NAN, |c| c.1),
            rounds: (self.curve.len() - 1) as f64,
            fusion_error: self.fusion_error,
            dense_kl,
            central_rmse,
            curve: self.curve,
            ..Default::default()
        };
        (t, map)
    }
}

/// Run trial `trial` of `arm` under `seed`.
pub fn run(scorer: &Scorer, seed: u64, trial: u64, arm: &MonArm) -> (MonTrial, EpisodeMap) {
    match arm {
        MonArm::Generic(a) => run_generic(scorer, seed, trial, a),
        MonArm::Voronoi | MonArm::Lawnmower => run_baseline(scorer, seed, trial, arm),
    }
}

fn run_generic(scorer: &Scorer, seed: u64, trial: u64, arm: &Arm) -> (MonTrial, EpisodeMap) {
    let cfg = &scorer.cfg;
    let mut replay = Replay::new(scorer, seed, trial);
    let m: TrialMetrics = crate::round::run_trial_traced::<Monitoring>(cfg, seed, trial, arm, &mut |r| {
        for (i, t, a) in &r.actions {
            replay.leg(*i, *t, a.waypoint);
        }
        let etas: Vec<&[f64]> = r.eta.iter().map(|e| e.as_slice()).collect();
        replay.end_round(&etas);
    });
    let (mut t, map) = replay.finish(trial, &arm.name);
    t.co_visits = m.co_sense;
    t.kl = m.kl;
    t.plan_us = m.plan_us;
    t.anticipated_entries = m.anticipated_payload / payload_bytes(1, Encoding::F32) as f64;
    // Realized messages are an evidence block and an (empty) resource block.
    t.realized_entries = m.realized_payload / payload_bytes(1, Encoding::F32) as f64;
    (t, map)
}

/// The Lawnmower route of robot `i` of `n`: its band of rows, serpentine.
pub fn lawnmower_route(cfg: &MonitoringConfig, i: usize) -> Vec<usize> {
    let (s, n) = (cfg.waypoints, cfg.robots);
    let (mut r0, mut r1) = (s * i / n, s * (i + 1) / n);
    if r1 == r0 {
        r0 = i % s;
        r1 = r0 + 1;
    }
    let mut route = Vec::new();
    for (k, row) in (r0..r1).enumerate() {
        let cols: Vec<usize> = if k % 2 == 0 {
            (0..s).collect()
        } else {
            (0..s).rev().collect()
        };
        route.extend(cols.into_iter().map(|c| row * s + c));
    }
    route
}

/// The `k`-th target of a ping-pong walk along `route` (there and back, repeatedly).
fn ping_pong(route: &[usize], k: usize) -> usize {
    let l = route.len();
    if l == 1 {
        return route[0];
    }
    let p = 2 * (l - 1);
    let j = k % p;
    route[if j < l { j } else { p - j }]
}

fn run_baseline(scorer: &Scorer, seed: u64, trial: u64, arm: &MonArm) -> (MonTrial, EpisodeMap) {
    let cfg = &scorer.cfg;
    let n = cfg.robots;
    let family = Monitoring::family(cfg);
    let mut eta = Monitoring::prior(cfg);
    let mut replay = Replay::new(scorer, seed, trial);
    let mut models: Vec<Explorer> = (0..n).map(|i| Monitoring::model(cfg, seed, trial, i, None)).collect();
    let routes: Vec<Vec<usize>> = (0..n).map(|i| lawnmower_route(cfg, i)).collect();
    let mut step: Vec<usize> = (0..n)
        .map(|i| usize::from(routes[i][0] == replay.world.waypoint_of(i)))
        .collect();
    let mut done = vec![false; n];
    let greedy = PlanConfig {
        epistemic: EpistemicMode::Off,
        pragmatic: false,
        epistemic_weight: 1.0,
    };
    let (mut co, mut plan_us, mut rounds, mut entries, mut blocks) = (0.0, 0.0, 0u32, 0usize, 0usize);
    for round in 0..cfg.max_legs {
        let active: Vec<usize> = (0..n).filter(|&i| !done[i] && replay.world.can_move(i)).collect();
        if active.is_empty() {
            break;
        }
        let started = Instant::now();
        for &i in &active {
            models[i].begin_round(round, &replay.world.state_of(i));
        }
        let mut targets: Vec<(usize, usize)> = Vec::new();
        match arm {
            MonArm::Voronoi => {
                let pos: Vec<(usize, [f64; 2])> = active
                    .iter()
                    .map(|&i| (i, cfg.waypoint(replay.world.waypoint_of(i))))
                    .collect();
                let owner = |w: usize| {
                    let p = cfg.waypoint(w);
                    let mut best = pos[0];
                    for &q in &pos[1..] {
                        if dist(p, q.1) < dist(p, best.1) {
                            best = q;
                        }
                    }
                    best.0
                };
                for &i in &active {
                    let all = models[i].all_candidates();
                    let mine: Vec<_> = all.iter().filter(|c| owner(c.policy) == i).cloned().collect();
                    let cands = if mine.is_empty() { all } else { mine };
                    let rollouts = |_: &[f64], _: &[f64]| cands.clone();
                    let c = commit(&family, &eta, &[], i, round, &rollouts, &[], &greedy);
                    targets.push((i, c.candidate.policy));
                }
            }
            MonArm::Lawnmower => {
                for &i in &active {
                    let w = ping_pong(&routes[i], step[i]);
                    let len = dist(cfg.waypoint(replay.world.waypoint_of(i)), cfg.waypoint(w));
                    if w == replay.world.waypoint_of(i) || replay.world.travelled(i) + len > cfg.budget {
                        done[i] = true;
                    } else {
                        step[i] += 1;
                        targets.push((i, w));
                    }
                }
            }
            MonArm::Generic(_) => unreachable!("generic arms run through the round loop"),
        }
        plan_us += started.elapsed().as_secs_f64() * 1e6;
        if targets.is_empty() {
            break;
        }
        rounds += 1;
        let mut committed = vec![0u32; cfg.waypoint_count()];
        for &(_, w) in &targets {
            committed[w] += 1;
        }
        co += committed.iter().filter(|&&c| c >= 2).count() as f64;
        // Act, then fuse exactly (sender order).
        let mut increments: Vec<SparseVec> = Vec::new();
        for &(i, w) in &targets {
            let obs = replay.leg(i, round, w);
            let mut delta = Vec::new();
            models[i].observe(&family, &obs, &mut delta, &mut Vec::new());
            increments.push(SparseVec::from_pairs(delta));
        }
        for inc in &increments {
            entries += inc.nnz();
            blocks += 1;
            inc.add_to(&mut eta, 1.0);
        }
        let etas: Vec<&[f64]> = vec![&eta; n];
        replay.end_round(&etas);
    }
    let (mut t, map) = replay.finish(trial, &arm.name());
    t.co_visits = co;
    t.plan_us = plan_us / f64::from(rounds.max(1));
    t.realized_entries = entries as f64 / blocks.max(1) as f64;
    (t, map)
}

/// Run `trials` paired trials of every arm in parallel over trials; each arm's trials in
/// order, and the episode maps of trial `map_trial`.
pub fn run_paired(
    scorer: &Scorer,
    seed: u64,
    trials: u64,
    arms: &[MonArm],
    map_trial: u64,
    progress: bool,
) -> (Vec<(String, Vec<MonTrial>)>, Vec<EpisodeMap>) {
    use rayon::prelude::*;
    let bar = if progress {
        indicatif::ProgressBar::new(trials)
    } else {
        indicatif::ProgressBar::hidden()
    };
    let rows: Vec<Vec<(MonTrial, Option<EpisodeMap>)>> = (0..trials)
        .into_par_iter()
        .map(|trial| {
            let row = arms
                .iter()
                .map(|a| {
                    let (t, m) = run(scorer, seed, trial, a);
                    (t, (trial == map_trial).then_some(m))
                })
                .collect();
            bar.inc(1);
            row
        })
        .collect();
    bar.finish_and_clear();
    let mut maps = Vec::new();
    let mut out: Vec<(String, Vec<MonTrial>)> = arms.iter().map(|a| (a.name(), Vec::new())).collect();
    for row in rows {
        for (k, (t, m)) in row.into_iter().enumerate() {
            out[k].1.push(t);
            maps.extend(m);
        }
    }
    (out, maps)
}

/// Per-arm summary.
#[derive(Debug, Clone, serde::Serialize)]
pub struct MonSummary {
    /// Arm.
    pub arm: String,
    /// Final RMSE.
    pub rmse: MeanCi,
    /// Co-committed waypoints per episode.
    pub co_visits: MeanCi,
    /// Legs per episode.
    pub rounds: MeanCi,
    /// Largest relative fusion error over all trials.
    pub fusion_error_max: f64,
    /// Mean KL to the centralized posterior (robots' model).
    pub kl: MeanCi,
    /// Final KL to the dense centralized posterior (truncated features only).
    pub dense_kl: MeanCi,
    /// RMSE of the dense centralized posterior of the arm's samples.
    pub central_rmse: MeanCi,
    /// Largest relative parameter error of exact fusion in the f32 encoding.
    pub f32_error_max: f64,
    /// Final KL of exact fusion in the f32 encoding to the centralized posterior.
    pub f32_kl: MeanCi,
    /// Final RMSE change of exact fusion in the f32 encoding.
    pub f32_rmse_change: MeanCi,
    /// Entries per anticipated message.
    pub anticipated_entries: f64,
    /// Entries per realized evidence block.
    pub realized_entries: f64,
    /// Planning time per round (µs).
    pub plan_us: MeanCi,
}

/// Summarize one arm.
pub fn summarize(arm: &str, t: &[MonTrial]) -> MonSummary {
    let col = |f: fn(&MonTrial) -> f64| t.iter().map(f).collect::<Vec<f64>>();
    let mean = |f: fn(&MonTrial) -> f64| t.iter().map(f).sum::<f64>() / t.len().max(1) as f64;
    MonSummary {
        arm: arm.to_string(),
        rmse: mean_ci(&col(|x| x.rmse)),
        co_visits: mean_ci(&col(|x| x.co_visits)),
        rounds: mean_ci(&col(|x| x.rounds)),
        fusion_error_max: t.iter().map(|x| x.fusion_error).fold(0.0, f64::max),
        kl: mean_ci(&col(|x| x.kl)),
        dense_kl: mean_ci(&col(|x| x.dense_kl)),
        central_rmse: mean_ci(&col(|x| x.central_rmse)),
        f32_error_max: t.iter().map(|x| x.f32_error).fold(0.0, f64::max),
        f32_kl: mean_ci(&col(|x| x.f32_kl)),
        f32_rmse_change: mean_ci(&col(|x| x.f32_rmse_change)),
        anticipated_entries: mean(|x| x.anticipated_entries),
        realized_entries: mean(|x| x.realized_entries),
        plan_us: mean_ci(&col(|x| x.plan_us)),
    }
}

/// A paired RMSE comparison `b − a`.
#[derive(Debug, Clone, serde::Serialize)]
pub struct MonPaired {
    /// Baseline arm.
    pub a: String,
    /// Treatment arm.
    pub b: String,
    /// Mean ± CI of the paired RMSE differences `b − a`.
    pub difference: MeanCi,
    /// Wilcoxon signed-rank test.
    pub test: Wilcoxon,
}

/// Paired RMSE differences of every arm against `reference` (when present).
pub fn paired_against(results: &[(String, Vec<MonTrial>)], reference: &str) -> Vec<MonPaired> {
    let Some((_, r)) = results.iter().find(|(a, _)| a == reference) else {
        return Vec::new();
    };
    results
        .iter()
        .filter(|(a, _)| a != reference)
        .map(|(a, t)| {
            let d: Vec<f64> = t.iter().zip(r).map(|(x, y)| x.rmse - y.rmse).collect();
            MonPaired {
                a: reference.to_string(),
                b: a.clone(),
                difference: mean_ci(&d),
                test: wilcoxon_signed_rank(&d),
            }
        })
        .collect()
}

/// Message sizes of a block of `entries` entries: (f32 payload, f32 wire, f64 payload,
/// f64 wire) in bytes; payload as the paper counts (2-byte index plus the value).
pub fn message_sizes(entries: f64) -> [f64; 4] {
    let e = entries.round() as usize;
    [
        payload_bytes(e, Encoding::F32) as f64,
        block_len(e, Encoding::F32) as f64,
        payload_bytes(e, Encoding::F64) as f64,
        block_len(e, Encoding::F64) as f64,
    ]
}

/// The table: RMSE, co-visits, fusion error and KL, message entries and bytes, planning time.
pub fn table(summaries: &[MonSummary], sparse: bool) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:<10} {:>16} {:>9} {:>6} {:>9} {:>8} {:>7} {:>20} {:>7} {:>20} {:>9}{}",
        "arm",
        "final RMSE",
        "co-visits",
        "legs",
        "fus.err",
        "KL",
        "antic.",
        "kB f32/f64",
        "real.",
        "kB f32/f64",
        "plan ms",
        if sparse {
            "   KL dense  central RMSE"
        } else {
            "  central RMSE"
        }
    );
    for a in summaries {
        let ant = message_sizes(a.anticipated_entries);
        let real = message_sizes(a.realized_entries);
        let _ = write!(
            s,
            "{:<10} {:>7.3} ± {:<6.3} {:>9.2} {:>6.1} {:>9.1e} {:>8.2} {:>7.0} {:>9.1}/{:<10.1} {:>7.0} {:>9.1}/{:<10.1} {:>9.3}",
            a.arm,
            a.rmse.mean,
            a.rmse.half_width,
            a.co_visits.mean,
            a.rounds.mean,
            a.fusion_error_max,
            a.kl.mean,
            a.anticipated_entries,
            ant[0] / 1000.0,
            ant[2] / 1000.0,
            a.realized_entries,
            real[0] / 1000.0,
            real[2] / 1000.0,
            a.plan_us.mean / 1000.0,
        );
        if sparse {
            let _ = write!(s, " {:>10.3} {:>13.3}", a.dense_kl.mean, a.central_rmse.mean);
        } else {
            let _ = write!(s, " {:>13.3}", a.central_rmse.mean);
        }
        s.push('\n');
    }
    let _ = writeln!(
        s,
        "\nexact fusion of each arm's increments in the f32 encoding, against the centralized posterior:"
    );
    for a in summaries {
        let _ = writeln!(
            s,
            "  {:<10} largest relative error {:.1e}, final KL {:.2e} nats, final RMSE change {:+.1e}",
            a.arm, a.f32_error_max, a.f32_kl.mean, a.f32_rmse_change.mean
        );
    }
    s
}

/// The paired comparisons as text.
pub fn comparisons(pairs: &[MonPaired]) -> String {
    let mut s = String::new();
    for p in pairs {
        let _ = writeln!(
            s,
            "RMSE {:>10} − {:<6} {:>+8.3} ± {:<6.3} Wilcoxon p = {:.2e} (n = {})",
            p.b, p.a, p.difference.mean, p.difference.half_width, p.test.p_value, p.test.n
        );
    }
    s
}

/// Write `trials.csv`, `curve.csv` (RMSE against mean budget spent, per arm, mean and 95%
/// CI over trials), `summary.json` and `episode.json` into `dir`.
pub fn write_outputs(
    dir: &Path,
    config: &serde_json::Value,
    results: &[(String, Vec<MonTrial>)],
    summaries: &[MonSummary],
    pairs: &[MonPaired],
    maps: &[EpisodeMap],
    budget: f64,
) -> std::io::Result<()> {
    std::fs::create_dir_all(dir)?;
    let mut csv = csv::Writer::from_path(dir.join("trials.csv"))?;
    csv.write_record([
        "arm",
        "trial",
        "rmse",
        "co_visits",
        "rounds",
        "fusion_error",
        "kl",
        "dense_kl",
        "central_rmse",
        "f32_error",
        "f32_kl",
        "f32_rmse_change",
        "anticipated_entries",
        "realized_entries",
        "plan_us",
    ])?;
    for (arm, ts) in results {
        for t in ts {
            csv.write_record([
                arm.clone(),
                t.trial.to_string(),
                t.rmse.to_string(),
                t.co_visits.to_string(),
                t.rounds.to_string(),
                t.fusion_error.to_string(),
                t.kl.to_string(),
                t.dense_kl.to_string(),
                t.central_rmse.to_string(),
                t.f32_error.to_string(),
                t.f32_kl.to_string(),
                t.f32_rmse_change.to_string(),
                t.anticipated_entries.to_string(),
                t.realized_entries.to_string(),
                t.plan_us.to_string(),
            ])?;
        }
    }
    csv.flush()?;
    let mut curve = csv::Writer::from_path(dir.join("curve.csv"))?;
    curve.write_record(["arm", "budget", "rmse_mean", "rmse_ci95", "trials"])?;
    let steps = (budget / CURVE_STEP).round() as usize;
    for (arm, ts) in results {
        for k in 0..=steps {
            let b = k as f64 * CURVE_STEP;
            let xs: Vec<f64> = ts.iter().map(|t| t.rmse_at(b)).filter(|v| v.is_finite()).collect();
            let m = mean_ci(&xs);
            curve.write_record([
                arm.clone(),
                b.to_string(),
                m.mean.to_string(),
                m.half_width.to_string(),
                xs.len().to_string(),
            ])?;
        }
    }
    curve.flush()?;
    let json = serde_json::json!({ "config": config, "arms": summaries, "paired": pairs });
    std::fs::write(dir.join("summary.json"), serde_json::to_string_pretty(&json)? + "\n")?;
    std::fs::write(dir.join("episode.json"), serde_json::to_string(maps)? + "\n")?;
    Ok(())
}

/// The figure of one monitoring run, `monitoring.png` and `.svg` in `dir`: RMSE against
/// the mean budget spent for every arm (the paper's left panel), the final RMSE per arm,
/// and the co-committed waypoints per episode per arm (means ± 95% CI over the trials).
pub fn figure(
    dir: &Path,
    title: &str,
    results: &[(String, Vec<MonTrial>)],
    summaries: &[MonSummary],
    budget: f64,
) -> Result<(std::path::PathBuf, std::path::PathBuf), crate::figure::FigureError> {
    use crate::figure::{Panel, Series, draw};
    let steps = (budget / CURVE_STEP).round() as usize;
    let curves = results
        .iter()
        .map(|(arm, ts)| Series {
            name: arm.clone(),
            points: (0..=steps)
                .filter_map(|k| {
                    let b = k as f64 * CURVE_STEP;
                    let xs: Vec<f64> = ts.iter().map(|t| t.rmse_at(b)).filter(|v| v.is_finite()).collect();
                    (!xs.is_empty()).then(|| {
                        let m = mean_ci(&xs);
                        (b, m.mean, m.half_width)
                    })
                })
                .collect(),
            dashed: arm.starts_with("NF"),
            points_only: false,
        })
        .collect();
    let categories: Vec<String> = summaries.iter().map(|s| s.arm.clone()).collect();
    let per_arm = |name: &str, f: &dyn Fn(&MonSummary) -> MeanCi| Series {
        name: name.into(),
        points: summaries
            .iter()
            .enumerate()
            .map(|(k, s)| {
                let m = f(s);
                (k as f64, m.mean, m.half_width)
            })
            .collect(),
        dashed: false,
        points_only: true,
    };
    let panels = [
        Panel {
            title: "RMSE against budget spent".into(),
            x_label: "mean travel budget spent per robot".into(),
            y_label: "RMSE on the 40×40 grid".into(),
            log_y: false,
            categories: Vec::new(),
            series: curves,
        },
        Panel {
            title: "final RMSE".into(),
            x_label: "arm".into(),
            y_label: "RMSE (mean ± 95% CI)".into(),
            log_y: false,
            categories: categories.clone(),
            series: vec![per_arm("final RMSE", &|s| s.rmse)],
        },
        Panel {
            title: "co-committed waypoints".into(),
            x_label: "arm".into(),
            y_label: "per episode (mean ± 95% CI)".into(),
            log_y: false,
            categories,
            series: vec![per_arm("co-visits", &|s| s.co_visits)],
        },
    ];
    draw(&dir.join("monitoring"), title, &panels)
}

/// The arms the map of one episode shows, in this order, when they ran.
pub const MAP_ARMS: [&str; 3] = ["NF-NP", "CF-NP", "CF-CP"];

/// The map of one episode, `episode.png` and `.svg` in `dir`: the true field, then the
/// final posterior mean of each arm of [`MAP_ARMS`] that ran (all arms if none of them
/// did), with every robot's path, waypoints and samples, on one colour scale.
pub fn episode_figure(
    dir: &Path,
    title: &str,
    maps: &[EpisodeMap],
) -> Result<(std::path::PathBuf, std::path::PathBuf), crate::figure::FigureError> {
    use crate::figure::map::{FieldPanel, draw_fields};
    let mut shown: Vec<&EpisodeMap> = MAP_ARMS
        .iter()
        .filter_map(|a| maps.iter().find(|m| m.arm == *a))
        .collect();
    if shown.is_empty() {
        shown = maps.iter().collect();
    }
    let Some(first) = shown.first() else {
        return Err(crate::figure::FigureError::Empty(
            dir.join("episode").display().to_string(),
        ));
    };
    let mut panels = vec![FieldPanel {
        title: "true field".into(),
        side: first.grid,
        values: first.truth.clone(),
        paths: Vec::new(),
        samples: Vec::new(),
    }];
    for m in &shown {
        panels.push(FieldPanel {
            title: format!("{}: posterior mean", m.arm),
            side: m.grid,
            values: m.estimate.clone(),
            paths: m.paths.clone(),
            samples: m.samples.iter().map(|&(r, x, y, _)| (r, [x, y])).collect(),
        });
    }
    let title = format!("{title}, trial {}", first.trial);
    draw_fields(&dir.join("episode"), &title, "field value (standardized)", &panels)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn arms_parse_and_the_baselines_are_refused_for_teams() {
        for a in MONITORING_ARMS {
            assert_eq!(MonArm::parse(a).unwrap().name(), a);
        }
        assert!(MonArm::parse("Oracle").is_err());
        assert!(MonArm::parse("CF-JP").is_err());
        assert!(MonArm::parse("Spiral").unwrap_err().contains("Voronoi"));
    }

    #[test]
    fn lawnmower_bands_cover_the_rows_in_serpentine_order() {
        let cfg = MonitoringConfig::synthetic(3);
        let all: Vec<usize> = (0..3).flat_map(|i| lawnmower_route(&cfg, i)).collect();
        let mut sorted = all.clone();
        sorted.sort_unstable();
        assert_eq!(sorted, (0..64).collect::<Vec<_>>());
        let r = lawnmower_route(&cfg, 0);
        assert_eq!(&r[..9], &[0, 1, 2, 3, 4, 5, 6, 7, 15]);
        let walk: Vec<usize> = (0..5).map(|k| ping_pong(&[4, 5, 6], k)).collect();
        assert_eq!(walk, vec![4, 5, 6, 5, 4]);
    }

    /// The baselines spend the budget, fuse exactly and map the field; Voronoi robots
    /// never commit to one waypoint together while their cells hold candidates.
    #[test]
    fn the_baselines_map_the_field_and_fuse_exactly() {
        let cfg = MonitoringConfig::synthetic(3);
        let scorer = Scorer::new(&cfg);
        for arm in [MonArm::Voronoi, MonArm::Lawnmower] {
            let (t, map) = run(&scorer, 3, 1, &arm);
            assert!(t.fusion_error < 1e-12, "{}: {}", arm.name(), t.fusion_error);
            assert!(
                t.rmse < t.curve[0].1,
                "{}: {} from {}",
                arm.name(),
                t.rmse,
                t.curve[0].1
            );
            let spent = t.curve.last().unwrap().0;
            assert!(
                spent > cfg.budget - 0.5 && spent <= cfg.budget,
                "{}: {spent}",
                arm.name()
            );
            assert_eq!(map.paths.len(), 3);
            assert_eq!(map.samples.len(), map.samples.iter().filter(|s| s.0 < 3).count());
        }
    }

    /// The map of one episode shows the truth and the three arms' estimates with their
    /// paths; without maps there is nothing to draw, and that is an error.
    #[test]
    fn the_episode_map_is_drawn_from_the_maps_of_one_trial() {
        let cfg = MonitoringConfig::synthetic(3);
        let scorer = Scorer::new(&cfg);
        let arms: Vec<MonArm> = ["CF-CP", "Lawnmower"]
            .iter()
            .map(|a| MonArm::parse(a).unwrap())
            .collect();
        let (results, maps) = run_paired(&scorer, 5, 1, &arms, 0, false);
        assert_eq!(results.len(), 2);
        assert_eq!(maps.len(), 2, "one map per arm of trial 0");
        let dir = std::env::temp_dir().join(format!("fedaif-episode-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (png, svg) = episode_figure(&dir, "t", &maps).unwrap();
        let bytes = std::fs::read(&png).unwrap();
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
        let text = std::fs::read_to_string(&svg).unwrap();
        // Only CF-CP of MAP_ARMS ran: the truth and its estimate, not the Lawnmower's.
        assert!(text.contains("CF-CP: posterior mean") && text.contains("true field"));
        assert!(!text.contains("Lawnmower"), "only the arms of MAP_ARMS that ran");
        assert!(matches!(
            episode_figure(&dir, "t", &[]),
            Err(crate::figure::FigureError::Empty(_))
        ));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
