//! The foraging world: the truth (apples or yield distributions), the robots' cells,
//! which sites are emptied, and the data log from which it computes the centralized
//! posterior (module docs of [`super`] for the rules).

use rand::Rng;

use super::{Action, Cell, ForagingConfig, Layout, MAX_READINGS, Obs, Variant, chebyshev};
use crate::rng::{ANY_ROBOT, Purpose, stream};

/// One observation in the world's data log.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoggedObs {
    /// Step at which it was taken.
    pub t: u32,
    /// Robot that took it.
    pub robot: usize,
    /// Site observed.
    pub site: usize,
    /// Binary: a reading (`true`) or a collection (`false`). Dirichlet: always a harvest.
    pub reading: bool,
    /// Binary reading: 1 if it reported an apple; collection: apples collected;
    /// Dirichlet: the yield.
    pub value: u8,
}

/// The world of one trial.
#[derive(Debug, Clone)]
pub struct World {
    cfg: ForagingConfig,
    seed: u64,
    trial: u64,
    layout: Layout,
    /// Binary: whether each site held an apple at the start.
    apple: Vec<bool>,
    /// Dirichlet: each site's yield distribution over {0, 1, 2}.
    theta: Vec<[f64; 3]>,
    /// Binary: the site has been emptied (collected, or found empty).
    emptied: Vec<bool>,
    /// Dirichlet: the last step at which the site was harvested.
    harvested: Vec<Option<u32>>,
    pos: Vec<Cell>,
    log: Vec<LoggedObs>,
}

impl World {
    /// The world of trial `trial` under `seed`: layout, apples and yield distributions
    /// from the environment streams, so every arm of a trial sees the same world.
    pub fn new(cfg: &ForagingConfig, seed: u64, trial: u64) -> Self {
        let layout = Layout::draw(cfg, seed, trial);
        let mut rng = stream(seed, trial, ANY_ROBOT, 1, Purpose::Environment);
        let (apple, theta) = match cfg.variant {
            Variant::Binary => {
                let apple = (0..cfg.sites).map(|s| s == 0 || rng.random::<bool>()).collect();
                (apple, Vec::new())
            }
            Variant::Dirichlet => {
                let theta = (0..cfg.sites)
                    .map(|s| {
                        if s == 0 {
                            return [0.0, 0.0, 1.0];
                        }
                        // Dir(1, 1, 1): normalized standard exponentials.
                        let e: [f64; 3] = std::array::from_fn(|_| -(1.0 - rng.random::<f64>()).ln());
                        let total: f64 = e.iter().sum();
                        e.map(|x| x / total)
                    })
                    .collect();
                (Vec::new(), theta)
            }
        };
        Self {
            cfg: *cfg,
            seed,
            trial,
            pos: layout.starts.clone(),
            layout,
            apple,
            theta,
            emptied: vec![false; cfg.sites],
            harvested: vec![None; cfg.sites],
            log: Vec::new(),
        }
    }

    /// The configuration.
    pub fn config(&self) -> &ForagingConfig {
        &self.cfg
    }

    /// The layout (known to the robots).
    pub fn layout(&self) -> &Layout {
        &self.layout
    }

    /// Binary: whether each site held an apple at the start (metrics and tests only).
    pub fn apples(&self) -> &[bool] {
        &self.apple
    }

    /// Dirichlet: the yield distributions (metrics and tests only).
    pub fn theta(&self) -> &[[f64; 3]] {
        &self.theta
    }

    /// Binary: which sites are emptied.
    pub fn emptied(&self) -> &[bool] {
        &self.emptied
    }

    /// The data log.
    pub fn log(&self) -> &[LoggedObs] {
        &self.log
    }

    /// Robot `robot`'s cell.
    pub fn position(&self, robot: usize) -> Cell {
        self.pos[robot]
    }

