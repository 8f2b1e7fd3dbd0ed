//! The `fedaif` command line: paired experiments and demonstrations.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, bail};
use clap::{Parser, Subcommand};

use fedaif::experiment::report::{comparisons, paired, summarize, table, write_outputs};
use fedaif::experiment::{Arm, Channel, STANDARD_ARMS, run_paired};
use fedaif::testbed::foraging::{ForagingBinary, ForagingDirichlet, Variant};
use fedaif::testbed::rocksample::RockSample;
use fedaif::testbed::{Testbed as _, TestbedArgs};

/// fedaif: federated active inference with anticipated evidence.
#[derive(Parser, Debug)]
#[command(version, about, long_about = None, args_override_self = true)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run a paired experiment of the paper and print its table.
    Experiment {
        #[command(subcommand)]
        testbed: Testbed,
    },
    /// A short demonstration of exact fusion and coordinated planning.
    Demo,
    /// Start a team: the world and N robot processes over iceoryx2 shared memory; run,
    /// stop them all, and print the report with a summary. Teams of 1 to 64 robots
    /// (tested on 2 cores; the services are sized for the team plus 4 observers, and a
    /// team of 64 uses about 40 MB of shared memory). Ctrl-C prints the report of the
    /// episodes completed and exits with status 130.
    Team(fedaif::runtime::launcher::LaunchArgs),
    /// Run the world server of a team (started by `fedaif team`, or by hand: see
    /// scripts/start-team.sh).
    World(fedaif::runtime::launcher::WorldArgs),
    /// Run one robot of a team (started by `fedaif team`, or by hand).
    Robot(fedaif::runtime::launcher::RobotArgs),
    /// Soak test: run a tolerant team under injected faults (lost, late, duplicated,
    /// reordered blocks) and robot crashes for a set time, then check that every robot's
    /// belief is the centralized posterior after repair; the last line is `soak PASS` or
    /// `soak FAIL` with the checks that failed.
    Soak(fedaif::runtime::launcher::SoakArgs),
    /// Print the blocks of a running team as they pass (one line each), read from the
    /// world's observer stream: a tap never holds the team up; one that falls behind
    /// loses the oldest blocks and says how many. Up to 4 taps at once.
    Tap(fedaif::runtime::launcher::TapArgs),
    /// Write DIR/report.html, one self-contained page (figures embedded, no network
    /// needed to view it), and the figures as PNG and SVG in DIR/figures, from a report
    /// directory that `fedaif team --out DIR`, `fedaif soak --out DIR` or
    /// `scripts/bench.sh --out DIR` wrote.
    Report {
        /// The report directory.
        dir: PathBuf,
    },
    /// Make the TLS files of a team over Zenoh (needs a fedaif built with `--features
    /// zenoh`): a certificate authority for the team, and one Zenoh configuration per
    /// party (DIR/world.json5, DIR/robot<i>.json5), each holding that party's own key and
    /// certificate: mutual authentication, and access control that lets each robot's
    /// certificate put on its own streams only. Start the world with `--zenoh-config
    /// DIR/world.json5` and robot i with `--zenoh-config DIR/robot<i>.json5`. The files
    /// hold private keys (mode 0600); existing files are never overwritten.
    ZenohTls(ZenohTlsArgs),
}

#[derive(clap::Args, Debug)]
struct ZenohTlsArgs {
    /// Where to write the files (created if missing; must not hold them already).
    #[arg(long)]
    dir: PathBuf,
    /// The robots of the team (1 to 64).
    #[arg(long, value_parser = clap::value_parser!(u16).range(1..=64))]
    robots: u16,
    /// The world's address, HOST:PORT: the world listens on tls/HOST:PORT, the robots
    /// connect there, and the world's certificate names HOST (an IP address or a DNS name
    /// the robots use).
    #[arg(long, default_value = "127.0.0.1:7447")]
    world: String,
    /// How long the certificates are valid, in days.
    #[arg(long, default_value_t = 365, value_parser = clap::value_parser!(u32).range(1..=3650))]
    days: u32,
}

