//! `fedaif-robot`: one robot of a team, as its own executable (the same code as
//! `fedaif robot`).

use clap::Parser;

/// One robot of a fedaif team.
#[derive(Parser)]
#[command(version, about)]
struct Cli {
    #[command(flatten)]
    args: fedaif::runtime::launcher::RobotArgs,
}

fn main() -> std::process::ExitCode {
    fedaif::logging::init();
    match fedaif::runtime::launcher::robot_main(&Cli::parse().args) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("fedaif-robot: error: {e:#}");
            std::process::ExitCode::from(2)
        }
    }
}