    /// Execute `action` of robot `robot` at step `t`: the undiscounted reward and the
    /// observation.
    pub fn step(&mut self, robot: usize, t: u32, action: Action) -> (f64, Obs) {
        let mut reward = 0.0;
        if let Action::Move(dx, dy) = action {
            let (x, y) = self.pos[robot];
            let k = self.cfg.size;
            self.pos[robot] = ((x + dx).clamp(0, k - 1), (y + dy).clamp(0, k - 1));
            reward -= self.cfg.step_cost;
        }
        let cell = self.pos[robot];
        let mut rng = stream(self.seed, self.trial, robot as u32, t, Purpose::Observation);
        let mut obs = Obs {
            cell,
            harvest: None,
            readings: Vec::new(),
        };
        if let Some(s) = self.layout.site_at(cell) {
            match self.cfg.variant {
                Variant::Binary if !self.emptied[s] => {
                    self.emptied[s] = true;
                    let got = u8::from(self.apple[s]);
                    reward += self.cfg.apple_reward * f64::from(got);
                    obs.harvest = Some((s, got));
                    self.log.push(LoggedObs {
                        t,
                        robot,
                        site: s,
                        reading: false,
                        value: got,
                    });
                }
                Variant::Dirichlet if self.harvested[s] != Some(t) => {
                    self.harvested[s] = Some(t);
                    let u: f64 = rng.random();
                    let th = self.theta[s];
                    let y = if u < th[0] {
                        0
                    } else if u < th[0] + th[1] {
                        1
                    } else {
                        2
                    };
                    // The known site yields 2 for sure (θ = (0, 0, 1)).
                    let y = if s == 0 { 2 } else { y };
                    reward += self.cfg.apple_reward * f64::from(y);
                    obs.harvest = Some((s, y));
                    self.log.push(LoggedObs {
                        t,
                        robot,
                        site: s,
                        reading: false,
                        value: y,
                    });
                }
                _ => {}
            }
        }
        if self.cfg.variant == Variant::Binary {
            for s in 1..self.cfg.sites {
                if self.emptied[s] || chebyshev(cell, self.layout.sites[s]) > 1 {
                    continue;
                }
                debug_assert!(obs.readings.len() < MAX_READINGS);
                let correct = rng.random::<f64>() < self.cfg.accuracy;
                let good = self.apple[s] == correct;
                obs.readings.push((s, good));
                self.log.push(LoggedObs {
                    t,
                    robot,
                    site: s,
                    reading: true,
                    value: u8::from(good),
                });
            }
        }
        (reward, obs)
    }

