//! Which transport the processes of a team use (`--transport`), and opening it: iceoryx2
//! shared memory on one host, or Zenoh (cargo feature `zenoh`) on one host or several.

use std::path::PathBuf;
use std::time::Duration;

use super::super::faults::FaultStats;
use super::super::iox2::{Iox2, OnFull, Role, Sizing};
use super::super::protocol::ClockEstimate;
use super::super::transport::{Addressee, Fill, Origin, Topic, Transport, TransportError};
use super::super::world::Clocks;
use super::error::{LaunchError, Result};

/// The transports on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum TransportName {
    /// iceoryx2 shared memory: every process on one host.
    #[default]
    Iceoryx2,
    /// Zenoh sessions over the network (needs a fedaif built with `--features zenoh`).
    Zenoh,
}

/// The transport options of every team command; `fedaif team` and `fedaif soak` pass
/// them on to the world and the robots.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct TransportArgs {
    /// The transport between the world and the robots: iceoryx2 (shared memory, one
    /// host) or zenoh (the network; needs a fedaif built with `--features zenoh`). Every
    /// process of a team must use the same.
    #[arg(long, value_enum, default_value = "iceoryx2")]
    pub transport: TransportName,
    /// With --transport zenoh: Zenoh's configuration file (JSON5, as Zenoh reads it:
    /// mode, listen and connect endpoints, scouting) instead of fedaif's default (the
    /// world listens on a loopback TCP port, the robots connect to it).
    #[arg(long, value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
    /// With --transport zenoh: the endpoint the world listens on and the robots connect
    /// to, such as tcp/127.0.0.1:7447 (default without --zenoh-config: a loopback TCP port
    /// derived from the run identifier, 20000 to 31999).
    #[arg(long, value_name = "ENDPOINT")]
    pub zenoh_listen: Option<String>,
    /// Whose clock the world reads the commitment phase and hop on: off (every process
    /// reads the host's CLOCK_MONOTONIC, true on one host), on (each robot's readings are
    /// put on the world's clock by the offset its handshake estimated, NTP-style: for
    /// robots on other hosts), or auto (on over Zenoh unless the world listens on
    /// loopback).
    #[arg(long, value_enum, default_value = "auto")]
    pub clock_offsets: ClockOffsets,
}

/// `--clock-offsets`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum ClockOffsets {
    /// On over Zenoh unless the world listens on loopback, off otherwise.
    #[default]
    Auto,
    /// Each robot's readings on the world's clock by its estimated offset.
    On,
    /// Every reading as it is (one host).
    Off,
}

impl TransportArgs {
    /// Refuse what this build cannot do, and Zenoh options without Zenoh.
    pub fn check(&self) -> Result<()> {
        if self.transport == TransportName::Iceoryx2 {
            for (flag, given) in [
                ("--zenoh-config", self.zenoh_config.is_some()),
                ("--zenoh-listen", self.zenoh_listen.is_some()),
            ] {
                if given {
                    return Err(LaunchError::arg(flag, "given", "applies to --transport zenoh only"));
                }
            }
        }
        if self.transport == TransportName::Zenoh && !cfg!(feature = "zenoh") {
            return Err(LaunchError::arg(
                "--transport",
                "zenoh",
                "this fedaif was built without the Zenoh transport; rebuild it with `cargo build --release --features zenoh`",
            ));
        }
        Ok(())
    }

    /// Whether the world of run `run` listens on loopback over Zenoh (`None`: not Zenoh,
    /// or a configuration file says where).
    fn zenoh_loopback(&self, run: &str) -> Option<(bool, String)> {
        // No Zenoh team runs in a build without the feature.
        if self.transport != TransportName::Zenoh || !cfg!(feature = "zenoh") {
            return None;
        }
        let endpoint = self.world_endpoint(run)?;
        let host = endpoint.split_once('/').map(|(_, a)| {
            let host = a.rsplit_once(':').map_or(a, |(h, _)| h);
            host.trim_start_matches('[').trim_end_matches(']').to_string()
        });
        let loopback = host
            .as_deref()
            .is_some_and(|h| h == "localhost" || h == "::1" || h.starts_with("127."));
        Some((loopback, endpoint))
    }

    /// Whose clock the world reads the commitment phase and hop on (`--clock-offsets`).
    pub fn clocks(&self, run: &str) -> Clocks {
        match self.clock_offsets {
            ClockOffsets::On => Clocks::Estimated,
            ClockOffsets::Off => Clocks::Shared,
            ClockOffsets::Auto if self.transport != TransportName::Zenoh => Clocks::Shared,
            ClockOffsets::Auto => match self.zenoh_loopback(run) {
                Some((true, _)) => Clocks::Shared,
                _ => Clocks::Estimated,
            },
        }
    }

