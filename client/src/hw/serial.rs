//! The LEDs driven over a serial port ([`SerialLed`]), as in the reference
//! system's RS-232C link: by the DTR line, by the RTS line, or by sending a
//! command string for on and another for off.

use std::fmt;
use std::io::Write;
use std::str::FromStr;
use std::time::Duration;

use serialport::{ErrorKind, SerialPort};

use super::{HwError, Led};

/// How the LEDs are switched.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LedMode {
    /// The DTR line: asserted = on (unless inverted).
    #[default]
    Dtr,
    /// The RTS line: asserted = on (unless inverted).
    Rts,
    /// A command string for on and another for off, sent as bytes.
    Command,
}

impl LedMode {
    /// The names [`LedMode::from_str`] accepts.
    pub const NAMES: [&'static str; 3] = ["dtr", "rts", "command"];
}

impl FromStr for LedMode {
    type Err = HwError;

    /// `dtr`, `rts` or `command` (any case).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.to_ascii_lowercase().as_str() {
            "dtr" => Ok(Self::Dtr),
            "rts" => Ok(Self::Rts),
            "command" | "cmd" => Ok(Self::Command),
            _ => Err(HwError::Unsupported {
                device: "LED mode".into(),
                message: format!("unknown mode {s:?}: use dtr, rts or command"),
            }),
        }
    }
}

impl fmt::Display for LedMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Dtr => "dtr",
            Self::Rts => "rts",
            Self::Command => "command",
        })
    }
}

/// A command string's bytes, parsed from CLI-friendly text with escapes
/// (see [`parse_escapes`]); shown back in the same notation.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct LedCommand(pub Vec<u8>);

impl LedCommand {
    /// The bytes to send.
    pub fn as_bytes(&self) -> &[u8] {
        &self.0
    }
}

impl FromStr for LedCommand {
    type Err = EscapeError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        parse_escapes(s).map(Self)
    }
}

impl fmt::Display for LedCommand {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&escape_bytes(&self.0))
    }
}

/// A malformed escape in a command string.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EscapeError {
    /// A `\` followed by a letter that is no known escape.
    #[error("unknown escape \\{escape} at character {at} (known: \\r \\n \\t \\0 \\e \\\\ \\xNN)")]
    Unknown {
        /// The character after the backslash.
        escape: char,
        /// Character index of the backslash.
        at: usize,
    },
    /// `\x` not followed by two hex digits.
    #[error("\\x at character {at} needs two hex digits")]
    Hex {
        /// Character index of the backslash.
        at: usize,
    },
    /// The text ends in a lone `\`.
    #[error("the text ends in a lone \\ (write \\\\ for a backslash)")]
    Trailing,
}

/// Parses command text: characters as UTF-8 bytes, with the escapes `\r`,
/// `\n`, `\t`, `\0`, `\e` (ESC, 0x1b), `\\` and `\xNN` (one byte, two hex
/// digits).
pub fn parse_escapes(text: &str) -> Result<Vec<u8>, EscapeError> {
    let mut out = Vec::with_capacity(text.len());
    let mut chars = text.chars().enumerate();
    while let Some((at, c)) = chars.next() {
        if c != '\\' {
            let mut buf = [0u8; 4];
            out.extend_from_slice(c.encode_utf8(&mut buf).as_bytes());
            continue;
        }
        let Some((_, e)) = chars.next() else {
            return Err(EscapeError::Trailing);
        };
        out.push(match e {
            'r' => b'\r',
            'n' => b'\n',
            't' => b'\t',
            '0' => 0,
            'e' => 0x1b,
            '\\' => b'\\',
            'x' => {
                let hi = chars.next().and_then(|(_, c)| c.to_digit(16));
                let lo = chars.next().and_then(|(_, c)| c.to_digit(16));
                match (hi, lo) {
                    // Two hex digits: at most 0xff.
                    #[allow(clippy::cast_possible_truncation)]
                    (Some(h), Some(l)) => (h * 16 + l) as u8,
                    _ => return Err(EscapeError::Hex { at }),
                }
            }
            escape => return Err(EscapeError::Unknown { escape, at }),
        });
    }
    Ok(out)
}

