//! fedaif: federated active inference with anticipated evidence (FedAIF-AE).
//!
//! Robots that share a conjugate belief make the same mistake twice: fusing local
//! posteriors counts the common prior once per robot, and planning under one shared
//! belief sends every robot after the same unknown. Both are fixed by one additive
//! message in the coordinates of the shared natural parameter: *realized* evidence
//! increments are added at fusion ([`fusion`], Prop. 1), and committed robots broadcast
//! the *anticipated* increment of their plan so that later robots plan by their
//! conditional information gain (Definition 4, Theorem 1).
//!
//! Modules:
//! - [`family`]: the [`family::ConjugateFamily`] trait and its three families
//!   ([`family::Dirichlet`], [`family::Gaussian`], [`family::Finite`]).
//! - [`fusion`]: naive, exact and covariance-intersection fusion, and the idempotent
//!   increment [`fusion::Ledger`].
//! - [`wire`]: the fixed-layout sparse increment blocks exchanged between robots.
//! - [`plan`]: naive planning, sequential commitment with anticipated messages, and
//!   centralized joint enumeration, generic over the family.
//! - [`rng`]: seeded portable random streams keyed by (seed, trial, robot, round, purpose).
//! - [`testbed`]: the paper's testbeds, each split into a world and a robot model.
//! - [`round`]: Algorithm 1 once: the generic member state, the agent, the referee and the round loop.
//! - [`runtime`]: the world and robot parties over a transport (threads, or iceoryx2
//!   shared memory between processes).
//! - [`experiment`]: paired experiments (arms, runner, statistics, reports).
//! - [`figure`]: figures drawn by the program (PNG and SVG).
//! - [`demo`]: the `fedaif demo` walk-through.
#![warn(missing_docs)]
#![deny(unsafe_code)]

#[cfg(not(target_endian = "little"))]
compile_error!("fedaif's wire format is little-endian and is read in place; big-endian hosts are not supported");

pub mod demo;
pub mod experiment;
pub mod family;
pub mod figure;
pub mod fusion;
pub mod logging;
pub mod plan;
pub mod report;
pub mod rng;
pub mod round;
pub mod runtime;
pub mod testbed;
pub mod wire;