#[derive(Subcommand, Debug)]
enum Testbed {
    /// Cooperative RockSample (paper, Sec. 8.1, Table 1).
    Rocksample(RockSampleArgs),
    /// Foraging, binary or Dirichlet variant (paper, Sec. 8.2, Fig. 3): the arms NF-NP,
    /// CF-NP, CF-CP (= CF-CP-exact) and joint enumeration (CF-JP) paired over seeds.
    Foraging(ForagingArgs),
    /// The foraging sweep of the paper's Fig. 3: both variants at n = 2, 3, 4, 6 (300
    /// paired trials, 150 for n >= 4), the arms NF-NP, CF-NP, CF-CP and joint enumeration
    /// (where a round has at most 10^4 assignments); writes sweep.csv and the figure
    /// foraging.png / foraging.svg.
    ForagingSweep(SweepArgs),
    /// Field monitoring with Gaussian beliefs (paper, Sec. 8.3): NF-NP, CF-NP, NF-CP,
    /// CF-CP, CI-CP, Voronoi and Lawnmower paired over seeds, on synthetic fields or the
    /// Intel Berkeley lab temperatures.
    Monitoring(MonitoringArgs),
}

#[derive(clap::Args, Debug)]
struct SweepArgs {
    /// Team sizes, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "2,3,4,6", value_parser = fedaif::runtime::launcher::parse_unsigned::<usize>, allow_hyphen_values = true)]
    robots: Vec<usize>,
    /// Paired trials per team size (default: the paper's 300, 150 for n >= 4).
    #[arg(long, value_parser = fedaif::runtime::launcher::parse_unsigned::<u64>, allow_hyphen_values = true)]
    trials: Option<u64>,
    /// Master seed.
    #[arg(long, default_value_t = 1, value_parser = fedaif::runtime::launcher::parse_unsigned::<u64>, allow_hyphen_values = true)]
    seed: u64,
    /// Output directory (created if missing).
    #[arg(long, default_value = "out/foraging")]
    out: PathBuf,
    /// No progress bars.
    #[arg(long)]
    quiet: bool,
}

