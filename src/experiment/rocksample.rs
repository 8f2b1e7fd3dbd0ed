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
use crate::family::FinitePlan;
use crate::plan::{AnticipatedMessage, Epistemic};
use crate::rng::{ANY_ROBOT, Purpose, stream};
use crate::team::rocksample::{Realized, Rover};
use crate::testbed::rocksample::{Action, Layout, RsConfig, World, model_accuracy};
use crate::wire::{Encoding, block_len, payload_bytes};

/// The centralized posterior log-odds given every reading in the log.
pub fn central_logodds(cfg: &RsConfig, world: &World) -> Vec<f64> {
    central_logodds_where(cfg, world, |_, _| true)
}

/// The centralized posterior over the readings of the world's data log that `keep`
/// accepts, given the rover and the round (within the episode) each was taken in.
pub fn central_logodds_where<K: Fn(usize, u32) -> bool>(cfg: &RsConfig, world: &World, keep: K) -> Vec<f64> {
    let mut eta = vec![cfg.prior_logodds; cfg.rocks];
    for r in world.log().iter().filter(|r| keep(r.robot, r.t / cfg.period)) {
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
    a.iter().zip(b).map(|(&x, &y)| bernoulli_kl(x, y)).sum()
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

/// Run trial `trial` of `arm` under `seed` and return its metrics: the in-process
/// driver of Algorithm 1 over [`Rover`] agents and the [`World`].
pub fn run_trial(cfg: &RsConfig, seed: u64, trial: u64, arm: &Arm) -> TrialMetrics {
    run_trial_traced(cfg, seed, trial, arm, &mut |_| {})
}

/// What the in-process driver did in one round, for equivalence checks against other
/// drivers: the commitment order, each rover's chosen policy, and the beliefs after fusion.
#[derive(Debug, Clone, PartialEq)]
pub struct RoundTrace {
    /// The round.
    pub round: u32,
    /// Commitment order (active rovers).
    pub order: Vec<usize>,
    /// (rover, committed policy) in commitment order.
    pub commitments: Vec<(usize, usize)>,
    /// Each rover's natural parameter after fusion.
    pub eta: Vec<Vec<f64>>,
    /// The actions taken in the round: (rover, step, action), in step order.
    pub actions: Vec<(usize, u32, Action)>,
    /// Discounted team reward so far.
    pub reward: f64,
}

/// The commitment order of `round`: the active rovers, shuffled by the round's stream.
pub fn commit_order(seed: u64, trial: u64, round: u32, active: &[usize]) -> Vec<usize> {
    let mut order = active.to_vec();
    order.shuffle(&mut stream(seed, trial, ANY_ROBOT, round, Purpose::CommitOrder));
    order
}

/// [`run_trial`], calling `trace` after every round.
pub fn run_trial_traced(
    cfg: &RsConfig,
    seed: u64,
    trial: u64,
    arm: &Arm,
    trace: &mut dyn FnMut(&RoundTrace),
) -> TrialMetrics {
    let layout = Layout::draw(cfg, seed, trial);
    let mut world = World::new(cfg, seed, trial);
    let truth = world.truth().to_vec();
    let n = cfg.robots;
    let mut rovers: Vec<Rover> = (0..n)
        .map(|i| Rover::new(i, cfg, &layout.rocks, layout.starts[i], arm, Some(truth.clone())))
        .collect();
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
        for &i in &active {
            rovers[i].begin_round(round, world.position(i));
        }

        // Plan: naive rovers plan alone; coordinated rovers commit in the round's order,
        // each given the messages of those before it.
        let started = Instant::now();
        let order = commit_order(seed, trial, round, &active);
        let mut messages: Vec<AnticipatedMessage<FinitePlan>> = Vec::new();
        let mut commitments = Vec::with_capacity(active.len());
        let coordinated = matches!(arm.planning, Planning::Coordinated(_));
        for &i in if coordinated { &order } else { &active } {
            let c = rovers[i].plan(&messages);
            commitments.push((i, c.candidate.policy));
            if coordinated {
                let (p, w) = message_bytes(&anticipated_counts(&c.message));
                ant_payload += p;
                ant_wire += w;
                ant_msgs += 1;
                messages.push(c.message);
            }
        }
        plan_us += started.elapsed().as_secs_f64() * 1e6;
        plan_rounds += 1;

        // Act for T steps; within a step rovers act in id order.
        let mut taken = Vec::new();
        for step in 0..cfg.period {
            let t = t0 + step;
            if t >= cfg.horizon {
                break;
            }
            for (i, rover) in rovers.iter_mut().enumerate() {
                if world.has_exited(i) {
                    continue;
                }
                let action = rover.next_action(t);
                taken.push((i, t, action));
                let res = world.step(i, t, action);
                m.episode_steps = f64::from(t + 1);
                m.reward += cfg.discount.powi(t as i32) * res.reward;
                rover.observe(&res, world.position(i));
            }
        }
        m.co_sense += (0..cfg.rocks)
            .filter(|&r| active.iter().filter(|&&i| rovers[i].sensed()[r]).count() >= 2)
            .count() as f64;

        // Fuse.
        let realized: Vec<(usize, Realized)> = active.iter().map(|&i| (i, rovers[i].realized())).collect();
        if arm.fusion.is_some() {
            // The realized message: the evidence block and the consumption block.
            for (_, r) in &realized {
                let (p, w) = message_bytes(&[r.increment.nnz(), r.consumed.len()]);
                real_payload += p;
                real_wire += w;
                real_msgs += 1;
            }
        }
        let refs: Vec<(usize, &Realized)> = realized.iter().map(|(i, r)| (*i, r)).collect();
        for rover in &mut rovers {
            let refused = rover.fuse(round, &refs);
            debug_assert_eq!(refused, 0, "in-process increments are always valid");
        }
        let central = central_logodds(cfg, &world);
        for &i in &active {
            let eta = rovers[i].eta();
            kl_sum += logodds_kl(&central, eta);
            kl_rev_sum += logodds_kl(eta, &central);
            kl_count += 1;
            let err = eta.iter().zip(&central).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
            m.fusion_error = m.fusion_error.max(err);
        }
        trace(&RoundTrace {
            round,
            order: if coordinated { order } else { active.clone() },
            commitments,
            eta: rovers.iter().map(|r| r.eta().to_vec()).collect(),
            actions: taken,
            reward: m.reward,
        });
    }

    m.kl = kl_sum / kl_count.max(1) as f64;
    m.kl_reverse = kl_rev_sum / kl_count.max(1) as f64;
    m.belief_accuracy = rovers
        .iter()
        .map(|r| {
            r.eta()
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn logodds_kl_matches_the_closed_form() {
        let kl = |p: f64, q: f64| p * (p / q).ln() + (1.0 - p) * ((1.0 - p) / (1.0 - q)).ln();
        let s = |x: f64| 1.0 / (1.0 + (-x).exp());
        for (x, y) in [(2.2, 6.6), (0.0, 3.0), (4.0, -4.0), (-1.5, 0.3)] {
            let got = logodds_kl(&[x], &[y]);
            assert!((got - kl(s(x), s(y))).abs() < 1e-12, "{x} {y}: {got}");
        }
        assert!((logodds_kl(&[2.2, 0.0], &[6.6, 3.0]) - kl(s(2.2), s(6.6)) - kl(0.5, s(3.0))).abs() < 1e-12);
        // Saturated beliefs stay finite.
        assert!(logodds_kl(&[3.0], &[800.0]).is_finite());
    }
}