    /// The centralized posterior over the observations of the log that `keep` accepts
    /// (given the robot and the round, which is the step since T = 1), summed directly
    /// from the log: binary, the prior log-odds plus `±ln(ζ/(1−ζ))` per reading;
    /// Dirichlet, the prior counts plus one count per harvest of an uncertain site.
    pub fn central_where(&self, keep: &dyn Fn(usize, u32) -> bool) -> Vec<f64> {
        let kept = self.log.iter().filter(|o| keep(o.robot, o.t));
        match self.cfg.variant {
            Variant::Binary => {
                let llr = (self.cfg.accuracy / (1.0 - self.cfg.accuracy)).ln();
                let mut eta = vec![self.cfg.prior_logodds; self.cfg.uncertain()];
                for o in kept.filter(|o| o.reading) {
                    eta[o.site - 1] += if o.value == 1 { llr } else { -llr };
                }
                eta
            }
            Variant::Dirichlet => {
                let mut a = vec![self.cfg.prior_count; 3 * self.cfg.uncertain()];
                for o in kept.filter(|o| o.site > 0) {
                    a[3 * (o.site - 1) + usize::from(o.value)] += 1.0;
                }
                a
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A world with a chosen layout and truth.
    fn world(variant: Variant, robots: usize, sites: Vec<Cell>, starts: Vec<Cell>) -> World {
        let cfg = ForagingConfig::new(variant, robots);
        let mut w = World::new(&cfg, 1, 0);
        w.layout = Layout { sites, starts };
        w.pos = w.layout.starts.clone();
        w
    }

    #[test]
    fn a_move_costs_and_idling_is_free() {
        let mut w = world(Variant::Binary, 2, vec![(2, 2), (0, 2)], vec![(0, 0), (1, 0)]);
        w.apple = vec![true, false];
        let (r, o) = w.step(0, 0, Action::Move(1, 0));
        assert_eq!(r, -0.3);
        assert_eq!(o.cell, (1, 0));
        assert_eq!(w.step(1, 0, Action::Stay).0, 0.0);
        // Off the grid: the robot stays, the move still costs.
        let (r, o) = w.step(0, 1, Action::Move(0, -1));
        assert_eq!((r, o.cell), (-0.3, (1, 0)));
    }

    #[test]
    fn binary_first_arrival_collects_once_and_ties_go_to_the_lowest_id() {
        let mut w = world(Variant::Binary, 2, vec![(1, 1), (2, 2)], vec![(0, 1), (1, 0)]);
        w.apple = vec![true, true];
        // Both reach site 0 in step 0; robot 0 acts first and collects.
        let (r0, o0) = w.step(0, 0, Action::Move(1, 0));
        let (r1, o1) = w.step(1, 0, Action::Move(0, 1));
        assert_eq!((r0, o0.harvest), (-0.3 + 10.0, Some((0, 1))));
        assert_eq!((r1, o1.harvest), (-0.3, None));
        assert!(w.emptied()[0]);
        // No regrowth: staying on an emptied site earns nothing.
        assert_eq!(w.step(0, 1, Action::Stay).0, 0.0);
        // A site without an apple is emptied (found empty) and pays nothing.
        w.apple[1] = false;
        w.pos[1] = (2, 1);
        let (r, o) = w.step(1, 2, Action::Move(0, 1));
        assert_eq!((r, o.harvest), (-0.3, Some((1, 0))));
        assert!(w.emptied()[1]);
    }

    #[test]
    fn binary_readings_cover_uncertain_unemptied_sites_within_one_cell() {
        let mut w = world(
            Variant::Binary,
            3,
            vec![(0, 0), (2, 2), (3, 3)],
            vec![(1, 1), (3, 0), (0, 3)],
        );
        w.apple = vec![true, true, false];
        // From (2, 1): site 1 at (2, 2) is within 1, site 2 at (3, 3) is not, site 0 is known.
        let (_, o) = w.step(0, 0, Action::Move(1, 0));
        assert_eq!(o.readings.iter().map(|r| r.0).collect::<Vec<_>>(), vec![1]);
        // From (2, 2) (on site 1, which it empties): only site 2.
        let (_, o) = w.step(0, 1, Action::Move(0, 1));
        assert_eq!(o.harvest, Some((1, 1)));
        assert_eq!(o.readings.iter().map(|r| r.0).collect::<Vec<_>>(), vec![2]);
        // Readings are about 90% correct.
        let mut correct = 0;
        for t in 0..2000 {
            let (_, o) = w.step(0, 10 + t, Action::Stay);
            correct += usize::from(!o.readings[0].1);
        }
        assert!((1700..1900).contains(&correct), "{correct}");
    }

    #[test]
    fn dirichlet_harvests_every_step_once_per_site_with_yields_in_range() {
        let mut w = world(Variant::Dirichlet, 2, vec![(1, 1), (2, 2)], vec![(1, 1), (2, 2)]);
        // Robot 0 stays on the known site: 2 apples every step (10 reward).
        for t in 0..5 {
            let (r, o) = w.step(0, t, Action::Stay);
            assert_eq!((r, o.harvest), (10.0, Some((0, 2))));
        }
        // Robot 1 joins robot 0 on the known site in step 5: robot 0 harvests first.
        w.pos[1] = (1, 2);
        let (r0, _) = w.step(0, 5, Action::Stay);
        let (r1, o1) = w.step(1, 5, Action::Move(0, -1));
        assert_eq!((r0, r1, o1.harvest), (10.0, -0.3, None));
        // Ties within a step go to the lowest id whatever the order of arrival: in step
        // 6 robot 0 (lower id, acting first) harvests, robot 1 does not.
        let (_, o0) = w.step(0, 6, Action::Stay);
        let (_, o1) = w.step(1, 6, Action::Stay);
        assert!(o0.harvest.is_some() && o1.harvest.is_none());
        // An uncertain site: yields in {0, 1, 2}, frequencies near θ.
        w.pos[1] = (2, 2);
        let mut counts = [0usize; 3];
        for t in 100..4100 {
            let (r, o) = w.step(1, t, Action::Stay);
            let (s, y) = o.harvest.expect("alone on the site");
            assert_eq!(s, 1);
            assert_eq!(r, 5.0 * f64::from(y));
            counts[usize::from(y)] += 1;
        }
        for (c, p) in counts.iter().zip(w.theta()[1]) {
            assert!((*c as f64 / 4000.0 - p).abs() < 0.03, "{counts:?} {:?}", w.theta()[1]);
        }
        // The centralized posterior counts the harvests of the uncertain site only.
        let a = w.central_where(&|_, _| true);
        assert_eq!(a.len(), 3);
        assert_eq!(a.iter().sum::<f64>(), 3.0 + 4000.0);
    }

    #[test]
    fn layouts_are_distinct_seeded_cells() {
        for n in 2..7 {
            let cfg = ForagingConfig::new(Variant::Binary, n);
            assert_eq!(cfg.size, (n as i32 + 1).max(3));
            assert_eq!(cfg.horizon, 3 * cfg.size as u32);
            let l = Layout::draw(&cfg, 5, 9);
            let mut all: Vec<Cell> = l.sites.iter().chain(&l.starts).copied().collect();
            all.sort();
            all.dedup();
            assert_eq!(all.len(), 2 * n);
            assert_eq!(l, Layout::draw(&cfg, 5, 9));
            assert_ne!(l, Layout::draw(&cfg, 5, 10));
        }
    }
}
