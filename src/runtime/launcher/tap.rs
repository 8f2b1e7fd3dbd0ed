//! `fedaif tap`: print the blocks of a running team as they pass, read from the world's
//! observer stream ([`crate::runtime::iox2::OBSERVE`]), which can never hold the team up:
//! a tap that falls behind (or is stopped) loses the oldest blocks and says how many.

use std::io::Write;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use super::{LaunchError, Result};
use crate::runtime::iox2::Observer;
use crate::runtime::{Origin, TransportError};
use crate::wire;

/// `fedaif tap`: observe a running team over iceoryx2.
#[derive(Debug, Clone, clap::Args)]
pub struct TapArgs {
    /// The team's run identifier (`fedaif team --run RUN`; the launcher prints it).
    #[arg(long)]
    pub run: String,
    /// Stop after this many blocks (0: no limit).
    #[arg(long, default_value_t = 0)]
    pub count: u64,
    /// Stop after this many seconds (also the wait for a team that is still starting).
    #[arg(long, default_value_t = 10.0)]
    pub timeout: f64,
}

/// Where a block came from, as the tap prints it.
fn from(origin: Origin) -> String {
    match origin {
        Origin::World(_) => "world".into(),
        Origin::Robot(i, _) => format!("robot{i}"),
        Origin::Observer(k, _) => format!("tap{k}"),
        Origin::Unchecked => "unknown".into(),
    }
}

/// Print one line per block (`KIND sender=S round=R count=N entries=[i:v ...] from=STREAM`)
/// until the count, the timeout or the team's end. Exit status 0 when it decoded a block,
/// 1 when it decoded none.
pub fn tap_main(args: &TapArgs) -> Result<ExitCode> {
    if !(args.timeout.is_finite() && args.timeout > 0.0) {
        return Err(LaunchError::Arg {
            flag: "--timeout",
            value: args.timeout.to_string(),
            need: "a positive number of seconds",
        });
    }
    let limit = Duration::from_secs_f64(args.timeout.min(1e9));
    let deadline = Instant::now() + limit;
    let mut obs = Observer::open(&args.run, limit).map_err(|source| LaunchError::Transport {
        who: "the tap".into(),
        source,
    })?;
    eprintln!("tap: reading the observer stream of run {}", args.run);
    let (mut decoded, mut bad, mut told) = (0u64, 0u64, 0u64);
    let mut out = std::io::stdout().lock();
    let why = loop {
        if args.count > 0 && decoded >= args.count {
            break "count reached";
        }
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            break "timeout";
        }
        let next = match obs.next(left.min(Duration::from_millis(50))) {
            Ok(n) => n,
            Err(TransportError::Interrupted) => break "interrupted",
            Err(source) => {
                return Err(LaunchError::Transport {
                    who: "the tap".into(),
                    source,
                });
            }
        };
        if obs.lost() > told {
            eprintln!(
                "tap: lost {} blocks (this tap fell behind; the team was not held up)",
                obs.lost() - told
            );
            told = obs.lost();
        }
        let Some(o) = next else {
            if obs.team_ended() {
                break "the team has ended";
            }
            continue;
        };
        match wire::decode(&o.block) {
            Ok(v) => {
                decoded += 1;
                let m = v.meta();
                let entries: Vec<String> = v.iter().map(|(i, x)| format!("{i}:{x:?}")).collect();
                // A closed pipe (`fedaif tap | head`) ends the tap.
                if writeln!(
                    out,
                    "{} sender={} round={} count={} entries=[{}] from={}",
                    m.kind.name(),
                    m.sender,
                    m.round,
                    entries.len(),
                    entries.join(" "),
                    from(o.origin)
                )
                .is_err()
                {
                    break "output closed";
                }
            }
            Err(e) => {
                bad += 1;
                eprintln!(
                    "tap: undecodable block ({} bytes) from {}: {e}",
                    o.block.len(),
                    from(o.origin)
                );
            }
        }
    };
    let _ = out.flush();
    eprintln!(
        "tap: {why}; decoded {decoded} blocks, {bad} undecodable, lost {} (fell behind)",
        obs.lost()
    );
    Ok(if decoded > 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}
