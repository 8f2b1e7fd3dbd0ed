//! Planning time per round (sequential commitment, Algorithm 1 step 1) for each family
//! at the paper's sizes: RockSample RS(7,8) with n = 3 (finite class, exact finite sum
//! and mean increment), the first round of both foraging variants with n = 2..6 (CF-CP,
//! and centralized joint enumeration up to n = 5; the paper: 0.07-0.78 ms and 0.14 /
//! 1.5 / 22 ms at n = 2 / 3 / 4), and a
//! monitoring-sized Gaussian instance (m = 144 RBF features, 64 candidate waypoints,
//! samples every 0.15 of travel) with n = 3. The paper reports 0.85 ms, 0.07-0.78 ms and
//! 13.7 ms per round.
//!
//! Run: `cargo bench --bench planning`; CI runs it once with `-- --test`.

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use fedaif::family::gaussian::kernels::{Isa, use_isa};
use std::hint::black_box;

use fedaif::family::{ConjugateFamily, Finite, Gaussian, GaussianPlan};
use fedaif::plan::{
    Candidate, Coordinated, EpistemicMode, PlanConfig, Rollouts, joint_enumeration, sequential_commitment,
};
use fedaif::rng::{ANY_ROBOT, Purpose, stream};
use fedaif::testbed::foraging::{Forager, ForagingBinary, ForagingConfig, ForagingDirichlet, Layout as SiteLayout};
use fedaif::testbed::rocksample::{Layout, RoverModel, RsConfig};
use fedaif::testbed::{Testbed, TestbedArgs};
use rand::Rng;

fn cfg_of(epistemic: EpistemicMode, pragmatic: bool) -> PlanConfig {
    PlanConfig {
        epistemic,
        pragmatic,
        epistemic_weight: 1.0,
    }
}

fn rocksample(c: &mut Criterion) {
    let rs = RsConfig::new(7, 8, 3);
    let layout = Layout::draw(&rs, 1, 0);
    let fam = Finite::binary(rs.rocks).unwrap();
    let eta = fam.prior_uniform();
    let rho = vec![1.0; rs.rocks];
    let models: Vec<RoverModel> = layout
        .starts
        .iter()
        .map(|&pos| RoverModel {
            cfg: &rs,
            rocks: &layout.rocks,
            pos,
            t0: 0,
            known: None,
        })
        .collect();
    let dyn_models: Vec<&dyn Rollouts<_>> = models.iter().map(|m| m as &dyn Rollouts<_>).collect();
    let mut g = c.benchmark_group("plan_round/rocksample_7x8_n3");
    for (name, mode) in [("cp_exact", EpistemicMode::Exact), ("cp_mean", EpistemicMode::Mean)] {
        let pc = cfg_of(mode, true);
        g.bench_function(name, |b| {
            b.iter(|| sequential_commitment(&fam, black_box(&eta), &rho, &dyn_models, &[2, 0, 1], 0, &pc))
        });
    }
    g.finish();
}

/// One foraging round at the start of trial 0 (seed 1) of variant `T` with n robots:
/// CF-CP (sequential commitment with the testbed's own candidates, in id order) and, up
/// to n = 5, centralized joint enumeration over the same candidates and objective.
/// A forager's candidates at step 0 under (eta, resources).
type ForagerCandidates<P> = fn(&Forager, &[f64], &[f64]) -> Vec<Candidate<P>>;

fn foraging_variant<T, P>(c: &mut Criterion, label: &str, candidates: ForagerCandidates<P>)
where
    T: Testbed<Config = ForagingConfig, Model = Forager>,
    T::Family: Coordinated<Plan = P>,
    P: Clone,
{
    let mut g = c.benchmark_group(format!("plan_round/foraging_{label}"));
    for n in [2usize, 3, 4, 5, 6] {
        let cfg = T::configure(&TestbedArgs {
            map: String::new(),
            robots: n,
            prior_logodds: 0.0,
            field: None,
            truncate: None,
        })
        .unwrap();
        let fam = T::family(&cfg);
        let eta = T::prior(&cfg);
        let rho = T::resources(&cfg);
        let layout = SiteLayout::draw(&cfg, 1, 0);
        let models: Vec<Forager> = layout
            .starts
            .iter()
            .map(|&p| Forager::new(&cfg, layout.clone(), p))
            .collect();
        let rollouts: Vec<_> = models
            .iter()
            .map(|m| move |e: &[f64], r: &[f64]| candidates(m, e, r))
            .collect();
        let dyns: Vec<&dyn Rollouts<P>> = rollouts.iter().map(|f| f as &dyn Rollouts<P>).collect();
        let order: Vec<usize> = (0..n).collect();
        let pc = cfg_of(EpistemicMode::Exact, true);
        g.bench_with_input(BenchmarkId::new("cf_cp", n), &n, |b, _| {
            b.iter(|| sequential_commitment(&fam, black_box(&eta), &rho, &dyns, &order, 0, &pc))
        });
        if n <= 5 {
            let refs: Vec<&Forager> = models.iter().collect();
            let tv = |a: &[&Candidate<P>]| Forager::team_value(&refs, &eta, &rho, a);
            g.bench_with_input(BenchmarkId::new("joint", n), &n, |b, _| {
                b.iter(|| {
                    let cands: Vec<Vec<Candidate<P>>> = models.iter().map(|m| candidates(m, &eta, &rho)).collect();
                    joint_enumeration(&fam, black_box(&eta), &cands, &tv, 1.0, 1 << 20)
                })
            });
        }
    }
    g.finish();
}

fn foraging(c: &mut Criterion) {
    foraging_variant::<ForagingBinary, _>(c, "binary", |m, e, r| m.binary_candidates(0, e, r));
    foraging_variant::<ForagingDirichlet, _>(c, "dirichlet", |m, e, r| m.dirichlet_candidates(0, e, r));
}

