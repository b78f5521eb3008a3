//! `retroloc loadgen`: load-test a server with many simulated wearables
//! (an in-process server on a loopback port unless `--server` is given).

use std::io::Write;

use anyhow::{Context, Result, bail};
use retroloc_tools::loadgen::{self, LoadConfig, Mode, PairEncoding, Target};

/// What the wearables send.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ModeArg {
    /// Decoded detections as JSON (the wearable ran the detector).
    Detections,
    /// Raw VGA frame pairs (the server runs the detector).
    Pairs,
}

/// `--pair-encoding`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum PairEncodingArg {
    /// Both frames raw.
    Raw,
    /// Both frames as PNG files.
    Png,
    /// The wearable's candidates and the pixels around them.
    Thin,
    /// The same pixels compact, one code a pixel of their difference.
    Compact,
}

/// Arguments of `retroloc loadgen`.
#[derive(Debug, clap::Args)]
#[command(after_help = "\
Each wearable opens a session (/v1/session), says hello and sends observations at --rate Hz \
on its own schedule, spread evenly over one period; every answer is matched to its send by \
seq. Detections mode walks the paper scene's trajectory (marker corners projected at each \
frame's pose, 0.1 px noise), each wearable at its own phase; pairs mode renders the first 16 \
frame pairs of the paper walk at start, encodes each once (--pair-encoding), and sends them \
ping pong alike. Latency is the round trip, send to answer. Drops are the \
observations the server replaced by newer ones (the fixes' observations_dropped) and the sends \
the generator could not make on time (late sends).

Without --server a server starts in this process on a loopback port, with the paper map in \
an in-memory store; it shares the machine's cores with the generator. With --server, the \
building (default paper-lab) must hold the paper scene's map (retroloc sim writes it). Several \
--server URLs (repeated or comma-separated) are replicas of one service: the wearables are dealt \
to them round-robin; --token, --read-token and --building then take one value for all or one \
per server, in order.

--subscribe opens one live-feed subscriber (/v1/buildings/{building}/feed, with a read token: \
--read-token, else --token, which must then be the admin's) on each server, and reports for \
each pair (fixes made on server X, seen on server Y's feed) how many of the fixes answered in \
the window the feed showed, how many it never showed (missing), and p50/p99/max of the time \
from the wearable reading its fix to the feed showing it (negative: the feed was first). X = Y \
is a server's own feed, for comparison.

Examples:
  retroloc loadgen --wearables 1000 --rate 15 --seconds 20
  retroloc loadgen --mode pairs --wearables 4 --rate 15 --seconds 10 --json
  retroloc loadgen --server ws://127.0.0.1:8700 --token rlt_... --building paper-lab
  retroloc loadgen --server ws://10.0.0.1:8700,ws://10.0.0.2:8700 --token rlt_... \
      --read-token rlt_... --subscribe --wearables 1000
  retroloc loadgen --subscribe --wearables 1000 --seconds 10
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
    /// Pairs mode: how the pair is encoded (raw frames, PNG files, or thin:
    /// the wearable's candidates and the pixels around them).
    #[arg(long, value_enum, default_value_t = PairEncodingArg::Raw)]
    pair_encoding: PairEncodingArg,
    /// URL of a running server (`ws://host:port`); several (repeated or
    /// comma-separated) are replicas, loaded round-robin. Default: one in
    /// this process.
    #[arg(long, value_delimiter = ',', requires = "token")]
    server: Vec<String>,
    /// A `submit` token of the building (with --server): one for every
    /// server, or one per server.
    #[arg(long, value_delimiter = ',', requires = "server")]
    token: Vec<String>,
    /// A `read` token of the building for the feed subscribers (with
    /// --server and --subscribe): one, or one per server. Default: --token.
    #[arg(long, value_delimiter = ',', requires = "server")]
    read_token: Vec<String>,
    /// The building (with --server): one, or one per server.
    #[arg(long, value_delimiter = ',', default_value = loadgen::BUILDING, requires = "server")]
    building: Vec<String>,
    /// Open one live-feed subscriber on each server and report how long
    /// the fixes take to reach each feed.
    #[arg(long)]
    subscribe: bool,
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

/// Value `i` of an option that takes one value for every server or one per
/// server (`None`: none given).
fn per_server<'a>(
    values: &'a [String],
    i: usize,
    servers: usize,
    name: &str,
) -> Result<Option<&'a str>> {
    match values.len() {
        0 => Ok(None),
        1 => Ok(Some(&values[0])),
        n if n == servers => Ok(Some(&values[i])),
        n => bail!("{name}: {n} values for {servers} servers (give one, or one per server)"),
    }
}

