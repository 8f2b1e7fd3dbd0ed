//! Algorithm 1 as agents: each robot's phases (plan, act, fuse) live in one type that
//! every driver calls, the in-process experiment driver as well as the robot process.

pub mod rocksample;
