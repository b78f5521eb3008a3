//! The serial-port LED driver through the real serialport code, with a
//! pseudo-terminal pair from `socat` standing in for the cable: the
//! `SerialLed` opens one end, the test reads the LED controller's end byte
//! by byte.
//!
//! Without socat these tests print a skip message and pass, unless
//! `RETROLOC_REQUIRE_SOCAT=1` (as `.ci/run` sets when it could install it).

use std::fs::{File, OpenOptions};
use std::io::{Read, Write};
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{self, Receiver};
use std::time::{Duration, Instant};

use retroloc_client::hw::{HwError, Led, LedMode, SerialLed, SerialLedOptions};

/// Linux `O_NOCTTY`: opening a terminal must not make it the test's
/// controlling terminal.
const O_NOCTTY: i32 = 0o400;

/// A socat-made pseudo-terminal pair, killed on drop.
struct PtyPair {
    socat: Child,
    _dir: tempfile::TempDir,
    /// The end the LED driver opens (the "serial port").
    led: PathBuf,
    /// The LED controller's end.
    controller: PathBuf,
}

impl Drop for PtyPair {
    fn drop(&mut self) {
        let _ = self.socat.kill();
        let _ = self.socat.wait();
    }
}

/// Writes past the test harness's output capture, so a skip is visible in
/// a normal `cargo test` run.
fn say(text: &str) {
    let _ = writeln!(std::io::stderr(), "{text}");
}

/// A pty pair, or `None` (after a skip message) when socat is missing.
fn pty_pair(test: &str) -> Option<PtyPair> {
    let required = std::env::var("RETROLOC_REQUIRE_SOCAT").is_ok_and(|v| v == "1");
    let dir = tempfile::tempdir().unwrap();
    let led = dir.path().join("led");
    let controller = dir.path().join("controller");
    let spawned = Command::new("socat")
        .arg("-d") // warnings and errors only
        .arg(format!("pty,rawer,link={}", led.display()))
        .arg(format!("pty,rawer,link={}", controller.display()))
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::inherit())
        .spawn();
    let socat = match spawned {
        Ok(child) => child,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            assert!(
                !required,
                "socat is not installed but RETROLOC_REQUIRE_SOCAT=1 \
                 (Debian: apt-get install socat)"
            );
            say(&format!(
                "SKIP {test}: socat is not installed, so the serial-port LED \
                 tests on a pseudo-terminal pair did not run (Debian: apt-get \
                 install socat; set RETROLOC_REQUIRE_SOCAT=1 to make this a failure)"
            ));
            return None;
        }
        Err(e) => panic!("cannot run socat: {e}"),
    };
    let pair = PtyPair {
        socat,
        _dir: dir,
        led,
        controller,
    };
    let deadline = Instant::now() + Duration::from_secs(10);
    while !(pair.led.exists() && pair.controller.exists()) {
        assert!(Instant::now() < deadline, "socat made no pty pair in 10 s");
        std::thread::sleep(Duration::from_millis(10));
    }
    Some(pair)
}

/// The controller's end, read on a thread: every byte arrives on the
/// channel, in order.
fn listen(path: &Path) -> Receiver<u8> {
    let mut file: File = OpenOptions::new()
        .read(true)
        .custom_flags(O_NOCTTY)
        .open(path)
        .unwrap();
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let mut buf = [0u8; 256];
        // Ends when socat is killed (EIO) or the test is gone.
        while let Ok(n @ 1..) = file.read(&mut buf) {
            for &b in &buf[..n] {
                if tx.send(b).is_err() {
                    return;
                }
            }
        }
    });
    rx
}

/// Exactly `n` bytes from the controller's end, or a failure naming what
/// arrived.
#[track_caller]
fn read_exactly(rx: &Receiver<u8>, n: usize) -> Vec<u8> {
    let deadline = Instant::now() + Duration::from_secs(5);
    let mut got = Vec::with_capacity(n);
    while got.len() < n {
        let left = deadline.saturating_duration_since(Instant::now());
        match rx.recv_timeout(left) {
            Ok(b) => got.push(b),
            Err(_) => panic!("only {} of {n} bytes arrived: {got:02x?}", got.len()),
        }
    }
    got
}

/// Nothing more arrives within `wait`.
#[track_caller]
fn assert_quiet(rx: &Receiver<u8>, wait: Duration) {
    if let Ok(b) = rx.recv_timeout(wait) {
        let mut extra = vec![b];
        extra.extend(rx.try_iter());
        panic!("unexpected bytes on the line: {extra:02x?}");
    }
}

fn command_options(port: &Path, on: &str, off: &str) -> SerialLedOptions {
    let mut o = SerialLedOptions::new(port.to_str().unwrap(), LedMode::Command);
    o.on = on.parse().unwrap();
    o.off = off.parse().unwrap();
    o
}