/// The running servers to load (none: one in this process).
fn targets(args: &Args) -> Result<Vec<Target>> {
    let n = args.server.len();
    if n == 0 {
        if !args.token.is_empty() {
            bail!("--server and --token go together");
        }
        return Ok(Vec::new());
    }
    (0..n)
        .map(|i| {
            let Some(token) = per_server(&args.token, i, n, "--token")? else {
                bail!("--server and --token go together");
            };
            let building =
                per_server(&args.building, i, n, "--building")?.unwrap_or(loadgen::BUILDING);
            let mut t = Target::new(&args.server[i], token, building);
            t.read_token = per_server(&args.read_token, i, n, "--read-token")?.map(str::to_string);
            Ok(t)
        })
        .collect()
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
                 frame-pair mode (raw VGA): {:.2} ms per pair on one core ({:.0} pairs/s/core)\n\
                 frame-pair mode (thin VGA): {:.3} ms per pair on one core ({:.0} pairs/s/core)",
                c.detections_us,
                1e6 / c.detections_us,
                c.pair_ms,
                1e3 / c.pair_ms,
                c.thin_ms,
                1e3 / c.thin_ms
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
    config.pair_encoding = match args.pair_encoding {
        PairEncodingArg::Raw => PairEncoding::Raw,
        PairEncodingArg::Png => PairEncoding::Png,
        PairEncodingArg::Thin => PairEncoding::Thin,
        PairEncodingArg::Compact => PairEncoding::Compact,
    };
    config.targets = targets(args)?;
    config.subscribe = args.subscribe;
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

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::*;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        args: Args,
    }

    fn targets_of(line: &[&str]) -> Result<Vec<Target>> {
        let cli = Cli::try_parse_from([&["loadgen"], line].concat())?;
        targets(&cli.args)
    }

    #[test]
    fn servers_take_one_value_for_all_or_one_each() {
        assert!(targets_of(&[]).unwrap().is_empty());
        let t = targets_of(&["--server", "ws://a:1,ws://b:2", "--token", "rlt_s"]).unwrap();
        assert_eq!(t.len(), 2);
        assert_eq!(
            (t[1].url.as_str(), t[1].token.as_str()),
            ("ws://b:2", "rlt_s")
        );
        assert_eq!(t[0].building, loadgen::BUILDING);
        assert!(t[0].read_token.is_none());
        let line = [
            "--server",
            "ws://a:1",
            "--server",
            "ws://b:2",
            "--token",
            "rlt_a,rlt_b",
            "--read-token",
            "rlt_r",
            "--building",
            "x,y",
            "--subscribe",
        ];
        let t = targets_of(&line).unwrap();
        assert_eq!(
            t.iter()
                .map(|t| (t.token.as_str(), t.building.as_str()))
                .collect::<Vec<_>>(),
            [("rlt_a", "x"), ("rlt_b", "y")]
        );
        assert!(t.iter().all(|t| t.read_token.as_deref() == Some("rlt_r")));
        let e = targets_of(&["--server", "ws://a:1,ws://b:2,ws://c:3", "--token", "t1,t2"]);
        assert!(
            e.unwrap_err()
                .to_string()
                .starts_with("--token: 2 values for 3 servers")
        );
        assert!(targets_of(&["--token", "t"]).is_err());
    }
}
