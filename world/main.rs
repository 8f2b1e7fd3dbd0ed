//! `fedaif-world`: the world server of a team, as its own executable (the same code as
//! `fedaif world`).

use clap::Parser;

/// The world server of a fedaif team.
#[derive(Parser)]
#[command(version, about)]
struct Cli {
    #[command(flatten)]
    args: fedaif::runtime::launcher::WorldArgs,
}

fn main() -> std::process::ExitCode {
    fedaif::logging::init();
    match fedaif::runtime::launcher::world_main(&Cli::parse().args) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("fedaif-world: error: {e:#}");
            std::process::ExitCode::from(2)
        }
    }
}
