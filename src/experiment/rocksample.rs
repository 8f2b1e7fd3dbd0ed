//! One RockSample episode under one arm (Algorithm 1 with the in-process team).
//!
//! Per round: plan (Local and NP: every rover alone; CP: sequential commitment in a
//! seeded random order over the active rovers), act for T steps with the world, fuse
//! the realized log-odds increments by the arm's rule and share consumption. Metrics
//! are computed against the centralized posterior, rebuilt from the world's data log
//! by summing log-likelihood ratios directly (not through the fusion code).

use std::time::Instant;

use rand::seq::SliceRandom;

use super::{Arm, Planning, TrialMetrics};
use crate::family::{Finite, FinitePlan, Reading, SparseVec};
use crate::plan::{AnticipatedMessage, Epistemic, Rollouts, commit, sequential_commitment};
use crate::rng::{ANY_ROBOT, Purpose, stream};
use crate::testbed::rocksample::{Action, Layout, RoverModel, RsConfig, World, distance, model_accuracy};
use crate::wire::{Encoding, block_len, payload_bytes};

/// The centralized posterior log-odds given every reading in the log.
pub fn central_logodds(cfg: &RsConfig, world: &World) -> Vec<f64> {
    let mut eta = vec![cfg.prior_logodds; cfg.rocks];
    for r in world.log() {
        let z = model_accuracy(r.distance);
        let llr = (z / (1.0 - z)).ln();
        eta[r.rock] += if r.good { llr } else { -llr };
    }
    eta
}

/// `ln σ(x) = −ln(1 + e^{−x})`, stable for large |x|.
fn ln_sigmoid(x: f64) -> f64 {
    if x >= 0.0 {
        -(-x).exp().ln_1p()
    } else {
        x - x.exp().ln_1p()
    }
}

/// `KL(Bern(σ(x)) ‖ Bern(σ(y)))` from log-odds, stable when the probabilities saturate.
fn bernoulli_kl(x: f64, y: f64) -> f64 {
    let (p, q) = (sigmoid(x), sigmoid(-x));
    (p * (ln_sigmoid(x) - ln_sigmoid(y)) + q * (ln_sigmoid(-x) - ln_sigmoid(-y))).max(0.0)
}

fn sigmoid(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

/// `KL(q_a ‖ q_b)` for two vectors of independent log-odds.
pub fn logodds_kl(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(&x, &y)| bernoulli_kl(sigmoid(x), sigmoid(y)))
        .sum()
}

/// Payload and on-wire bytes of a message made of blocks with these entry counts (f32).
fn message_bytes(counts: &[usize]) -> (usize, usize) {
    let payload = counts.iter().map(|&c| payload_bytes(c, Encoding::F32)).sum();
    let wire = counts.iter().map(|&c| block_len(c, Encoding::F32)).sum();
    (payload, wire)
}

fn anticipated_counts(msg: &AnticipatedMessage<FinitePlan>) -> Vec<usize> {
    let mut counts = Vec::with_capacity(2);
    if let Some(e) = &msg.epistemic {
        counts.push(match e {
            Epistemic::Mean(s) => s.nnz(),
            Epistemic::Plan(p) => p.readings.len(),
        });
    }
    if let Some(r) = &msg.resource {
        counts.push(r.nnz());
    }
    counts
}

