//! A Linux serial port as a non-blocking `embedded_hal_nb` serial device, for the Roboteq
//! driver (`Roboteq<SerialDevice>`), with reconnection when the device comes back.
//!
//! # Non-blocking
//!
//! The port is opened raw (no echo, no line editing) at [`SerialConfig::baud_rate`], 8N1, no
//! flow control, through the `serialport` crate without libudev. Every `read`, `write` and
//! `flush` does at most one `poll(2)` of the descriptor with [`SerialConfig::io_timeout`]
//! (default zero: never waits), so the control loop is never held longer than that:
//!
//! - `read` returns a byte from a small receive buffer, refilling it with one `read(2)` of what
//!   the kernel has; nothing there is `WouldBlock`;
//! - `write` appends to a transmit buffer ([`TX_CAPACITY`] bytes; `WouldBlock` when full and
//!   the kernel takes nothing); `flush` hands the buffer to the kernel, `WouldBlock` while part
//!   of it is left. Left-over bytes also go out on the next `read`, since the driver polls.
//!   `flush` does not wait for the bytes to leave the UART (`tcdrain`), which would block.
//!
//! # Losing and regaining the device
//!
//! A hang-up (`POLLHUP`: USB unplugged, pty master closed), an end of file or any other I/O
//! error drops the descriptor and is returned once as a [`SerialError`] naming the path, of
//! kind [`SerialErrorKind::Lost`] or [`SerialErrorKind::Io`]. Later calls try to open the path
//! again, at most once per backoff period: from [`SerialConfig::reconnect_min`], doubling
//! after each failed attempt up to [`SerialConfig::reconnect_max`]. Between attempts they fail
//! at once with [`SerialErrorKind::Closed`]; a failed attempt is [`SerialErrorKind::Open`].
//! [`SerialDevice::reopen`] tries right away. A controller that lost power forgets its
//! settings: when [`SerialDevice::reconnects`] changes, run the driver's `setup` again.
//!
//! This is the std side: the backoff reads `std::time::Instant`.

use std::fmt;
use std::io::{self, Read as _, Write as _};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use embedded_hal_nb::serial::{self, ErrorType, Read, Write};
use serialport::TTYPort;

/// Bytes [`SerialDevice`] holds for transmission before `write` would block.
pub const TX_CAPACITY: usize = 256;

const RX_CAPACITY: usize = 64;

/// Settings of a [`SerialDevice`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub struct SerialConfig {
    /// Bits per second. Default 115200 (the Roboteq's).
    pub baud_rate: u32,
    /// Longest one `read` / `write` / `flush` waits for the descriptor. Default zero.
    pub io_timeout: Duration,
    /// Wait before the first reconnection attempt after the device was lost. Default 100 ms.
    pub reconnect_min: Duration,
    /// Longest wait between reconnection attempts. Default 2 s.
    pub reconnect_max: Duration,
}

impl Default for SerialConfig {
    fn default() -> SerialConfig {
        SerialConfig {
            baud_rate: 115_200,
            io_timeout: Duration::ZERO,
            reconnect_min: Duration::from_millis(100),
            reconnect_max: Duration::from_secs(2),
        }
    }
}

/// What went wrong with a serial port.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum SerialErrorKind {
    /// Opening the path failed (missing, busy, not a tty, settings refused).
    Open,
    /// The device went away (hang-up, end of file); it will be reopened.
    Lost,
    /// Reading or writing failed otherwise; the port was closed and will be reopened.
    Io,
    /// The port is closed and the next reconnection attempt is not due yet.
    Closed,
}

/// A serial port error: which path, what kind, and the operating system's words.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SerialError {
    path: PathBuf,
    kind: SerialErrorKind,
    detail: String,
}

impl SerialError {
    fn new(path: &Path, kind: SerialErrorKind, detail: impl fmt::Display) -> SerialError {
        SerialError {
            path: path.to_path_buf(),
            kind,
            detail: detail.to_string(),
        }
    }

    /// The port's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// What went wrong.
    pub fn kind(&self) -> SerialErrorKind {
        self.kind
    }

    /// The underlying error's message.
    pub fn detail(&self) -> &str {
        &self.detail
    }
}