#[derive(clap::Args, Debug)]
struct MonitoringArgs {
    /// The field: synthetic (a seeded draw from the model class per trial) or intel.
    #[arg(long, value_enum, default_value_t = fedaif::testbed::monitoring::FieldKind::Synthetic)]
    field: fedaif::testbed::monitoring::FieldKind,
    /// Number of robots.
    #[arg(long, default_value_t = 3, value_parser = fedaif::runtime::launcher::parse_unsigned::<usize>, allow_hyphen_values = true)]
    robots: usize,
    /// Number of paired trials (seeds).
    #[arg(long, alias = "seeds", default_value_t = 100, value_parser = fedaif::runtime::launcher::parse_unsigned::<u64>, allow_hyphen_values = true)]
    trials: u64,
    /// Arms, comma-separated (default: the seven of the paper). Names: Voronoi,
    /// Lawnmower, and FUSION-PLAN with FUSION in NF, CF, CI and PLAN in NP, CP.
    #[arg(long, value_delimiter = ',')]
    arms: Option<Vec<String>>,
    /// Set feature values below this to 0 (sparse increments); 0 is dense.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    truncate: f64,
    /// Travel-cost weight c of a waypoint's score, gain − c · length (nats per unit).
    #[arg(long, default_value_t = 1.0, allow_hyphen_values = true)]
    travel_cost: f64,
    /// A robot may stay (score 0), so it stops exploring when no leg's gain exceeds its
    /// travel cost.
    #[arg(long)]
    may_stop: bool,
    /// Start positions: spread (distinct seeded waypoints) or corner (every robot at
    /// waypoint 0).
    #[arg(long, value_enum, default_value_t = Start::Spread)]
    start: Start,
    /// Master seed; every trial's streams derive from it.
    #[arg(long, default_value_t = 1, value_parser = fedaif::runtime::launcher::parse_unsigned::<u64>, allow_hyphen_values = true)]
    seed: u64,
    /// Worker threads (default: all cores). The numbers do not depend on it.
    #[arg(long, value_parser = fedaif::runtime::launcher::parse_unsigned::<usize>, allow_hyphen_values = true)]
    threads: Option<usize>,
    /// Write trials.csv, curve.csv, summary.json and episode.json into this directory.
    #[arg(long)]
    out: Option<PathBuf>,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

fn foraging_sweep(args: SweepArgs) -> anyhow::Result<()> {
    use fedaif::experiment::foraging::{figure, paper_trials, sweep, write_csv};
    if args.trials == Some(0) {
        bail!("--trials must be at least 1");
    }
    if args.robots.is_empty() {
        bail!("--robots: give at least one team size");
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating the output directory {}", args.out.display()))?;
    let started = std::time::Instant::now();
    let rows = sweep(
        &args.robots,
        |n| args.trials.unwrap_or_else(|| paper_trials(n)),
        args.seed,
        !args.quiet,
    )?;
    println!("foraging sweep, seed {}", args.seed);
    println!(
        "{:<9} {:>2} {:<12} {:>6} {:>16} {:>11} {:>9} {:>9}",
        "variant", "n", "arm", "trials", "reward", "plan µs", "co-target", "optimum"
    );
    for r in &rows {
        println!(
            "{:<9} {:>2} {:<12} {:>6} {:>8.2} ± {:<5.2} {:>11.1} {:>9.3} {:>9}",
            format!("{:?}", r.variant).to_lowercase(),
            r.robots,
            r.arm,
            r.trials,
            r.reward.mean,
            r.reward.half_width,
            r.plan_us.mean,
            r.co_target_rate,
            r.optimum_fraction
                .map(|f| format!("{f:.3}"))
                .unwrap_or_else(|| "-".into())
        );
    }
    let csv = write_csv(&args.out, &rows).with_context(|| format!("writing {}/sweep.csv", args.out.display()))?;
    let (png, svg) = figure(&args.out, &rows, args.seed)?;
    println!(
        "\n{:.1} s; wrote {}, {} and {}",
        started.elapsed().as_secs_f64(),
        csv.display(),
        png.display(),
        svg.display()
    );
    Ok(())
}

/// Where the monitoring robots start.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Start {
    /// Distinct waypoints drawn per trial.
    Spread,
    /// Every robot at waypoint 0.
    Corner,
}

/// The paired monitoring experiment.
fn monitoring(args: MonitoringArgs) -> anyhow::Result<()> {
    use fedaif::experiment::monitoring as mon;
    if args.trials == 0 {
        bail!("--trials must be at least 1");
    }
    prepare_out(args.out.as_deref())?;
    let mut cfg = fedaif::testbed::monitoring::Monitoring::configure(&TestbedArgs {
        map: String::new(),
        robots: args.robots,
        prior_logodds: 0.0,
        field: Some(args.field),
        truncate: Some(args.truncate),
    })?;
    cfg.common_start = args.start == Start::Corner;
    cfg.travel_cost = args.travel_cost;
    cfg.may_stop = args.may_stop;
    fedaif::testbed::monitoring::Monitoring::validate(&cfg)?;
    let names: Vec<String> = args
        .arms
        .unwrap_or_else(|| mon::MONITORING_ARMS.iter().map(|s| s.to_string()).collect());
    let arms: Vec<mon::MonArm> = names
        .iter()
        .map(|n| mon::MonArm::parse(n.trim()))
        .collect::<Result<_, _>>()
        .map_err(anyhow::Error::msg)?;
    if let Some(t) = args.threads {
        rayon::ThreadPoolBuilder::new()
            .num_threads(t.max(1))
            .build_global()
            .context("setting up the thread pool")?;
    }
    let scorer = mon::Scorer::new(&cfg);
    let started = std::time::Instant::now();
    let (results, maps) = mon::run_paired(&scorer, args.seed, args.trials, &arms, 0, !args.quiet);
    let elapsed = started.elapsed();
    let summaries: Vec<mon::MonSummary> = results.iter().map(|(a, t)| mon::summarize(a, t)).collect();
    let pairs = mon::paired_against(&results, "CF-CP");
    println!(
        "{}, n = {}, start {:?}, travel cost {}, may stop {}, {} paired trials, seed {}",
        fedaif::testbed::monitoring::Monitoring::describe(&cfg),
        cfg.robots,
        args.start,
        cfg.travel_cost,
        cfg.may_stop,
        args.trials,
        args.seed
    );
    print!("{}", mon::table(&summaries, cfg.truncate > 0.0));
    println!(
        "\nfus.err: largest |eta_robot - eta_central| / max |eta_central| (robots' model); KL: mean KL(robot || central);"
    );
    println!("antic./real.: entries per message, kB of payload (2-byte index + value) in f32 / f64");
    if !pairs.is_empty() {
        println!("\npaired differences (arm − CF-CP):");
        print!("{}", mon::comparisons(&pairs));
    }
    println!(
        "\n{:.1} s wall clock on {} threads",
        elapsed.as_secs_f64(),
        rayon::current_num_threads()
    );
    if let Some(dir) = args.out {
        let config = serde_json::json!({
            "testbed": "monitoring", "config": cfg, "trials": args.trials,
            "seed": args.seed, "arms": names,
        });
        fedaif::runtime::launcher::save("the results", &dir, "dir", &|d| {
            mon::write_outputs(d, &config, &results, &summaries, &pairs, &maps, cfg.budget)
        })?;
        let title = format!(
            "Monitoring, {} field: {} robots, {} paired trials, seed {}",
            format!("{:?}", args.field).to_lowercase(),
            args.robots,
            args.trials,
            args.seed
        );
        let (png, _) = mon::figure(&dir, &title, &results, &summaries, cfg.budget)?;
        eprintln!("drew {} and .svg", png.display());
        let (png, _) = mon::episode_figure(&dir, &title, &maps)?;
        eprintln!("drew {} and .svg", png.display());
        eprintln!(
            "wrote {}/trials.csv, curve.csv, summary.json and episode.json",
            dir.display()
        );
    }
    Ok(())
}

#[derive(clap::Args, Debug)]
struct ForagingArgs {
    /// The variant: binary (apples, noisy readings) or dirichlet (yields).
    #[arg(long, value_enum, default_value_t = Variant::Binary)]
    variant: Variant,
    /// Number of robots n (n sites on a max(3, n + 1) grid).
    #[arg(long, default_value_t = 2, value_parser = fedaif::runtime::launcher::parse_unsigned::<usize>, allow_hyphen_values = true)]
    robots: usize,
    /// Number of paired trials (the paper: 300, 150 for n >= 4).
    #[arg(long, default_value_t = 300, value_parser = fedaif::runtime::launcher::parse_unsigned::<u64>, allow_hyphen_values = true)]
    trials: u64,
    /// Arms to run, comma-separated (default NF-NP, CF-NP, CF-CP-exact, and CF-JP where
    /// joint enumeration takes at most 10^4 assignments per round, n <= 5). Names:
    /// FUSION-PLAN with FUSION in NF, CF, CI and PLAN in NP, CP-mean, CP-exact (CP is
    /// CP-exact), JP (centralized joint enumeration).
    #[arg(long, value_delimiter = ',')]
    arms: Option<Vec<String>>,
    /// Switch one channel off in the coordinated arms.
    #[arg(long, value_enum)]
    ablate: Option<Channel>,
    /// Master seed; every trial's streams derive from it.
    #[arg(long, default_value_t = 1, value_parser = fedaif::runtime::launcher::parse_unsigned::<u64>, allow_hyphen_values = true)]
    seed: u64,
    /// Worker threads (default: all cores). The numbers do not depend on it.
    #[arg(long, value_parser = fedaif::runtime::launcher::parse_unsigned::<usize>, allow_hyphen_values = true)]
    threads: Option<usize>,
    /// Write trials.csv and summary.json into this directory.
    #[arg(long)]
    out: Option<PathBuf>,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

/// The paired foraging experiment with testbed `T` (one of the two variants).
fn foraging<T: fedaif::testbed::Testbed<Config = fedaif::testbed::foraging::ForagingConfig>>(
    args: ForagingArgs,
) -> anyhow::Result<()> {
    if args.trials == 0 {
        bail!("--trials must be at least 1");
    }
    prepare_out(args.out.as_deref())?;
    let cfg = T::configure(&TestbedArgs {
        map: String::new(),
        robots: args.robots,
        prior_logodds: 0.0,
        field: None,
        truncate: None,
    })?;
    // Joint enumeration evaluates (sites + 1)^n assignments per round: a default arm up
    // to 10^4 of them (n <= 5), refused past MAX_JOINT_ASSIGNMENTS.
    let assignments = fedaif::experiment::foraging::joint_assignments(&cfg);
    let names: Vec<String> = args.arms.unwrap_or_else(|| {
        fedaif::experiment::foraging::default_arms(&cfg)
            .into_iter()
            .map(String::from)
            .collect()
    });
    let arms: Vec<Arm> = names
        .iter()
        .map(|n| Arm::parse(n.trim(), args.ablate))
        .collect::<Result<_, _>>()?;
    if let Some(a) = arms.iter().find(|a| a.oracle || a.fusion.is_none()) {
        bail!("arm {}: foraging has no Oracle or Local model", a.name);
    }
    if let Some(a) = arms
        .iter()
        .find(|a| a.joint && assignments > fedaif::round::inproc::MAX_JOINT_ASSIGNMENTS)
    {
        bail!(
            "arm {}: {assignments} assignments per round is past the joint planner's bound",
            a.name
        );
    }
    let ran = run_arms::<T>(
        &cfg,
        &arms,
        (args.trials, args.seed, args.threads, args.quiet),
        &[
            ("NF-NP", "CF-NP"),
            ("CF-NP", "CF-CP-exact"),
            ("NF-NP", "CF-CP-exact"),
            ("CF-CP-exact", "CF-JP"),
        ],
        "co-target",
    )?;
    let Ran {
        results,
        summaries,
        pairs,
        elapsed,
    } = ran;
    println!(
        "{}, n = {}, horizon {}, {} paired trials, seed {}{}",
        T::describe(&cfg),
        args.robots,
        cfg.horizon,
        args.trials,
        args.seed,
        args.ablate.map(|c| format!(", {c:?} channel off")).unwrap_or_default()
    );
    print!("{}", table(&summaries));
    println!("\nco-sense here counts co-targeted (round, site) pairs; per round (T = 1, a round is a step):");
    for (a, t) in &results {
        println!("  {a:<13} {:.3}", fedaif::experiment::foraging::co_target_rate(t));
    }
    let measured: Vec<_> = summaries.iter().filter(|s| s.optimum_fraction.is_some()).collect();
    if !measured.is_empty() {
        println!("\nround-optimal team objective attained by sequential commitment (joint enumeration of each round):");
        for s in measured {
            println!(
                "  {:<13} {:.3} over {} rounds",
                s.arm,
                s.optimum_fraction.unwrap_or(f64::NAN),
                s.optimum_rounds
            );
        }
    }
    if !pairs.is_empty() {
        println!("\npaired differences (treatment − baseline):");
        print!("{}", comparisons(&pairs));
    }
    println!(
        "\n{:.1} s wall clock on {} threads",
        elapsed.as_secs_f64(),
        rayon::current_num_threads()
    );
    if let Some(dir) = args.out {
        let config = serde_json::json!({
            "testbed": T::NAME, "config": cfg, "trials": args.trials,
            "seed": args.seed, "ablate": args.ablate.map(|c| format!("{c:?}")), "arms": arms,
        });
        fedaif::runtime::launcher::save("the results", &dir, "dir", &|d| {
            write_outputs(d, &config, &results, &summaries, &pairs)
        })?;
        eprintln!("wrote {}/trials.csv and summary.json", dir.display());
    }
    Ok(())
}

#[derive(clap::Args, Debug)]
struct RockSampleArgs {
    /// Map as GRIDxROCKS: 7x8 or 11x11 (any size ≥ 2 with rocks ≤ cells works).
    #[arg(long, default_value = "7x8")]
    map: String,
    /// Number of rovers.
    #[arg(long, default_value_t = 3, value_parser = fedaif::runtime::launcher::parse_unsigned::<usize>, allow_hyphen_values = true)]
    robots: usize,
    /// Number of paired trials.
    #[arg(long, default_value_t = 1000, value_parser = fedaif::runtime::launcher::parse_unsigned::<u64>, allow_hyphen_values = true)]
    trials: u64,
    /// Arms to run, comma-separated (default: the eight of Table 1). Names: Local,
    /// Oracle, and FUSION-PLAN with FUSION in NF, CF, CI and PLAN in NP, CP-mean, CP-exact.
    #[arg(long, value_delimiter = ',')]
    arms: Option<Vec<String>>,
    /// Common prior log-odds that a rock is good (0 is p = 0.5; the paper's
    /// misspecified prior is -1.5).
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    prior_logodds: f64,
    /// Switch one channel off in the coordinated arms.
    #[arg(long, value_enum)]
    ablate: Option<Channel>,
    /// Master seed; every trial's streams derive from it.
    #[arg(long, default_value_t = 1, value_parser = fedaif::runtime::launcher::parse_unsigned::<u64>, allow_hyphen_values = true)]
    seed: u64,
    /// Worker threads (default: all cores). The numbers do not depend on it.
    #[arg(long, value_parser = fedaif::runtime::launcher::parse_unsigned::<usize>, allow_hyphen_values = true)]
    threads: Option<usize>,
    /// Write trials.csv and summary.json into this directory.
    #[arg(long)]
    out: Option<PathBuf>,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

fn rocksample(args: RockSampleArgs) -> anyhow::Result<()> {
    if args.trials == 0 {
        bail!("--trials must be at least 1");
    }
    prepare_out(args.out.as_deref())?;
    let cfg = RockSample::configure(&TestbedArgs {
        map: args.map.clone(),
        robots: args.robots,
        prior_logodds: args.prior_logodds,
        field: None,
        truncate: None,
    })?;
    let (size, rocks) = (cfg.size, cfg.rocks);
    let names: Vec<String> = args
        .arms
        .unwrap_or_else(|| STANDARD_ARMS.iter().map(|s| s.to_string()).collect());
    let arms: Vec<Arm> = names
        .iter()
        .map(|n| Arm::parse(n.trim(), args.ablate))
        .collect::<Result<_, _>>()?;
    let ran = run_arms::<RockSample>(
        &cfg,
        &arms,
        (args.trials, args.seed, args.threads, args.quiet),
        &[
            ("NF-NP", "CF-NP"),
            ("CF-NP", "CF-CP-exact"),
            ("CF-NP", "CF-CP-mean"),
            ("CF-CP-mean", "CF-CP-exact"),
            ("NF-NP", "NF-CP-exact"),
            ("NF-CP-exact", "CF-CP-exact"),
        ],
        "co-sense",
    )?;
    let Ran {
        results,
        summaries,
        pairs,
        elapsed,
    } = ran;
    println!(
        "RS({size},{rocks}), n = {}, {} paired trials, seed {}, prior log-odds {}{}",
        args.robots,
        args.trials,
        args.seed,
        args.prior_logodds,
        args.ablate.map(|c| format!(", {c:?} channel off")).unwrap_or_default()
    );
    print!("{}", table(&summaries));
    if !pairs.is_empty() {
        println!("\npaired differences (treatment − baseline):");
        print!("{}", comparisons(&pairs));
    }
    println!(
        "\n{:.1} s wall clock on {} threads",
        elapsed.as_secs_f64(),
        rayon::current_num_threads()
    );
    if let Some(dir) = args.out {
        let config = serde_json::json!({
            "testbed": "rocksample", "map": args.map, "config": cfg, "trials": args.trials,
            "seed": args.seed, "ablate": args.ablate.map(|c| format!("{c:?}")), "arms": arms,
        });
        fedaif::runtime::launcher::save("the results", &dir, "dir", &|d| {
            write_outputs(d, &config, &results, &summaries, &pairs)
        })?;
        eprintln!("wrote {}/trials.csv and summary.json", dir.display());
    }
    Ok(())
}

/// The outcome of an experiment's paired trials.
struct Ran {
    results: Vec<(String, Vec<fedaif::experiment::TrialMetrics>)>,
    summaries: Vec<fedaif::experiment::report::ArmSummary>,
    pairs: Vec<fedaif::experiment::report::Paired>,
    elapsed: std::time::Duration,
}

/// Run `trials` paired trials of `arms` on testbed `T` under `seed` (on `threads` worker
/// threads when given; a progress bar unless `quiet`), summarize each arm, and compare
/// each pair of `compare` present by reward and by the co-observation count (`co`).
fn run_arms<T: fedaif::testbed::Testbed>(
    cfg: &T::Config,
    arms: &[Arm],
    (trials, seed, threads, quiet): (u64, u64, Option<usize>, bool),
    compare: &[(&str, &str)],
    co: &str,
) -> anyhow::Result<Ran> {
    if let Some(t) = threads {
        rayon::ThreadPoolBuilder::new()
            .num_threads(t.max(1))
            .build_global()
            .context("setting up the thread pool")?;
    }
    let started = std::time::Instant::now();
    let results = run_paired(trials, arms, !quiet, |trial, arm| {
        fedaif::round::run_trial::<T>(cfg, seed, trial, arm)
    });
    let elapsed = started.elapsed();
    let summaries = results.iter().map(|(a, t)| summarize(a, t)).collect();
    let get = |name: &str| {
        results
            .iter()
            .find(|(a, _)| a == name)
            .map(|(a, t)| (a.as_str(), t.as_slice()))
    };
    let mut pairs = Vec::new();
    for &(a, b) in compare {
        if let (Some(x), Some(y)) = (get(a), get(b)) {
            pairs.push(paired("reward", x, y, |t| t.reward));
            pairs.push(paired(co, x, y, |t| t.co_sense));
        }
    }
    Ok(Ran {
        results,
        summaries,
        pairs,
        elapsed,
    })
}

/// Create the output directory `dir` (when given) and check that a file can be written
/// in it, before any trial runs: a bad `--out` is refused at once, not after the run.
fn prepare_out(dir: Option<&std::path::Path>) -> anyhow::Result<()> {
    let Some(dir) = dir else { return Ok(()) };
    std::fs::create_dir_all(dir).with_context(|| format!("--out {}: cannot create the directory", dir.display()))?;
    let probe = dir.join(format!(".fedaif-write-test-{}", std::process::id()));
    std::fs::write(&probe, b"").with_context(|| format!("--out {}: cannot write there", dir.display()))?;
    let _ = std::fs::remove_file(&probe);
    Ok(())
}

fn run() -> anyhow::Result<ExitCode> {
    let cli = Cli::parse();
    match cli.command {
        Command::Experiment {
            testbed: Testbed::Rocksample(args),
        } => rocksample(args)?,
        Command::Experiment {
            testbed: Testbed::Foraging(args),
        } => match args.variant {
            Variant::Binary => foraging::<ForagingBinary>(args)?,
            Variant::Dirichlet => foraging::<ForagingDirichlet>(args)?,
        },
        Command::Experiment {
            testbed: Testbed::ForagingSweep(args),
        } => foraging_sweep(args)?,
        Command::Experiment {
            testbed: Testbed::Monitoring(args),
        } => monitoring(args)?,
        Command::Demo => fedaif::demo::run(&mut std::io::stdout())?,
        Command::Team(args) => return Ok(fedaif::runtime::launcher::team_main(&args)?),
        Command::World(args) => fedaif::runtime::launcher::world_main(&args)?,
        Command::Robot(args) => fedaif::runtime::launcher::robot_main(&args)?,
        Command::Soak(args) => return Ok(fedaif::runtime::launcher::soak_main(&args)?),
        Command::Tap(args) => return Ok(fedaif::runtime::launcher::tap_main(&args)?),
        Command::Report { dir } => {
            let page = fedaif::report::write(&dir)?;
            println!("wrote {}", page.display());
        }
        Command::ZenohTls(args) => zenoh_tls(&args)?,
    }
    Ok(ExitCode::SUCCESS)
}

fn main() -> ExitCode {
    fedaif::logging::init();
    match run() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("fedaif: error: {e:#}");
            ExitCode::from(2)
        }
    }
}

#[cfg(feature = "zenoh")]
fn zenoh_tls(a: &ZenohTlsArgs) -> anyhow::Result<()> {
    let files = fedaif::runtime::zenoh_tls::write_team(&a.dir, usize::from(a.robots), &a.world, a.days)?;
    for f in &files {
        println!("wrote {}", f.display());
    }
    println!(
        "the world: fedaif world --transport zenoh --zenoh-config {} ...; robot i: fedaif robot --id i --transport zenoh --zenoh-config {} ... (copy each file to its host only: it holds that party's private key)",
        files[0].display(),
        a.dir.join("robot<i>.json5").display()
    );
    Ok(())
}

#[cfg(not(feature = "zenoh"))]
fn zenoh_tls(_: &ZenohTlsArgs) -> anyhow::Result<()> {
    bail!("this fedaif was built without the Zenoh transport; rebuild it with `cargo build --release --features zenoh`")
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Results that cannot be written where asked go to the fallback directory, and the
    /// error names both; `prepare_out` refuses such a directory before any run.
    #[test]
    fn unwritable_results_go_to_the_fallback() {
        let file = std::env::temp_dir().join(format!("fedaif-main-test-{}", std::process::id()));
        std::fs::write(&file, b"a file, not a directory").unwrap();
        let dir = file.join("out");
        assert!(
            prepare_out(Some(&dir))
                .unwrap_err()
                .to_string()
                .contains("cannot create")
        );
        let write = |d: &std::path::Path| {
            std::fs::create_dir_all(d)?;
            std::fs::write(d.join("r.txt"), b"results")
        };
        let err = fedaif::runtime::launcher::save("the results", &dir, "dir", &write)
            .unwrap_err()
            .to_string();
        let fallback = std::env::temp_dir().join(format!("fedaif-{}-the-results.dir", std::process::id()));
        assert!(
            err.contains(&dir.display().to_string()) && err.contains(&fallback.display().to_string()),
            "{err}"
        );
        assert_eq!(std::fs::read(fallback.join("r.txt")).unwrap(), b"results");
        std::fs::remove_dir_all(&fallback).unwrap();
        std::fs::remove_file(&file).unwrap();
    }
}