#[test]
fn command_mode_sends_exact_bytes_in_order() {
    let Some(pty) = pty_pair("command_mode_sends_exact_bytes_in_order") else {
        return;
    };
    let rx = listen(&pty.controller);
    // The off command holds bytes a cooked terminal would eat or change:
    // ^C (interrupt), ^S (XOFF), a bare \n (→ \r\n), NUL, 0xff.
    let on = "LED1\\r\\n";
    let off = "\\x02OFF\\x03\\x13\\n\\x00\\xff";
    let mut led = SerialLed::open(&command_options(&pty.led, on, off)).unwrap();
    // Opening in command mode sends nothing.
    assert_quiet(&rx, Duration::from_millis(100));

    let on_bytes: &[u8] = b"LED1\r\n";
    let off_bytes: &[u8] = &[0x02, b'O', b'F', b'F', 0x03, 0x13, b'\n', 0x00, 0xff];
    let mut line = Vec::new();
    for (state, want) in [(true, on_bytes), (false, off_bytes), (true, on_bytes)] {
        led.set(state).unwrap();
        let got = read_exactly(&rx, want.len());
        assert_eq!(got, want, "after set({state})");
        line.extend(got);
    }
    assert_quiet(&rx, Duration::from_millis(200));
    assert_eq!(line, [on_bytes, off_bytes, on_bytes].concat());
}

#[test]
fn command_mode_keeps_up_with_frame_rate_switching() {
    let Some(pty) = pty_pair("command_mode_keeps_up_with_frame_rate_switching") else {
        return;
    };
    let rx = listen(&pty.controller);
    let mut o = command_options(&pty.led, "1", "0");
    o.baud = 115_200;
    let mut led = SerialLed::open(&o).unwrap();
    // 300 switches back to back (10 s of a 30 frames/s camera), checked
    // after the last one.
    for i in 0..300 {
        led.set(i % 2 == 0).unwrap();
    }
    let got = read_exactly(&rx, 300);
    let want: Vec<u8> = (0..300)
        .map(|i| if i % 2 == 0 { b'1' } else { b'0' })
        .collect();
    assert_eq!(got, want);
    assert_quiet(&rx, Duration::from_millis(100));
}

#[test]
fn a_port_in_use_is_busy() {
    let Some(pty) = pty_pair("a_port_in_use_is_busy") else {
        return;
    };
    let o = command_options(&pty.led, "1", "0");
    let _first = SerialLed::open(&o).unwrap();
    let err = SerialLed::open(&o).unwrap_err();
    let text = err.to_string();
    assert!(matches!(err, HwError::Open { .. }), "{err:?}");
    assert!(
        text.contains(pty.led.to_str().unwrap()) && text.contains("busy"),
        "{text}"
    );
}

#[test]
fn a_missing_port_is_named() {
    let o = command_options(Path::new("/dev/ttyDOESNOTEXIST"), "1", "0");
    let err = SerialLed::open(&o).unwrap_err();
    let text = err.to_string();
    assert!(matches!(err, HwError::Open { .. }), "{err:?}");
    assert!(
        text.contains("/dev/ttyDOESNOTEXIST") && text.contains("no such port"),
        "{text}"
    );
    for mode in [LedMode::Dtr, LedMode::Rts] {
        let o = SerialLedOptions::new("/dev/ttyDOESNOTEXIST", mode);
        let text = SerialLed::open(&o).unwrap_err().to_string();
        assert!(text.contains("/dev/ttyDOESNOTEXIST"), "{text}");
    }
}

#[test]
fn a_file_that_is_no_port_is_named() {
    let o = command_options(Path::new("/dev/null"), "1", "0");
    let text = SerialLed::open(&o).unwrap_err().to_string();
    assert!(
        text.contains("/dev/null") && text.contains("not a serial port"),
        "{text}"
    );
}

/// A Linux pseudo-terminal has no modem control lines: setting DTR or RTS
/// fails (ENOTTY, "Inappropriate ioctl for device"), and `SerialLed::open`
/// says so at once, naming the port and the line (it switches the line off
/// on opening), rather than at the first frame.
#[test]
fn line_modes_on_a_pty_fail_clearly_at_open() {
    for (mode, line) in [(LedMode::Dtr, "DTR"), (LedMode::Rts, "RTS")] {
        // A pair each: socat ends when the LED end is closed.
        let Some(pty) = pty_pair("line_modes_on_a_pty_fail_clearly_at_open") else {
            return;
        };
        let rx = listen(&pty.controller);
        let port = pty.led.to_str().unwrap();
        let err = SerialLed::open(&SerialLedOptions::new(port, mode)).unwrap_err();
        let text = err.to_string();
        assert!(matches!(err, HwError::Io { .. }), "{err:?}");
        for needle in [port, line, "no modem control lines", "`command` LED mode"] {
            assert!(text.contains(needle), "{text:?} lacks {needle:?}");
        }
        // Nothing was put on the data line.
        assert_quiet(&rx, Duration::from_millis(100));
    }
}
