//! `retroloc loadgen`: load-test a server with many simulated wearables
//! (an in-process server on a loopback port unless `--server` is given).

use std::io::Write;

use anyhow::{Context, Result, bail};
use retroloc_tools::loadgen::{self, LoadConfig, Mode, Target};

/// What the wearables send.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ModeArg {
    /// Decoded detections as JSON (the wearable ran the detector).
    Detections,
    /// Raw VGA frame pairs (the server runs the detector).
    Pairs,
}

/// Arguments of `retroloc loadgen`.
#[derive(Debug, clap::Args)]
#[command(after_help = "\
Each wearable opens a session (/v1/session), says hello and sends observations at --rate Hz \
on its own schedule, spread evenly over one period; every answer is matched to its send by \
seq. Detections mode walks the paper scene's trajectory (marker corners projected at each \
frame's pose, 0.1 px noise), each wearable at its own phase; pairs mode sends the raw VGA pair \
of one rendered paper frame. Latency is the round trip, send to answer. Drops are the \
observations the server replaced by newer ones (the fixes' observations_dropped) and the sends \
the generator could not make on time (late sends).

Without --server a server starts in this process on a loopback port, with the paper map in \
an in-memory store; it shares the machine's cores with the generator. With --server, the \
building (default paper-lab) must hold the paper scene's map (retroloc sim writes it).

Examples:
  retroloc loadgen --wearables 1000 --rate 15 --seconds 20
  retroloc loadgen --mode pairs --wearables 4 --rate 15 --seconds 10 --json
  retroloc loadgen --server ws://127.0.0.1:8700 --token rlt_... --building paper-lab
  retroloc loadgen --solve-cost")]
pub struct Args {
    /// Concurrent wearables (WebSocket sessions).
    #[arg(long, default_value_t = 100)]
    wearables: usize,
    /// Observations per second per wearable.
    #[arg(long, default_value_t = 15.0)]
    rate: f64,
    /// Length of the measured window, seconds (after the warm-up).
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// Sending before the measured window, seconds.
    #[arg(long, default_value_t = 1.0)]
    warmup: f64,
    /// What the wearables send.
    #[arg(long, value_enum, default_value_t = ModeArg::Detections)]
    mode: ModeArg,
    /// URL of a running server (`ws://host:port`); default: one in this
    /// process.
    #[arg(long, requires = "token")]
    server: Option<String>,
    /// A `submit` token of the building (with --server).
    #[arg(long, requires = "server")]
    token: Option<String>,
    /// The building (with --server).
    #[arg(long, default_value = loadgen::BUILDING, requires = "server")]
    building: String,
    /// Pool size of the in-process server (0: one per core).
    #[arg(long, default_value_t = 0, conflicts_with = "server")]
    pool_size: usize,
    /// Print the summary as one JSON object.
    #[arg(long)]
    json: bool,
    /// Only time one answer on one core in both modes (no sockets).
    #[arg(long)]
    solve_cost: bool,
}

/// Runs the load generator.
pub fn run(args: &Args, out: &mut dyn Write) -> Result<()> {
    if args.solve_cost {
        let c = loadgen::solve_cost()?;
        if args.json {
            writeln!(out, "{}", serde_json::to_string(&c)?)?;
        } else {
            writeln!(
                out,
                "detections mode: {:.1} us per observation on one core ({:.0}/s/core)\n\
                 frame-pair mode (raw VGA): {:.2} ms per pair on one core ({:.0} pairs/s/core)",
                c.detections_us,
                1e6 / c.detections_us,
                c.pair_ms,
                1e3 / c.pair_ms
            )?;
        }
        return Ok(());
    }
    let mut config = LoadConfig::new(args.wearables, args.rate, args.seconds);
    config.warmup_s = args.warmup;
    config.pool_size = args.pool_size;
    config.mode = match args.mode {
        ModeArg::Detections => Mode::Detections,
        ModeArg::Pairs => Mode::Pairs,
    };
    config.target = match (&args.server, &args.token) {
        (Some(url), Some(token)) => Some(Target {
            url: url.clone(),
            token: token.clone(),
            building: args.building.clone(),
        }),
        (None, None) => None,
        _ => bail!("--server and --token go together"),
    };
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    let summary = runtime.block_on(loadgen::run(&config))?;
    if args.json {
        writeln!(out, "{}", serde_json::to_string(&summary)?)?;
    } else {
        write!(out, "{}", summary.to_text())?;
    }
    Ok(())
}