impl fmt::Display for SerialError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let what = match self.kind {
            SerialErrorKind::Open => "cannot open",
            SerialErrorKind::Lost => "lost",
            SerialErrorKind::Io => "I/O error on",
            SerialErrorKind::Closed => "closed (reconnecting)",
        };
        write!(
            f,
            "serial port {} {what}: {}",
            self.path.display(),
            self.detail
        )
    }
}

impl std::error::Error for SerialError {}

impl serial::Error for SerialError {
    fn kind(&self) -> serial::ErrorKind {
        serial::ErrorKind::Other
    }
}

/// A serial port at a path, non-blocking, reopened when lost (see the module docs).
pub struct SerialDevice {
    path: PathBuf,
    config: SerialConfig,
    port: Option<TTYPort>,
    rx: [u8; RX_CAPACITY],
    rx_start: usize,
    rx_end: usize,
    tx: Vec<u8>,
    backoff: Duration,
    next_attempt: Instant,
    reconnects: usize,
    last_error: Option<SerialError>,
}

impl fmt::Debug for SerialDevice {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("SerialDevice")
            .field("path", &self.path)
            .field("connected", &self.port.is_some())
            .field("reconnects", &self.reconnects)
            .finish_non_exhaustive()
    }
}

impl SerialDevice {
    /// Opens `path` (e.g. `/dev/ttyACM0`) raw at `config.baud_rate` 8N1.
    pub fn open(path: impl AsRef<Path>, config: SerialConfig) -> Result<SerialDevice, SerialError> {
        let path = path.as_ref().to_path_buf();
        let port = open_port(&path, &config)?;
        Ok(SerialDevice {
            path,
            config,
            port: Some(port),
            rx: [0; RX_CAPACITY],
            rx_start: 0,
            rx_end: 0,
            tx: Vec::with_capacity(TX_CAPACITY),
            backoff: config.reconnect_min,
            next_attempt: Instant::now(),
            reconnects: 0,
            last_error: None,
        })
    }

    /// The port's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Whether the port is open.
    pub fn is_connected(&self) -> bool {
        self.port.is_some()
    }

    /// How often the port was opened again since [`SerialDevice::open`] (automatically or by
    /// [`SerialDevice::reopen`]).
    pub fn reconnects(&self) -> usize {
        self.reconnects
    }

    /// The error that last closed the port or kept it from opening, if any. A caller may drop
    /// the error of the read that lost the device (the Roboteq driver does while discarding
    /// stray input); this still says why the port is closed.
    pub fn last_error(&self) -> Option<&SerialError> {
        self.last_error.as_ref()
    }

    /// Closes the port (if open) and opens the path again now, whatever the backoff says.
    /// Buffered bytes are dropped.
    pub fn reopen(&mut self) -> Result<(), SerialError> {
        self.close();
        self.next_attempt = Instant::now();
        self.connect()
    }

    fn close(&mut self) {
        self.port = None;
        self.rx_start = 0;
        self.rx_end = 0;
        self.tx.clear();
    }

    /// Opens the port if it is closed and an attempt is due.
    fn connect(&mut self) -> Result<(), SerialError> {
        if self.port.is_none() {
            let now = Instant::now();
            if now < self.next_attempt {
                let wait = (self.next_attempt - now).as_millis();
                let detail = match &self.last_error {
                    Some(e) => format!("{}; next attempt in {wait} ms", e.detail),
                    None => format!("next attempt in {wait} ms"),
                };
                return Err(SerialError::new(
                    &self.path,
                    SerialErrorKind::Closed,
                    detail,
                ));
            }
            match open_port(&self.path, &self.config) {
                Ok(port) => {
                    self.port = Some(port);
                    self.reconnects += 1;
                    self.backoff = self.config.reconnect_min;
                }
                Err(e) => {
                    self.next_attempt = now + self.backoff;
                    self.backoff = (self.backoff * 2).min(self.config.reconnect_max);
                    self.last_error = Some(e.clone());
                    return Err(e);
                }
            }
        }
        Ok(())
    }

