//! `retroloc-healthcheck`: the probe of the container image's HEALTHCHECK.
//!
//! The runtime image has no shell, curl or wget, and `retroloc-server` has
//! no probe mode, so this std-only program does one thing: `GET /livez`
//! (or the path given as its only argument, e.g. `/readyz`) on the address
//! the server listens on, and exits 0 on `200`, 1 otherwise, with the
//! reason on stderr (Docker keeps it in `docker inspect`'s health log).
//!
//! The address is the server's own `RETROLOC_LISTEN` (default
//! `127.0.0.1:8700`), an unspecified IP (`0.0.0.0`, `::`) probed on the
//! loopback of its family. Built in the image's builder stage with plain
//! `rustc` (no dependencies, so no Cargo manifest or lock file).

use std::io::{Read, Write};
use std::net::{IpAddr, Ipv4Addr, Ipv6Addr, SocketAddr, TcpStream};
use std::process::ExitCode;
use std::time::Duration;

/// Connect, write and read timeout each; Docker's own `--timeout` is longer.
const TIMEOUT: Duration = Duration::from_secs(2);

fn target() -> Result<SocketAddr, String> {
    let listen = std::env::var("RETROLOC_LISTEN").unwrap_or_else(|_| "127.0.0.1:8700".into());
    let mut addr: SocketAddr = listen
        .parse()
        .map_err(|e| format!("RETROLOC_LISTEN={listen:?}: {e}"))?;
    if addr.ip().is_unspecified() {
        addr.set_ip(match addr.ip() {
            IpAddr::V4(_) => IpAddr::V4(Ipv4Addr::LOCALHOST),
            IpAddr::V6(_) => IpAddr::V6(Ipv6Addr::LOCALHOST),
        });
    }
    Ok(addr)
}

fn probe(addr: SocketAddr, path: &str) -> Result<(), String> {
    let mut stream =
        TcpStream::connect_timeout(&addr, TIMEOUT).map_err(|e| format!("{addr}: {e}"))?;
    stream
        .set_read_timeout(Some(TIMEOUT))
        .and_then(|()| stream.set_write_timeout(Some(TIMEOUT)))
        .map_err(|e| format!("{addr}: {e}"))?;
    write!(
        stream,
        "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
    )
    .map_err(|e| format!("{addr}: {e}"))?;
    // The status line is all that is needed: "HTTP/1.1 200 OK\r\n".
    let mut head = Vec::with_capacity(64);
    let mut buf = [0u8; 64];
    while !head.contains(&b'\n') && head.len() < 256 {
        let n = stream.read(&mut buf).map_err(|e| format!("{addr}: {e}"))?;
        if n == 0 {
            break;
        }
        head.extend_from_slice(&buf[..n]);
    }
    let line = String::from_utf8_lossy(&head);
    let line = line.lines().next().unwrap_or("").trim();
    let mut parts = line.split_whitespace();
    match (parts.next(), parts.next()) {
        (Some(version), Some("200")) if version.starts_with("HTTP/1.") => Ok(()),
        _ => Err(format!("GET http://{addr}{path}: {line:?}")),
    }
}

fn main() -> ExitCode {
    let path = std::env::args().nth(1).unwrap_or_else(|| "/livez".into());
    if !path.starts_with('/') || path.contains(char::is_whitespace) {
        // Exit 1, not 2: Docker reserves 2.
        eprintln!("usage: retroloc-healthcheck [/PATH] (default /livez)");
        return ExitCode::FAILURE;
    }
    match target().and_then(|addr| probe(addr, &path)) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("unhealthy: {e}");
            ExitCode::FAILURE
        }
    }
}
