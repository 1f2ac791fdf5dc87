//! Commands to the controller and their exact bytes.
//!
//! Every command is ASCII ending in `\r`: `!` runtime commands, `?` queries, `^` set
//! configuration, `~` read configuration. [`Command::encode`] writes one into a fixed
//! [`Encoded`] buffer; values out of the controller's range are clamped there, so even a
//! hand-built command never sends an out-of-range number.

use core::fmt;

/// A motor channel of the controller. Channels start at 1.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Channel {
    /// Channel 1.
    One,
    /// Channel 2.
    Two,
}

impl Channel {
    /// The channel's number on the wire: 1 or 2.
    pub const fn number(self) -> u8 {
        match self {
            Channel::One => 1,
            Channel::Two => 2,
        }
    }

    /// The other channel.
    pub const fn other(self) -> Channel {
        match self {
            Channel::One => Channel::Two,
            Channel::Two => Channel::One,
        }
    }
}

/// A query whose answer the driver decodes into a typed [`Response`](super::Response).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Query {
    /// `?S`: encoder speed of both channels, RPM (`S=120:-30`).
    Speeds,
    /// `?A`: motor current of both channels, amps x10 (`A=52:48`).
    MotorAmps,
    /// `?V`: internal and battery volts x10, and the 5 V output in mV (`V=135:240:5000`).
    Volts,
    /// `?T`: temperatures in °C, as many as the controller reports (`T=31:28:29`).
    Temperatures,
    /// `?FF`: fault flags (`FF=0`).
    Faults,
    /// `~MXRPM`: the configured maximum RPM of both channels (`MXRPM=3000:3000`).
    MaxRpm,
    /// `~RWD`: the configured serial watchdog, ms (`RWD=500`). The driver never asks it in
    /// normal operation, so its answer marks the end of a resynchronisation
    /// ([`Roboteq`](super::Roboteq) module docs).
    Watchdog,
}

impl Query {
    /// The key the controller puts before `=` in its answer.
    pub const fn key(self) -> &'static str {
        match self {
            Query::Speeds => "S",
            Query::MotorAmps => "A",
            Query::Volts => "V",
            Query::Temperatures => "T",
            Query::Faults => "FF",
            Query::MaxRpm => "MXRPM",
            Query::Watchdog => "RWD",
        }
    }

    /// The query's text without the terminating `\r`.
    const fn text(self) -> &'static str {
        match self {
            Query::Speeds => "?S",
            Query::MotorAmps => "?A",
            Query::Volts => "?V",
            Query::Temperatures => "?T",
            Query::Faults => "?FF",
            Query::MaxRpm => "~MXRPM",
            Query::Watchdog => "~RWD",
        }
    }
}

/// Largest magnitude of a `!G` / `!M` value: 1000 = the channel's maximum RPM.
pub const GO_LIMIT: i16 = 1000;

/// Largest magnitude of a `!S` speed, RPM (the controller's own limit for `MXRPM`).
pub const RPM_LIMIT: i32 = 65_535;

/// Longest command on the wire, `\r` included (`!M -1000 -1000\r` is 15 bytes).
pub const MAX_COMMAND_LEN: usize = 16;

/// One command to the controller.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Command {
    /// `^ECHOF 1`: stop echoing received characters.
    EchoOff,
    /// `^RWD ms`: arm the serial watchdog (0 disables it). Only `!` commands feed it; when it
    /// expires the controller stops the motors.
    Watchdog {
        /// Watchdog period, milliseconds.
        ms: u16,
    },
    /// `!S ch rpm`: closed-loop speed in RPM, clamped to ±[`RPM_LIMIT`].
    Speed {
        /// The channel.
        channel: Channel,
        /// Speed, RPM.
        rpm: i32,
    },
    /// `!G ch v`: speed as a fraction of the channel's maximum RPM, v clamped to ±[`GO_LIMIT`].
    Go {
        /// The channel.
        channel: Channel,
        /// -1000..=1000.
        value: i16,
    },
    /// `!M a b`: both channels at once, as two `!G` (each clamped to ±[`GO_LIMIT`]).
    Multi {
        /// Channel 1, -1000..=1000.
        ch1: i16,
        /// Channel 2, -1000..=1000.
        ch2: i16,
    },
    /// `!EX`: emergency stop; the motors stay off until [`Command::Release`].
    EmergencyStop,
    /// `!MG`: release an emergency stop.
    Release,
    /// `!MS ch`: stop one channel (it runs again on its next motor command).
    Stop(Channel),
    /// A query (`?S`, `?A`, `?V`, `?T`, `?FF`, `~MXRPM`, `~RWD`).
    Query(Query),
}