/// RBF features on a 12×12 grid of centers, lengthscale 0.12: the monitoring testbed's
/// feature function (the separable product of the two axes' factors).
fn rbf(x: (f64, f64)) -> Vec<f64> {
    fedaif::testbed::monitoring::dense_features(12, 0.12, [x.0, x.1])
}

struct Waypoints {
    pos: (f64, f64),
}

impl Rollouts<GaussianPlan> for Waypoints {
    fn candidates(&self, _eta: &[f64], _resources: &[f64]) -> Vec<Candidate<GaussianPlan>> {
        let mut out = Vec::with_capacity(64);
        for i in 0..8 {
            for j in 0..8 {
                let w = ((i as f64 + 0.5) / 8.0, (j as f64 + 0.5) / 8.0);
                let len = ((w.0 - self.pos.0).powi(2) + (w.1 - self.pos.1).powi(2)).sqrt();
                let k = ((len / 0.15).floor() as usize).max(1);
                let features = (1..=k)
                    .map(|s| {
                        let f = s as f64 / k as f64;
                        rbf((self.pos.0 + f * (w.0 - self.pos.0), self.pos.1 + f * (w.1 - self.pos.1)))
                    })
                    .collect();
                out.push(Candidate::new(8 * i + j, -len, GaussianPlan { features }));
            }
        }
        out
    }
}

fn monitoring(c: &mut Criterion) {
    let fam = Gaussian::new(144, 0.1).unwrap();
    let mut eta = fam.prior_isotropic(1.0);
    let mut rng = stream(1, 0, ANY_ROBOT, 0, Purpose::Instance);
    // Some earlier samples, so the precision is not diagonal.
    let rows: Vec<(Vec<f64>, f64)> = (0..30)
        .map(|_| (rbf((rng.random(), rng.random())), rng.random_range(-1.0..1.0)))
        .collect();
    let refs: Vec<(&[f64], f64)> = rows.iter().map(|(p, y)| (p.as_slice(), *y)).collect();
    fam.increment(&refs).add_to(&mut eta, 1.0);
    assert!(fam.is_proper(&eta));
    let robots = [
        Waypoints { pos: (0.1, 0.1) },
        Waypoints { pos: (0.5, 0.9) },
        Waypoints { pos: (0.9, 0.3) },
    ];
    let models: Vec<&dyn Rollouts<GaussianPlan>> = robots.iter().map(|r| r as &dyn Rollouts<_>).collect();
    let pc = cfg_of(EpistemicMode::Exact, false);
    let mut g = c.benchmark_group("plan_round/gaussian_monitoring_m144_n3");
    g.sample_size(10);
    g.bench_function("cp", |b| {
        b.iter(|| sequential_commitment(&fam, black_box(&eta), &[], &models, &[0, 1, 2], 0, &pc))
    });
    g.finish();
}

/// The monitoring testbed's own robot models (`src/testbed/monitoring/`): trial 0's
/// starts, every reachable waypoint a candidate, after 30 random samples.
fn monitoring_testbed(c: &mut Criterion) {
    use fedaif::testbed::monitoring::codec::State;
    use fedaif::testbed::monitoring::{Explorer, MonitoringConfig};
    use fedaif::testbed::{RobotModel, Testbed};
    let mc = MonitoringConfig::synthetic(3);
    let fam = fedaif::testbed::monitoring::Monitoring::family(&mc);
    let mut eta = fedaif::testbed::monitoring::Monitoring::prior(&mc);
    let mut rng = stream(1, 0, ANY_ROBOT, 0, Purpose::Instance);
    let rows: Vec<(Vec<f64>, f64)> = (0..30)
        .map(|_| {
            (
                mc.features_at([rng.random(), rng.random()]),
                rng.random_range(-1.0..1.0),
            )
        })
        .collect();
    let refs: Vec<(&[f64], f64)> = rows.iter().map(|(p, y)| (p.as_slice(), *y)).collect();
    fam.increment(&refs).add_to(&mut eta, 1.0);
    let robots: Vec<Explorer> = mc
        .starts(1, 0)
        .into_iter()
        .map(|w| {
            Explorer::new(
                &mc,
                State {
                    waypoint: w,
                    travelled: 0.0,
                },
            )
        })
        .collect();
    let rollouts: Vec<_> = robots
        .iter()
        .map(|r| move |e: &[f64], rho: &[f64]| r.candidates(0, e, rho))
        .collect();
    let models: Vec<&dyn Rollouts<GaussianPlan>> = rollouts.iter().map(|r| r as &dyn Rollouts<_>).collect();
    let pc = cfg_of(EpistemicMode::Exact, true);
    let mut g = c.benchmark_group("plan_round/monitoring_testbed_m144_n3");
    g.sample_size(10);
    g.bench_function("cp", |b| {
        b.iter(|| sequential_commitment(&fam, black_box(&eta), &[], &models, &[0, 1, 2], 0, &pc))
    });
    g.finish();
    // The same round with the dense kernels compiled for each instruction set this CPU
    // runs (the same bits; `fedaif::family::gaussian::kernels`), in one run.
    let mut g = c.benchmark_group("plan_round/monitoring_testbed_m144_n3_by_isa");
    g.sample_size(10);
    for isa in Isa::available() {
        use_isa(Some(isa)).expect("an available instruction set");
        g.bench_function(format!("{isa:?}"), |b| {
            b.iter(|| sequential_commitment(&fam, black_box(&eta), &[], &models, &[0, 1, 2], 0, &pc))
        });
    }
    use_isa(None).expect("the default");
    g.finish();
}

criterion_group!(benches, rocksample, foraging, monitoring, monitoring_testbed);
criterion_main!(benches);