    /// What the world's latency figures mean, for its report (`None` over iceoryx2 with
    /// the clocks read as they are, where every process is on one host). The commitment
    /// phase and hop subtract readings taken in two processes; the act phase and the
    /// fusion phase are measured within one process. `offsets` are the robots' estimates.
    pub fn latency_note(&self, run: &str, offsets: &[Option<ClockEstimate>]) -> Option<String> {
        let within = "the act and fusion phases are measured within one process";
        match self.clocks(run) {
            Clocks::Estimated => {
                let worst = offsets.iter().flatten().map(|c| c.round_trip_ns / 2).max();
                let missing = offsets.iter().filter(|c| c.is_none()).count();
                Some(format!(
                    "the commitment phase and hop read each robot's clock shifted onto the world's by the offset \
                     its handshake estimated (NTP-style: Hello and Start timestamps; off by at most half the \
                     handshake's round trip, here at most {}{}), so they hold for robots on other hosts; {within}.",
                    worst.map_or_else(|| "unknown".to_string(), |w| format!("{:.1} µs", w as f64 / 1e3)),
                    if missing > 0 {
                        format!("; {missing} robot(s) without an estimate left out")
                    } else {
                        String::new()
                    }
                ))
            }
            Clocks::Shared => {
                let clocks = format!(
                    "the commitment phase and hop subtract CLOCK_MONOTONIC readings of two processes, as they are \
                     (--clock-offsets off), comparable only on one host; {within}"
                );
                match self.zenoh_loopback(run) {
                    None if self.transport == TransportName::Iceoryx2 => None,
                    Some((true, e)) => Some(format!(
                        "over Zenoh, {clocks}. This world listens on loopback ({e}): every process ran on this host, \
                         so all four hold."
                    )),
                    _ => Some(format!(
                        "over Zenoh, {clocks}. With robots on other hosts the commitment phase and hop mix clocks \
                         and mean nothing."
                    )),
                }
            }
        }
    }

    /// The endpoint the world of run `run` listens on over Zenoh, as far as the options
    /// say (a configuration file may say more).
    #[cfg(feature = "zenoh")]
    fn world_endpoint(&self, run: &str) -> Option<String> {
        super::super::zenoh::ZenohOptions {
            config: self.zenoh_config.clone(),
            endpoint: self.zenoh_listen.clone(),
            connect_timeout: Duration::ZERO,
            tolerant_phase: None,
        }
        .world_endpoint(run)
    }

    #[cfg(not(feature = "zenoh"))]
    fn world_endpoint(&self, _run: &str) -> Option<String> {
        None
    }

    /// The options that pass the transport on to a child process.
    pub fn to_args(&self) -> Vec<String> {
        let name =
            clap::ValueEnum::to_possible_value(&self.transport).map_or_else(String::new, |v| v.get_name().to_string());
        let mut a = vec!["--transport".to_string(), name];
        if let Some(f) = &self.zenoh_config {
            a.extend(["--zenoh-config".into(), f.display().to_string()]);
        }
        if let Some(e) = &self.zenoh_listen {
            a.extend(["--zenoh-listen".into(), e.clone()]);
        }
        if self.clock_offsets != ClockOffsets::Auto {
            if let Some(v) = clap::ValueEnum::to_possible_value(&self.clock_offsets) {
                a.extend(["--clock-offsets".into(), v.get_name().to_string()]);
            }
        }
        a
    }
}

/// An open endpoint of either transport.
#[derive(Debug)]
pub enum Endpoint {
    /// Over iceoryx2.
    Iox2(Box<Iox2>),
    /// Over Zenoh.
    #[cfg(feature = "zenoh")]
    Zenoh(Box<super::super::zenoh::Zenoh>),
}

/// A team's timeouts that a transport needs to know.
#[derive(Debug, Clone, Copy)]
pub(super) struct Waits {
    /// How long a Zenoh robot tries to reach the world.
    pub startup: Duration,
    /// A tolerant team's phase timeout (`None`: strict).
    pub tolerant_phase: Option<Duration>,
}

