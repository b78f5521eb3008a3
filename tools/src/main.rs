//! The `retroloc` command-line tool: parses the command line and hands each
//! subcommand to its module under `cmd/`; errors end as one line on stderr.

// The subcommands' doc comments are their --help text, where `<stem>` is a
// placeholder a user reads, not HTML.
#![allow(rustdoc::invalid_html_tags)]

mod cmd;

// The server answers every observation with a few dozen small allocations
// (parsed detections, the fix, JSON text) from many threads; glibc's
// allocator spent about a tenth of the I/O threads' time on them under
// load (docs/PERFORMANCE.md).
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

use std::io::Write;
use std::process::ExitCode;

use clap::Parser;

/// Indoor localization with retro-reflective markers: choose marker IDs,
/// draw markers to cut or print, and lay out a building's markers on paper.
#[derive(Debug, Parser)]
#[command(name = "retroloc", version, about, long_about = None)]
struct Cli {
    /// What to do.
    #[command(subcommand)]
    command: cmd::Command,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    let result = cli.command.run(&mut out).and_then(|()| Ok(out.flush()?));
    match result {
        Ok(()) => ExitCode::SUCCESS,
        // A reader that stops early (`retroloc ids ... | head`) is not a fault.
        Err(e) if is_broken_pipe(&e) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// Whether the error is standard output closed by its reader.
fn is_broken_pipe(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        c.downcast_ref::<std::io::Error>()
            .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
    })
}
