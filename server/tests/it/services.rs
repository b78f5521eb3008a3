//! Private instances of PostgreSQL and NATS for the tests: each started
//! from the binaries on PATH (PostgreSQL also from Debian's
//! `/usr/lib/postgresql/<version>/bin`) in a temporary directory on a free
//! loopback port, and stopped when dropped. Without the binaries a test
//! prints a visible skip line and passes, unless
//! `RETROLOC_REQUIRE_SERVICES=1` (set by `.ci/run` once it installed them),
//! when it fails.

use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// Whether a missing service fails the test instead of skipping it.
fn required() -> bool {
    std::env::var("RETROLOC_REQUIRE_SERVICES").is_ok_and(|v| v == "1")
}

/// Prints the skip line, or fails when services are required.
fn skip(test: &str, missing: &str) {
    assert!(
        !required(),
        "{test}: {missing} not found, and RETROLOC_REQUIRE_SERVICES=1"
    );
    eprintln!(
        "SKIPPED {test}: {missing} not found (apt-get install postgresql nats-server mosquitto; \
         RETROLOC_REQUIRE_SERVICES=1 makes this a failure)"
    );
}

/// A free loopback port (bound, then released for the service to take).
pub fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free loopback port")
}

fn on_path(name: &str) -> Option<PathBuf> {
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path)
        .map(|d| d.join(name))
        .find(|p| p.is_file())
}

/// The directory of PostgreSQL's server binaries: `initdb` on PATH, or
/// the newest of Debian's `/usr/lib/postgresql/*/bin`.
fn postgres_bindir() -> Option<PathBuf> {
    if let Some(p) = on_path("initdb") {
        let p = std::fs::canonicalize(&p).unwrap_or(p);
        return p.parent().map(Path::to_path_buf);
    }
    let mut versions: Vec<(u32, PathBuf)> = std::fs::read_dir("/usr/lib/postgresql")
        .ok()?
        .filter_map(|e| {
            let e = e.ok()?;
            let v: u32 = e.file_name().to_str()?.parse().ok()?;
            let bin = e.path().join("bin");
            bin.join("initdb").is_file().then_some((v, bin))
        })
        .collect();
    versions.sort();
    versions.pop().map(|(_, bin)| bin)
}

/// PostgreSQL refuses to run as root: as root, its commands run as the
/// `postgres` user (Debian's package makes it) or `nobody`.
fn service_user() -> Option<(&'static str, u32)> {
    // The effective user, read from /proc (no libc call).
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let uid_line = status.lines().find(|l| l.starts_with("Uid:"))?;
    let euid: u32 = uid_line.split_whitespace().nth(2)?.parse().ok()?;
    if euid != 0 {
        return None;
    }
    for user in ["postgres", "nobody"] {
        let out = Command::new("id").args(["-u", user]).output().ok()?;
        if out.status.success() {
            let uid = String::from_utf8_lossy(&out.stdout).trim().parse().ok()?;
            return Some((user, uid));
        }
    }
    None
}

/// A private PostgreSQL server.
pub struct Postgres {
    dir: tempfile::TempDir,
    bindir: PathBuf,
    user: Option<&'static str>,
    port: u16,
}

impl Postgres {
    /// Starts one, or returns `None` after the skip line when PostgreSQL
    /// is not installed.
    pub fn start(test: &str) -> Option<Postgres> {
        let Some(bindir) = postgres_bindir() else {
            skip(test, "PostgreSQL (initdb)");
            return None;
        };
        let dir = tempfile::Builder::new()
            .prefix("retroloc-pg-")
            .tempdir()
            .expect("temp dir");
        let user = service_user();
        if let Some((name, _)) = user {
            let ok = Command::new("chown")
                .arg(name)
                .arg(dir.path())
                .status()
                .is_ok_and(|s| s.success());
            assert!(ok, "chown {name} {}", dir.path().display());
        }
        let pg = Postgres {
            dir,
            bindir,
            user: user.map(|(n, _)| n),
            port: free_port(),
        };
        pg.run(
            "initdb",
            &[
                "-D",
                &pg.data().to_string_lossy(),
                "-U",
                "postgres",
                "--auth=trust",
                "-E",
                "UTF8",
                "--no-sync",
                "--no-instructions",
            ],
        );
        pg.resume();
        Some(pg)
    }

    fn data(&self) -> PathBuf {
        self.dir.path().join("data")
    }

