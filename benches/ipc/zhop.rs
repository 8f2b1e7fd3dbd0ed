//! One hop over fedaif's Zenoh transport (cargo feature `zenoh`): the same ping-pong of
//! real wire blocks as the iceoryx2 variant, between a world endpoint (the pinger, which
//! listens on a loopback TCP port of the run's own) and robot 0 (the ponger, a client
//! connected to it), blocking on the receive channel.

use std::collections::HashMap;
use std::time::{Duration, Instant};

use anyhow::{Result, bail};
use fedaif::runtime::Addressee;
use fedaif::runtime::iox2::Role;
use fedaif::runtime::zenoh::{Zenoh, ZenohOptions};

use super::common::{self, STOP, entries};
use super::hop::{ANSWER, HopParams, IDLE, SETUP, fedaif_recv, fedaif_send_to, measure};

pub fn run(p: HopParams) -> Result<()> {
    let role = if p.side == 0 { Role::World } else { Role::Robot(0) };
    let mut t = Zenoh::open(&p.run, role, 1, &ZenohOptions::loopback(SETUP))?;
    if p.side == 0 {
        let blocks: Vec<_> = p.entries.iter().map(|&c| entries(c)).collect();
        let peer = [Addressee::Robot(0)];
        let result = measure(&p, |k, seq, first| {
            let (idx, val) = &blocks[k];
            fedaif_send_to(&mut t, &peer, 0, seq, idx, val)?;
            // The first ping is repeated until answered (the peer may still connect).
            let patience = if first { Duration::from_millis(200) } else { ANSWER };
            let give_up = Instant::now() + SETUP;
            loop {
                match fedaif_recv(&mut t, Instant::now() + patience, &|s, r| s == 1 && r == seq)? {
                    Some(_) => return Ok(()),
                    None if first && Instant::now() < give_up => fedaif_send_to(&mut t, &peer, 0, seq, idx, val)?,
                    None => bail!("Zenoh pinger: no answer to ping {seq}"),
                }
            }
        })?;
        let (idx, val) = entries(1);
        fedaif_send_to(&mut t, &peer, 0, STOP, &idx, &val)?;
        // Zenoh has no subscriber count to wait on: give the stop a moment to leave.
        let _ = fedaif_recv(&mut t, Instant::now() + Duration::from_millis(300), &|_, _| false);
        common::write_result(&p.out, &result)
    } else {
        let mut cache: HashMap<usize, (Vec<u16>, Vec<f64>)> = HashMap::new();
        loop {
            let Some((_, round, count)) = fedaif_recv(&mut t, Instant::now() + IDLE, &|s, _| s == 0)? else {
                bail!("Zenoh ponger: no ping for {IDLE:?}");
            };
            if round == STOP {
                return Ok(());
            }
            let (idx, val) = cache.entry(count).or_insert_with(|| entries(count));
            fedaif_send_to(&mut t, &[Addressee::World], 1, round, idx, val)?;
        }
    }
}
