//! `retroloc-wearable`: the wearable on its hardware. Captures frames from
//! a V4L2 camera, switches the IR LEDs over a serial port in step
//! (calibrating their timing first), pairs the frames and streams the
//! newest observation to the server's session, printing fixes as they come
//! back. Errors end as one line on stderr.

use std::io::Write;
use std::process::ExitCode;

use clap::Parser;
use retroloc_client::app::{self, WearableArgs};

/// The retroloc wearable: capture, LED sync, pairing, streaming to a
/// server.
#[derive(Debug, Parser)]
#[command(name = "retroloc-wearable", version, about, long_about = None)]
struct Cli {
    #[command(flatten)]
    args: WearableArgs,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    let result = app::run(&cli.args, &mut out);
    // Fixes are flushed as they are printed; a closed stdout at the end is
    // not worth an error.
    let _ = out.flush();
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