    fn run(&self, tool: &str, args: &[&str]) {
        let bin = self.bindir.join(tool);
        let mut cmd = match self.user {
            Some(user) => {
                let mut c = Command::new("runuser");
                c.args(["-u", user, "--"]).arg(&bin);
                c
            }
            None => Command::new(&bin),
        };
        let out = cmd
            .args(args)
            .stdin(Stdio::null())
            .output()
            .unwrap_or_else(|e| panic!("{}: {e}", bin.display()));
        assert!(
            out.status.success(),
            "{tool} {args:?} failed: {}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
    }

    /// The URL of its `postgres` database.
    pub fn url(&self) -> String {
        format!("postgres://postgres@127.0.0.1:{}/postgres", self.port)
    }

    /// Stops the server (fast shutdown: connections are cut).
    pub fn pause(&self) {
        self.run(
            "pg_ctl",
            &[
                "-D",
                &self.data().to_string_lossy(),
                "-m",
                "fast",
                "-w",
                "stop",
            ],
        );
    }

    /// Starts it again on the same port and data.
    pub fn resume(&self) {
        let opts = format!(
            "-p {} -c listen_addresses=127.0.0.1 -c unix_socket_directories={} -c max_connections=200",
            self.port,
            self.dir.path().display()
        );
        let log = self.dir.path().join("log");
        self.run(
            "pg_ctl",
            &[
                "-D",
                &self.data().to_string_lossy(),
                "-l",
                &log.to_string_lossy(),
                "-o",
                &opts,
                "-w",
                "start",
            ],
        );
    }
}

impl Drop for Postgres {
    fn drop(&mut self) {
        let bin = self.bindir.join("pg_ctl");
        let data = self.data();
        let mut cmd = match self.user {
            Some(user) => {
                let mut c = Command::new("runuser");
                c.args(["-u", user, "--"]).arg(&bin);
                c
            }
            None => Command::new(&bin),
        };
        let _ = cmd
            .arg("-D")
            .arg(&data)
            .args(["-m", "immediate", "stop"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status();
    }
}

/// A server daemon on a free loopback port, from a binary on PATH (or in
/// `/usr/sbin`), with a temporary directory of its own: killed by
/// [`Daemon::pause`] and when dropped.
pub struct Daemon {
    name: &'static str,
    dir: tempfile::TempDir,
    binary: PathBuf,
    args: Vec<std::ffi::OsString>,
    port: u16,
    child: Option<Child>,
}

impl Daemon {
    /// The daemon `name` on a new free port, not started; `None` after the
    /// skip line when it is not installed.
    fn find(test: &str, name: &'static str) -> Option<Daemon> {
        let Some(binary) = on_path(name).or_else(|| {
            let p = PathBuf::from("/usr/sbin").join(name);
            p.is_file().then_some(p)
        }) else {
            skip(test, name);
            return None;
        };
        Some(Daemon {
            name,
            dir: tempfile::Builder::new()
                .prefix(&format!("retroloc-{name}-"))
                .tempdir()
                .expect("temp dir"),
            binary,
            args: Vec::new(),
            port: free_port(),
            child: None,
        })
    }

    /// Its port.
    pub fn port(&self) -> u16 {
        self.port
    }

    /// Kills it.
    pub fn pause(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }

    /// Starts it again on the same port; returns once it accepts
    /// connections.
    pub fn resume(&mut self) {
        let child = Command::new(&self.binary)
            .args(&self.args)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap_or_else(|e| panic!("{} starts: {e}", self.name));
        self.child = Some(child);
        let deadline = Instant::now() + Duration::from_secs(10);
        while std::net::TcpStream::connect(("127.0.0.1", self.port)).is_err() {
            assert!(Instant::now() < deadline, "{} did not start", self.name);
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        self.pause();
    }
}

/// A private NATS server (JetStream on, its store in a temporary
/// directory).
pub struct Nats(Daemon);

impl Nats {
    /// Starts one, or returns `None` after the skip line when nats-server
    /// is not installed.
    pub fn start(test: &str) -> Option<Nats> {
        let mut d = Daemon::find(test, "nats-server")?;
        let port = d.port.to_string();
        d.args = ["-a", "127.0.0.1", "-p", &port, "-js", "-sd"]
            .map(Into::into)
            .into();
        d.args.push(d.dir.path().into());
        d.resume();
        Some(Nats(d))
    }

    /// Its URL.
    pub fn url(&self) -> String {
        format!("nats://127.0.0.1:{}", self.0.port)
    }
}

/// A private Mosquitto broker.
pub struct Mosquitto(Daemon);

impl Mosquitto {
    /// Starts one, or returns `None` after the skip line when mosquitto is
    /// not installed.
    pub fn start(test: &str) -> Option<Mosquitto> {
        let mut d = Daemon::find(test, "mosquitto")?;
        let conf = d.dir.path().join("mosquitto.conf");
        let text = format!(
            "listener {} 127.0.0.1\nallow_anonymous true\npersistence false\nmax_queued_messages 100000\n",
            d.port
        );
        std::fs::write(&conf, text).expect("mosquitto.conf");
        d.args = vec!["-c".into(), conf.into()];
        d.resume();
        Some(Mosquitto(d))
    }

    /// Its URL.
    pub fn url(&self) -> String {
        format!("mqtt://127.0.0.1:{}", self.0.port)
    }
}

impl std::ops::Deref for Nats {
    type Target = Daemon;
    fn deref(&self) -> &Daemon {
        &self.0
    }
}

impl std::ops::DerefMut for Nats {
    fn deref_mut(&mut self) -> &mut Daemon {
        &mut self.0
    }
}

impl std::ops::Deref for Mosquitto {
    type Target = Daemon;
    fn deref(&self) -> &Daemon {
        &self.0
    }
}

impl std::ops::DerefMut for Mosquitto {
    fn deref_mut(&mut self) -> &mut Daemon {
        &mut self.0
    }
}