    /// The open port, reopening it if it is closed and an attempt is due, split from the
    /// buffers so both can be borrowed.
    fn parts(
        &mut self,
    ) -> Result<(&mut TTYPort, &mut [u8; RX_CAPACITY], &mut Vec<u8>), SerialError> {
        self.connect()?;
        match self.port.as_mut() {
            Some(port) => Ok((port, &mut self.rx, &mut self.tx)),
            None => Err(SerialError::new(
                &self.path,
                SerialErrorKind::Closed,
                "not open",
            )),
        }
    }

    /// Closes the port after `error` and schedules the first reconnection attempt.
    fn lose(&mut self, error: &io::Error) -> SerialError {
        let kind = match error.kind() {
            io::ErrorKind::BrokenPipe
            | io::ErrorKind::UnexpectedEof
            | io::ErrorKind::NotConnected
            | io::ErrorKind::NotFound => SerialErrorKind::Lost,
            _ => SerialErrorKind::Io,
        };
        self.close();
        self.backoff = self.config.reconnect_min;
        self.next_attempt = Instant::now() + self.backoff;
        let error = SerialError::new(&self.path, kind, error);
        self.last_error = Some(error.clone());
        error
    }

    /// Hands buffered bytes to the kernel; `WouldBlock` while some are left.
    fn drain(&mut self) -> nb::Result<(), SerialError> {
        while !self.tx.is_empty() {
            let (port, _, tx) = self.parts()?;
            match port.write(tx) {
                Ok(0) => {
                    let e = io::Error::new(io::ErrorKind::BrokenPipe, "wrote nothing");
                    return Err(nb::Error::Other(self.lose(&e)));
                }
                Ok(n) => {
                    tx.drain(..n);
                }
                Err(e) if is_would_block(&e) => return Err(nb::Error::WouldBlock),
                Err(e) => return Err(nb::Error::Other(self.lose(&e))),
            }
        }
        Ok(())
    }
}

fn is_would_block(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::TimedOut | io::ErrorKind::WouldBlock | io::ErrorKind::Interrupted
    )
}

fn open_port(path: &Path, config: &SerialConfig) -> Result<TTYPort, SerialError> {
    serialport::new(path.to_string_lossy(), config.baud_rate)
        .data_bits(serialport::DataBits::Eight)
        .parity(serialport::Parity::None)
        .stop_bits(serialport::StopBits::One)
        .flow_control(serialport::FlowControl::None)
        .timeout(config.io_timeout)
        .open_native()
        .map_err(|e| {
            // A file or a device that is not a terminal: the system says "Not a typewriter".
            if e.to_string().contains("Not a typewriter") {
                SerialError::new(path, SerialErrorKind::Open, "not a serial port")
            } else {
                SerialError::new(path, SerialErrorKind::Open, e)
            }
        })
}

impl ErrorType for SerialDevice {
    type Error = SerialError;
}

impl Read<u8> for SerialDevice {
    fn read(&mut self) -> nb::Result<u8, SerialError> {
        if self.rx_start == self.rx_end {
            match self.drain() {
                Ok(()) | Err(nb::Error::WouldBlock) => {}
                Err(e) => return Err(e),
            }
            let (port, rx, _) = self.parts()?;
            match port.read(rx) {
                Ok(0) => {
                    let e = io::Error::new(io::ErrorKind::UnexpectedEof, "end of file");
                    return Err(nb::Error::Other(self.lose(&e)));
                }
                Ok(n) => {
                    self.rx_start = 0;
                    self.rx_end = n;
                }
                Err(e) if is_would_block(&e) => return Err(nb::Error::WouldBlock),
                Err(e) => return Err(nb::Error::Other(self.lose(&e))),
            }
        }
        let byte = self.rx[self.rx_start];
        self.rx_start += 1;
        Ok(byte)
    }
}

impl Write<u8> for SerialDevice {
    fn write(&mut self, word: u8) -> nb::Result<(), SerialError> {
        self.connect()?;
        if self.tx.len() >= TX_CAPACITY {
            match self.drain() {
                Err(nb::Error::Other(e)) => return Err(nb::Error::Other(e)),
                _ if self.tx.len() >= TX_CAPACITY => return Err(nb::Error::WouldBlock),
                _ => {}
            }
        }
        self.tx.push(word);
        Ok(())
    }

    fn flush(&mut self) -> nb::Result<(), SerialError> {
        self.connect()?;
        self.drain()
    }
}