/// Run trial `trial` of `arm` under `seed` and return its metrics.
pub fn run_trial(cfg: &RsConfig, seed: u64, trial: u64, arm: &Arm) -> TrialMetrics {
    let family = Finite::binary(cfg.rocks).expect("at least one rock");
    let layout = Layout::draw(cfg, seed, trial);
    let mut world = World::new(cfg, seed, trial);
    let truth = world.truth().to_vec();
    let n = cfg.robots;
    let prior = family.prior_logodds(cfg.prior_logodds);
    // Shared summary z = (η, ρ) for communicating arms; per-rover copies for Local.
    let mut eta: Vec<Vec<f64>> = vec![prior.clone(); n];
    let mut rho: Vec<Vec<f64>> = vec![vec![1.0; cfg.rocks]; n];
    let mut m = TrialMetrics {
        trial,
        ..Default::default()
    };
    let (mut kl_sum, mut kl_rev_sum, mut kl_count) = (0.0, 0.0, 0usize);
    let (mut plan_us, mut plan_rounds) = (0.0, 0usize);
    let (mut ant_payload, mut ant_wire, mut real_payload, mut real_wire) = (0usize, 0usize, 0usize, 0usize);
    let (mut ant_msgs, mut real_msgs) = (0usize, 0usize);

    for round in 0..cfg.rounds() {
        let t0 = round * cfg.period;
        let active: Vec<usize> = (0..n).filter(|&i| !world.has_exited(i)).collect();
        if active.is_empty() || t0 >= cfg.horizon {
            break;
        }
        let models: Vec<RoverModel> = (0..n)
            .map(|i| RoverModel {
                cfg,
                rocks: &layout.rocks,
                pos: world.position(i),
                t0,
                known: arm.oracle.then_some(truth.as_slice()),
            })
            .collect();
        let dyn_models: Vec<&dyn Rollouts<_>> = models.iter().map(|m| m as &dyn Rollouts<_>).collect();

        // Plan.
        let started = Instant::now();
        let mut chosen = vec![None; n];
        match arm.planning {
            Planning::Naive => {
                let cfg_np = arm.naive_config();
                for &i in &active {
                    let c = commit(&family, &eta[i], &rho[i], i, round, &models[i], &[], &cfg_np);
                    chosen[i] = Some(c.candidate.policy);
                }
            }
            Planning::Coordinated(pcfg) => {
                // Communicating arms share one belief; rover 0's copy is the shared one.
                let mut order = active.clone();
                order.shuffle(&mut stream(seed, trial, ANY_ROBOT, round, Purpose::CommitOrder));
                let plan = sequential_commitment(
                    &family,
                    &eta[active[0]],
                    &rho[active[0]],
                    &dyn_models,
                    &order,
                    round,
                    &pcfg,
                );
                for c in &plan.commitments {
                    chosen[c.robot] = Some(c.candidate.policy);
                    let (p, w) = message_bytes(&anticipated_counts(&c.message));
                    ant_payload += p;
                    ant_wire += w;
                    ant_msgs += 1;
                }
            }
        }
        plan_us += started.elapsed().as_secs_f64() * 1e6;

        plan_rounds += 1;

        // Act for T steps.
        let mut scripts: Vec<std::collections::VecDeque<Action>> = (0..n)
            .map(|i| match chosen[i] {
                Some(p) => models[i].script(p).actions.into(),
                None => Default::default(),
            })
            .collect();
        drop(dyn_models);
        drop(models);
        let mut delta: Vec<Vec<(u32, f64)>> = vec![Vec::new(); n];
        let mut consumed_now: Vec<Vec<usize>> = vec![Vec::new(); n];
        let mut sensed = vec![vec![false; cfg.rocks]; n];
        for step in 0..cfg.period {
            let t = t0 + step;
            if t >= cfg.horizon {
                break;
            }
            for i in 0..n {
                if world.has_exited(i) {
                    continue;
                }
                if scripts[i].is_empty() && cfg.replan_when_done {
                    // Replan alone under the local belief until the next synchronization.
                    let local: Vec<f64> = {
                        let mut e = eta[i].clone();
                        for &(k, v) in &delta[i] {
                            e[k as usize] += v;
                        }
                        e
                    };
                    let mut local_rho = rho[i].clone();
                    for &r in &consumed_now[i] {
                        local_rho[r] = 0.0;
                    }
                    let model = RoverModel {
                        cfg,
                        rocks: &layout.rocks,
                        pos: world.position(i),
                        t0: t,
                        known: arm.oracle.then_some(truth.as_slice()),
                    };
                    let c = commit(&family, &local, &local_rho, i, round, &model, &[], &arm.naive_config());
                    scripts[i] = model.script(c.candidate.policy).actions.into();
                }
                let mut action = scripts[i].pop_front().unwrap_or(Action::Idle);
                if action == Action::Sample {
                    let rock = layout.rocks.iter().position(|&c| c == world.position(i));
                    let favorable = rock.is_some_and(|r| {
                        let lo = eta[i][r] + delta[i].iter().filter(|d| d.0 as usize == r).map(|d| d.1).sum::<f64>();
                        let p = if arm.oracle {
                            f64::from(u8::from(truth[r]))
                        } else {
                            sigmoid(lo)
                        };
                        p > 0.5 && rho[i][r] > 0.0 && !consumed_now[i].contains(&r)
                    });
                    if !favorable {
                        action = Action::Idle;
                    }
                }
                let res = world.step(i, t, action);
                m.episode_steps = f64::from(t + 1);
                m.reward += cfg.discount.powi(t as i32) * res.reward;
                if let Some((rock, good)) = res.reading {
                    let z = model_accuracy(distance(world.position(i), layout.rocks[rock]));
                    let inc = family.data_increment(&[(
                        Reading {
                            unknown: rock as u32,
                            accuracy: z,
                        },
                        usize::from(good),
                    )]);
                    delta[i].extend(inc.iter().map(|(k, v)| (k as u32, v)));
                    sensed[i][rock] = true;
                }
                if let Some(rock) = res.sampled {
                    consumed_now[i].push(rock);
                }
            }
        }
        m.co_sense += (0..cfg.rocks)
            .filter(|&r| (0..n).filter(|&i| sensed[i][r]).count() >= 2)
            .count() as f64;

        // Fuse.
        let increments: Vec<SparseVec> = delta.into_iter().map(SparseVec::from_pairs).collect();
        for &i in &active {
            let (p, w) = message_bytes(&[increments[i].nnz()]);
            real_payload += p;
            real_wire += w;
            real_msgs += 1;
        }
        match arm.fusion {
            None => {
                for &i in &active {
                    increments[i].add_to(&mut eta[i], 1.0);
                    for &r in &consumed_now[i] {
                        rho[i][r] = 0.0;
                    }
                }
            }
            Some(rule) => {
                let refs: Vec<&SparseVec> = active.iter().map(|&i| &increments[i]).collect();
                let fused = rule.fuse(&eta[active[0]], active.len(), &refs);
                let mut shared_rho = rho[active[0]].clone();
                for r in consumed_now.iter().flatten() {
                    shared_rho[*r] = 0.0;
                }
                for i in 0..n {
                    eta[i].clone_from(&fused);
                    rho[i].clone_from(&shared_rho);
                }
            }
        }
        let central = central_logodds(cfg, &world);
        for &i in &active {
            kl_sum += logodds_kl(&central, &eta[i]);
            kl_rev_sum += logodds_kl(&eta[i], &central);
            kl_count += 1;
            let err = eta[i]
                .iter()
                .zip(&central)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            m.fusion_error = m.fusion_error.max(err);
        }
    }

    m.kl = kl_sum / kl_count.max(1) as f64;
    m.kl_reverse = kl_rev_sum / kl_count.max(1) as f64;
    m.belief_accuracy = (0..n)
        .map(|i| {
            eta[i]
                .iter()
                .zip(&truth)
                .map(|(&lo, &good)| {
                    if lo == 0.0 {
                        0.5
                    } else if (lo > 0.0) == good {
                        1.0
                    } else {
                        0.0
                    }
                })
                .sum::<f64>()
                / cfg.rocks as f64
        })
        .sum::<f64>()
        / n as f64;
    m.plan_us = plan_us / plan_rounds.max(1) as f64;
    m.anticipated_msgs = ant_msgs as f64;
    m.anticipated_payload = ant_payload as f64 / ant_msgs.max(1) as f64;
    m.anticipated_wire = ant_wire as f64 / ant_msgs.max(1) as f64;
    m.realized_msgs = real_msgs as f64;
    m.realized_payload = real_payload as f64 / real_msgs.max(1) as f64;
    m.realized_wire = real_wire as f64 / real_msgs.max(1) as f64;
    m
}