impl Command {
    /// The exact bytes of the command, `\r` included.
    pub fn encode(&self) -> Encoded {
        let mut out = Encoded::new();
        match *self {
            Command::EchoOff => out.push(b"^ECHOF 1"),
            Command::Watchdog { ms } => {
                out.push(b"^RWD ");
                out.push_int(i32::from(ms));
            }
            Command::Speed { channel, rpm } => {
                out.push(b"!S ");
                out.push_channel(channel);
                out.push_int(rpm.clamp(-RPM_LIMIT, RPM_LIMIT));
            }
            Command::Go { channel, value } => {
                out.push(b"!G ");
                out.push_channel(channel);
                out.push_int(i32::from(value.clamp(-GO_LIMIT, GO_LIMIT)));
            }
            Command::Multi { ch1, ch2 } => {
                out.push(b"!M ");
                out.push_int(i32::from(ch1.clamp(-GO_LIMIT, GO_LIMIT)));
                out.push(b" ");
                out.push_int(i32::from(ch2.clamp(-GO_LIMIT, GO_LIMIT)));
            }
            Command::EmergencyStop => out.push(b"!EX"),
            Command::Release => out.push(b"!MG"),
            Command::Stop(channel) => {
                out.push(b"!MS ");
                out.push_int(i32::from(channel.number()));
            }
            Command::Query(q) => out.push(q.text().as_bytes()),
        }
        out.push(b"\r");
        out
    }

    /// Whether the controller answers with values (`KEY=...`) rather than `+` / `-`.
    pub const fn is_query(&self) -> bool {
        matches!(self, Command::Query(_))
    }
}

impl fmt::Display for Command {
    /// The command's text without `\r`, e.g. `!S 1 120`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let encoded = self.encode();
        // Commands are ASCII by construction.
        f.write_str(core::str::from_utf8(encoded.text()).unwrap_or("?"))
    }
}

/// The bytes of one command, in a fixed buffer of [`MAX_COMMAND_LEN`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Encoded {
    buf: [u8; MAX_COMMAND_LEN],
    len: usize,
}

impl Encoded {
    const fn new() -> Encoded {
        Encoded {
            buf: [0; MAX_COMMAND_LEN],
            len: 0,
        }
    }

    /// The bytes to send, `\r` included.
    pub fn as_bytes(&self) -> &[u8] {
        &self.buf[..self.len]
    }

    /// The command's text without the terminating `\r`: what the controller echoes.
    pub fn text(&self) -> &[u8] {
        let bytes = self.as_bytes();
        bytes.strip_suffix(b"\r").unwrap_or(bytes)
    }

    fn push(&mut self, bytes: &[u8]) {
        // Every command fits by construction (values are clamped first; a test checks the
        // longest), so running out of room cannot happen; if it did, the command would be cut
        // and the controller would answer `-`, never a panic.
        for &b in bytes {
            if let Some(slot) = self.buf.get_mut(self.len) {
                *slot = b;
                self.len += 1;
            }
        }
    }

    fn push_channel(&mut self, channel: Channel) {
        self.push(&[b'0' + channel.number(), b' ']);
    }

    fn push_int(&mut self, value: i32) {
        if value < 0 {
            self.push(b"-");
        }
        let mut digits = [0u8; 10];
        let mut n = value.unsigned_abs();
        let mut i = digits.len();
        loop {
            i -= 1;
            digits[i] = b'0' + (n % 10) as u8;
            n /= 10;
            if n == 0 {
                break;
            }
        }
        self.push(&digits[i..]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exact_bytes() {
        let cases: [(Command, &[u8]); 13] = [
            (Command::EchoOff, b"^ECHOF 1\r"),
            (Command::Watchdog { ms: 500 }, b"^RWD 500\r"),
            (
                Command::Speed {
                    channel: Channel::Two,
                    rpm: -120,
                },
                b"!S 2 -120\r",
            ),
            (
                Command::Go {
                    channel: Channel::One,
                    value: 0,
                },
                b"!G 1 0\r",
            ),
            (Command::Multi { ch1: 250, ch2: -3 }, b"!M 250 -3\r"),
            (Command::EmergencyStop, b"!EX\r"),
            (Command::Release, b"!MG\r"),
            (Command::Stop(Channel::One), b"!MS 1\r"),
            (Command::Query(Query::Speeds), b"?S\r"),
            (Command::Query(Query::Faults), b"?FF\r"),
            (Command::Query(Query::MaxRpm), b"~MXRPM\r"),
            (Command::Query(Query::Volts), b"?V\r"),
            (Command::Query(Query::Watchdog), b"~RWD\r"),
        ];
        for (command, bytes) in cases {
            assert_eq!(command.encode().as_bytes(), bytes, "{command:?}");
        }
    }

    #[test]
    fn clamps_and_longest_commands_fit() {
        let multi = Command::Multi {
            ch1: i16::MIN,
            ch2: i16::MIN,
        };
        assert_eq!(multi.encode().as_bytes(), b"!M -1000 -1000\r");
        let speed = Command::Speed {
            channel: Channel::Two,
            rpm: i32::MIN,
        };
        assert_eq!(speed.encode().as_bytes(), b"!S 2 -65535\r");
        let go = Command::Go {
            channel: Channel::Two,
            value: 5000,
        };
        assert_eq!(go.encode().as_bytes(), b"!G 2 1000\r");
        let wd = Command::Watchdog { ms: u16::MAX };
        assert_eq!(wd.encode().as_bytes(), b"^RWD 65535\r");
        assert_eq!(multi.encode().text(), b"!M -1000 -1000");
    }

    #[test]
    fn display_is_the_text() {
        let mut s = heapless::String::<16>::new();
        core::fmt::write(&mut s, format_args!("{}", Command::Stop(Channel::Two))).unwrap();
        assert_eq!(s.as_str(), "!MS 2");
    }
}