/// Open the endpoint of `role` for a team of `sizing.team` robots with the transport of
/// `args`, waiting as `spin` says (see [`Iox2::set_spin`]). `waits.startup` bounds how
/// long a Zenoh robot tries to reach the world; `waits.tolerant_phase` is a tolerant
/// team's phase timeout (see the Zenoh options' `tolerant_phase`).
pub(super) fn open(
    args: &TransportArgs,
    run: &str,
    role: Role,
    sizing: Sizing,
    on_full: OnFull,
    waits: Waits,
    spin: Option<Duration>,
) -> std::result::Result<Endpoint, TransportError> {
    let Waits {
        startup,
        tolerant_phase,
    } = waits;
    match args.transport {
        TransportName::Iceoryx2 => {
            let mut t = Iox2::open_sized(run, role, sizing, on_full)?;
            t.set_spin(spin);
            Ok(Endpoint::Iox2(Box::new(t)))
        }
        #[cfg(feature = "zenoh")]
        TransportName::Zenoh => {
            let options = super::super::zenoh::ZenohOptions {
                config: args.zenoh_config.clone(),
                endpoint: args.zenoh_listen.clone(),
                connect_timeout: startup,
                tolerant_phase,
            };
            // Zenoh's publishers always block (see the module's docs): `on_full` is iceoryx2's.
            let _ = on_full;
            let mut t = super::super::zenoh::Zenoh::open(run, role, sizing.team, &options)?;
            t.set_spin(spin);
            Ok(Endpoint::Zenoh(Box::new(t)))
        }
        #[cfg(not(feature = "zenoh"))]
        TransportName::Zenoh => {
            let _ = (startup, tolerant_phase);
            Err(TransportError::Zenoh {
                what: "opening the Zenoh transport".into(),
                reason: "this fedaif was built without it; rebuild with `cargo build --release --features zenoh`"
                    .into(),
            })
        }
    }
}

impl Endpoint {
    fn inner(&mut self) -> &mut dyn Transport {
        match self {
            Self::Iox2(t) => t.as_mut(),
            #[cfg(feature = "zenoh")]
            Self::Zenoh(t) => t.as_mut(),
        }
    }

    fn inner_ref(&self) -> &dyn Transport {
        match self {
            Self::Iox2(t) => t.as_ref(),
            #[cfg(feature = "zenoh")]
            Self::Zenoh(t) => t.as_ref(),
        }
    }
}

impl Transport for Endpoint {
    fn publish(&mut self, topic: Topic, len: usize, fill: &mut Fill<'_>) -> std::result::Result<(), TransportError> {
        self.inner().publish(topic, len, fill)
    }

    fn publish_to(
        &mut self,
        topic: Topic,
        to: &[Addressee],
        len: usize,
        fill: &mut Fill<'_>,
    ) -> std::result::Result<(), TransportError> {
        self.inner().publish_to(topic, to, len, fill)
    }

    fn poll_from(
        &mut self,
        timeout: Duration,
        on: &mut dyn FnMut(Topic, Origin, &[u8]),
    ) -> std::result::Result<usize, TransportError> {
        self.inner().poll_from(timeout, on)
    }

    fn block_publisher(&self) -> Option<u128> {
        self.inner_ref().block_publisher()
    }

    fn reconnect(&mut self) -> std::result::Result<(), TransportError> {
        self.inner().reconnect()
    }

    fn fault_stats(&self) -> FaultStats {
        FaultStats::default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn zenoh_args() -> TransportArgs {
        TransportArgs {
            transport: TransportName::Zenoh,
            ..TransportArgs::default()
        }
    }

    /// Without the feature, `--transport zenoh` says how to get it.
    #[cfg(not(feature = "zenoh"))]
    #[test]
    fn zenoh_without_the_feature_says_to_rebuild_with_it() {
        let e = zenoh_args().check().expect_err("refused").to_string();
        assert!(e.contains("--transport zenoh") && e.contains("--features zenoh"), "{e}");
    }

    #[cfg(feature = "zenoh")]
    #[test]
    fn zenoh_with_the_feature_is_accepted() {
        zenoh_args().check().expect("accepted");
    }

    #[test]
    fn zenoh_options_need_the_zenoh_transport() {
        let a = TransportArgs {
            zenoh_listen: Some("tcp/127.0.0.1:7447".into()),
            ..TransportArgs::default()
        };
        let e = a.check().expect_err("refused").to_string();
        assert!(e.contains("--zenoh-listen") && e.contains("--transport zenoh"), "{e}");
    }

    /// The children get the transport and Zenoh's settings as given.
    #[test]
    fn the_transport_passes_on_to_the_children() {
        assert_eq!(TransportArgs::default().to_args(), ["--transport", "iceoryx2"]);
        let a = TransportArgs {
            zenoh_config: Some("z.json5".into()),
            zenoh_listen: Some("tcp/127.0.0.1:7447".into()),
            ..zenoh_args()
        };
        assert_eq!(
            a.to_args(),
            [
                "--transport",
                "zenoh",
                "--zenoh-config",
                "z.json5",
                "--zenoh-listen",
                "tcp/127.0.0.1:7447"
            ]
        );
        let on = TransportArgs {
            clock_offsets: ClockOffsets::On,
            ..TransportArgs::default()
        };
        assert_eq!(on.to_args(), ["--transport", "iceoryx2", "--clock-offsets", "on"]);
    }
}
