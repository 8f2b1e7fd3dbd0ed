//! The commitment round with no-op planning: n robot processes over the fedaif [`Iox2`]
//! transport (a team of n); robot 0 publishes its block, robot i publishes as soon as it
//! has robot i − 1's block of the round, and robot 0 starts the next round when it has
//! robot n − 1's. Every robot timestamps (monotonic clock, shared by the host's processes)
//! the moment it could plan: robot 0 when it publishes, robot i when it received i − 1's
//! block. The chain latency of a round is robot n − 1's time minus robot 0's (n − 1 hops).

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Result, bail};
use serde::{Deserialize, Serialize};

use super::common::{self, STOP, entries, now_ns};
use super::hop::{End, fedaif_recv, fedaif_send, fedaif_send_to};
use fedaif::runtime::Addressee;

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ChainParams {
    pub run: String,
    pub n: usize,
    pub id: usize,
    pub warmup: usize,
    pub rounds: usize,
    pub max_secs: f64,
    /// Entries of each robot's block.
    pub entries: usize,
    pub out: PathBuf,
    /// How the robots wait ([`fedaif::runtime::iox2::Iox2::set_spin`]); `None`: blocking.
    #[serde(default)]
    pub wait: Option<Duration>,
    /// Over fedaif's Zenoh transport instead (cargo feature `zenoh`): the endpoint of
    /// the world process ([`world`]) through which the robots' blocks pass, as in a team.
    #[serde(default)]
    pub zenoh: Option<String>,
}

/// Per measured round: robot 0's publish time, or robot i's receipt of i − 1's block (ns).
#[derive(Debug, Clone, Serialize, Deserialize, Default)]
pub struct ChainResult {
    pub t_ns: Vec<u64>,
}

/// Over Zenoh: the world's endpoint, which routes the robots' blocks (the default star
/// of a team), until robot 0 says stop or nothing has come for a minute.
#[cfg(feature = "zenoh")]
pub fn world(p: ChainParams) -> Result<()> {
    let endpoint = p.zenoh.as_deref().unwrap_or_default();
    let mut t = super::hop::zenoh_open(&p.run, fedaif::runtime::iox2::Role::World, p.n, endpoint, p.wait)?;
    let idle = Duration::from_secs(60);
    while fedaif_recv(&mut t, Instant::now() + idle, &|s, r| s == 0 && r == STOP)?.is_some_and(|(_, r, _)| r != STOP) {}
    // Let the stop reach every robot before the world's session closes.
    let _ = fedaif_recv(&mut t, Instant::now() + Duration::from_millis(500), &|_, _| false);
    Ok(())
}

pub fn robot(p: ChainParams) -> Result<()> {
    let mut end = End::open(&p.run, p.id, p.n, p.wait, p.zenoh.as_deref())?;
    let t = end.transport();
    let (idx, val) = entries(p.entries);
    let me = p.id as u16;
    let last = (p.n - 1) as u16;
    // As in the runtime, a robot's block wakes only the next robot of the chain (the
    // last one's wakes robot 0); every robot still receives every block.
    let next = [Addressee::Robot((p.id + 1) % p.n)];
    let mut out = ChainResult::default();
    let answer = Duration::from_secs(10);
    if p.id == 0 {
        let started = Instant::now();
        let mut round = 0u32;
        loop {
            round += 1;
            let first = round == 1;
            let t0 = now_ns();
            fedaif_send_to(t, &next, me, round, &idx, &val)?;
            let patience = if first { Duration::from_millis(200) } else { answer };
            let give_up = Instant::now() + super::hop::SETUP;
            loop {
                match fedaif_recv(t, Instant::now() + patience, &|s, r| s == last && r == round)? {
                    Some(_) => break,
                    None if first && Instant::now() < give_up => fedaif_send_to(t, &next, me, round, &idx, &val)?,
                    None => bail!("chain: robot 0 got no block of round {round} from robot {last}"),
                }
            }
            if round as usize > p.warmup {
                out.t_ns.push(t0);
            }
            let measured = out.t_ns.len();
            if measured >= p.rounds || (measured >= 10 && started.elapsed().as_secs_f64() > p.max_secs) {
                break;
            }
        }
        fedaif_send(t, me, STOP, &idx, &val)?;
        end.linger(Duration::from_millis(300));
    } else {
        let prev = me - 1;
        let mut done = 0u32;
        loop {
            // Round 1 is answered each time robot 0 repeats it: over Zenoh a block put
            // before its subscribers were known is lost, so the first round may need
            // several tries to pass down the whole chain.
            let want = |s: u16, r: u32| (s == prev && (r > done || r == 1)) || (s == 0 && r == STOP);
            let Some((s, round, _)) = fedaif_recv(t, Instant::now() + answer, &want)? else {
                bail!("chain: robot {me} got nothing from robot {prev}");
            };
            let t1 = now_ns();
            if s == 0 && round == STOP {
                break;
            }
            done = round;
            fedaif_send_to(t, &next, me, round, &idx, &val)?;
            if round as usize > p.warmup {
                out.t_ns.push(t1);
            }
        }
    }
    common::write_result(&p.out, &out)
}
