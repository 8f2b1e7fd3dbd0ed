//! The paper's testbeds (Sec. 8). Each is split into a *world* (truth, dynamics,
//! observations, rewards, the data log) and a *robot model* (belief coordinates,
//! candidate policies, rollouts), which never reads the truth, so that later the world
//! runs in its own process and every robot in its own (DESIGN.md principle 4).

pub mod rocksample;