/// Bytes in the notation of [`parse_escapes`] (printable ASCII as is).
pub fn escape_bytes(bytes: &[u8]) -> String {
    let mut s = String::with_capacity(bytes.len());
    for &b in bytes {
        match b {
            b'\r' => s.push_str("\\r"),
            b'\n' => s.push_str("\\n"),
            b'\t' => s.push_str("\\t"),
            b'\\' => s.push_str("\\\\"),
            0x20..=0x7e => s.push(char::from(b)),
            _ => s.push_str(&format!("\\x{b:02x}")),
        }
    }
    s
}

/// Everything needed to open the LED driver; what `retroloc run`'s serial
/// flags fill in.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SerialLedOptions {
    /// The serial port, e.g. `/dev/ttyUSB0`.
    pub port: String,
    /// DTR line, RTS line, or command strings.
    pub mode: LedMode,
    /// Baud rate (8 data bits, no parity, 1 stop bit, no flow control).
    pub baud: u32,
    /// Sent to switch on, in [`LedMode::Command`].
    pub on: LedCommand,
    /// Sent to switch off, in [`LedMode::Command`].
    pub off: LedCommand,
    /// Line modes: a deasserted line means on (for drivers that are
    /// active-low).
    pub invert: bool,
    /// How long a write may wait for the port before it is an error.
    pub timeout: Duration,
}

impl SerialLedOptions {
    /// Default baud rate.
    pub const DEFAULT_BAUD: u32 = 9600;

    /// Options for `port` in `mode`: 9600 baud, empty commands (set them
    /// for [`LedMode::Command`]), not inverted, 1 s write timeout.
    pub fn new(port: impl Into<String>, mode: LedMode) -> Self {
        Self {
            port: port.into(),
            mode,
            baud: Self::DEFAULT_BAUD,
            on: LedCommand::default(),
            off: LedCommand::default(),
            invert: false,
            timeout: Duration::from_secs(1),
        }
    }
}

/// The LEDs on a serial port.
pub struct SerialLed {
    port: Box<dyn SerialPort>,
    options: SerialLedOptions,
}

impl fmt::Debug for SerialLed {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("SerialLed")
            .field("options", &self.options)
            .finish_non_exhaustive()
    }
}

impl SerialLed {
    /// Opens the port (exclusively: a second opener gets "busy").
    ///
    /// In the line modes the line is switched off at once, so the LEDs
    /// start dark (Linux raises DTR and RTS when a port opens); a port
    /// without modem lines (a pseudo-terminal) fails here, with an error
    /// naming the port. Command mode sends nothing until the first
    /// [`Led::set`], and refuses empty or identical on/off commands.
    pub fn open(options: &SerialLedOptions) -> Result<Self, HwError> {
        let name = options.port.clone();
        if options.mode == LedMode::Command {
            let problem = if options.on.0.is_empty() || options.off.0.is_empty() {
                Some("command mode needs both an on and an off command")
            } else if options.on == options.off {
                Some("the on and off commands are the same")
            } else {
                None
            };
            if let Some(message) = problem {
                return Err(HwError::Unsupported {
                    device: name,
                    message: message.into(),
                });
            }
        }
        let port = serialport::new(&options.port, options.baud)
            .timeout(options.timeout)
            .open()
            .map_err(|e| HwError::Open {
                device: name.clone(),
                message: describe_serial_error(&e),
            })?;
        let mut led = Self {
            port,
            options: options.clone(),
        };
        if options.mode != LedMode::Command {
            led.set(false)?;
        }
        Ok(led)
    }

    /// The options the port was opened with.
    pub fn options(&self) -> &SerialLedOptions {
        &self.options
    }
}

impl Led for SerialLed {
    /// Line modes: sets the line. Command mode: writes the command and
    /// waits until it has left the host (`tcdrain`).
    fn set(&mut self, on: bool) -> Result<(), HwError> {
        let o = &self.options;
        let level = on != o.invert;
        let io = |what: &str, message: String| HwError::Io {
            device: o.port.clone(),
            message: format!("{what}: {message}"),
        };
        match o.mode {
            LedMode::Dtr => self
                .port
                .write_data_terminal_ready(level)
                .map_err(|e| io("setting DTR", describe_line_error(&e))),
            LedMode::Rts => self
                .port
                .write_request_to_send(level)
                .map_err(|e| io("setting RTS", describe_line_error(&e))),
            LedMode::Command => {
                let (what, bytes) = if on {
                    ("sending the on command", o.on.as_bytes())
                } else {
                    ("sending the off command", o.off.as_bytes())
                };
                self.port
                    .write_all(bytes)
                    .and_then(|()| self.port.flush())
                    .map_err(|e| io(what, e.to_string()))
            }
        }
    }
}

/// An open error for a person: missing, busy, no permission, not a tty.
fn describe_serial_error(e: &serialport::Error) -> String {
    match e.kind() {
        ErrorKind::Io(std::io::ErrorKind::NotFound) => format!("no such port ({e})"),
        ErrorKind::Io(std::io::ErrorKind::PermissionDenied) => {
            format!("permission denied (is the user in the `dialout` group?) ({e})")
        }
        ErrorKind::NoDevice => format!("port busy (another program has it open) ({e})"),
        _ if is_enotty(e) => {
            format!("not a serial port ({e})")
        }
        _ => e.to_string(),
    }
}

/// Whether the error is ENOTTY: the file is no terminal, or the terminal
/// lacks the ioctl (serialport keeps only the errno's text, which is
/// "Not a typewriter" in nix's table and "Inappropriate ioctl for device"
/// in libc's).
fn is_enotty(e: &serialport::Error) -> bool {
    let d = &e.description;
    d.contains("Not a typewriter") || d.contains("Inappropriate ioctl")
}

/// A modem-line error for a person.
fn describe_line_error(e: &serialport::Error) -> String {
    if is_enotty(e) {
        format!(
            "the port has no modem control lines (a pseudo-terminal or a \
             three-wire adapter?); use the `command` LED mode ({e})"
        )
    } else {
        e.to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn escapes_parse() {
        assert_eq!(parse_escapes("L1\\r\\n").unwrap(), b"L1\r\n");
        assert_eq!(parse_escapes("\\x00\\xFF\\x1b").unwrap(), [0, 255, 27]);
        assert_eq!(parse_escapes("a\\\\b\\t\\0\\e").unwrap(), b"a\\b\t\0\x1b");
        assert_eq!(parse_escapes("é").unwrap(), "é".as_bytes());
        assert_eq!(parse_escapes("").unwrap(), b"");
        assert_eq!(
            parse_escapes("ab\\q"),
            Err(EscapeError::Unknown { escape: 'q', at: 2 })
        );
        assert_eq!(parse_escapes("\\x4"), Err(EscapeError::Hex { at: 0 }));
        assert_eq!(parse_escapes("x\\xg0"), Err(EscapeError::Hex { at: 1 }));
        assert_eq!(parse_escapes("on\\"), Err(EscapeError::Trailing));
    }

    #[test]
    fn escapes_round_trip() {
        let all: Vec<u8> = (0..=255).collect();
        assert_eq!(parse_escapes(&escape_bytes(&all)).unwrap(), all);
        let c: LedCommand = "ON\\r\\n\\x01".parse().unwrap();
        assert_eq!(c.to_string(), "ON\\r\\n\\x01");
    }

    #[test]
    fn modes_parse_and_print() {
        for name in LedMode::NAMES {
            let m: LedMode = name.parse().unwrap();
            assert_eq!(m.to_string(), name);
        }
        assert_eq!("RTS".parse::<LedMode>().unwrap(), LedMode::Rts);
        let e = "blink".parse::<LedMode>().unwrap_err().to_string();
        assert!(
            e.contains("blink") && e.contains("dtr, rts or command"),
            "{e}"
        );
    }

    #[test]
    fn command_mode_needs_two_distinct_commands() {
        let mut o = SerialLedOptions::new("/dev/ttyS_unused", LedMode::Command);
        let e = SerialLed::open(&o).unwrap_err().to_string();
        assert!(
            e.contains("/dev/ttyS_unused") && e.contains("on and an off"),
            "{e}"
        );
        o.on = "X".parse().unwrap();
        o.off = "X".parse().unwrap();
        let e = SerialLed::open(&o).unwrap_err().to_string();
        assert!(e.contains("the same"), "{e}");
    }
}
