//! A scripted serial port: records every byte written, plays back scripted reply bytes.
//!
//! The script is a list of segments. Each segment holds read events — bytes, a `WouldBlock`,
//! a read error — and may wait for a trigger: its events become readable only once the
//! bytes written so far contain the trigger (after the previous trigger's match). So a test
//! reads like the conversation:
//!
//! ```
//! use embedded_hal_nb::serial::{Read, Write};
//! use trajguide_hal_mock::serial::ScriptedSerial;
//!
//! let mut port = ScriptedSerial::new();
//! port.after_write(b"?FF\r").bytes(b"FF=").would_block(1).bytes(b"0\r");
//! assert_eq!(port.read(), Err(nb::Error::WouldBlock)); // nothing asked yet
//! for &b in b"?FF\r" {
//!     port.write(b).unwrap();
//! }
//! assert_eq!(port.read(), Ok(b'F'));
//! assert_eq!(port.written(), b"?FF\r");
//! ```

use std::collections::VecDeque;

use embedded_hal_nb::serial::{ErrorKind, ErrorType, Read, Write};

/// One scripted read.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum ReadEvent {
    Byte(u8),
    WouldBlock,
    Fail(ErrorKind),
}

#[derive(Clone, Debug, Default)]
struct Segment {
    trigger: Option<Vec<u8>>,
    events: Vec<ReadEvent>,
}

/// One scripted write outcome, at a given written-byte index.
#[derive(Clone, Copy, Debug)]
enum WriteEvent {
    WouldBlock(usize),
    Fail(ErrorKind),
}

/// A serial port under the test's control. Its error type is embedded-hal-nb's own
/// [`ErrorKind`].
#[derive(Clone, Debug, Default)]
pub struct ScriptedSerial {
    written: Vec<u8>,
    /// Where the next trigger is searched from in `written`.
    matched_to: usize,
    segments: VecDeque<Segment>,
    ready: VecDeque<ReadEvent>,
    /// (byte index, what happens when that byte is written).
    write_events: Vec<(usize, WriteEvent)>,
    flushes: usize,
}

impl ScriptedSerial {
    /// A port with an empty script: reads block, writes succeed.
    pub fn new() -> ScriptedSerial {
        ScriptedSerial::default()
    }

    /// Starts a segment whose events become readable once `trigger` has been written.
    pub fn after_write(&mut self, trigger: &[u8]) -> &mut Self {
        self.segments.push_back(Segment {
            trigger: Some(trigger.to_vec()),
            events: Vec::new(),
        });
        self
    }

    fn last(&mut self) -> &mut Segment {
        if self.segments.is_empty() {
            self.segments.push_back(Segment::default());
        }
        self.segments.back_mut().expect("just pushed")
    }

    /// Appends bytes to the current segment (readable at once if no trigger came before).
    pub fn bytes(&mut self, bytes: &[u8]) -> &mut Self {
        let seg = self.last();
        seg.events.extend(bytes.iter().map(|&b| ReadEvent::Byte(b)));
        self
    }

    /// Appends `n` reads that return `WouldBlock` (a pause in the reply).
    pub fn would_block(&mut self, n: usize) -> &mut Self {
        let seg = self.last();
        seg.events
            .extend(std::iter::repeat_n(ReadEvent::WouldBlock, n));
        self
    }

    /// Appends a read that fails with `kind`.
    pub fn read_error(&mut self, kind: ErrorKind) -> &mut Self {
        self.last().events.push(ReadEvent::Fail(kind));
        self
    }

    /// The write of byte number `index` (0-based, counting bytes accepted) fails once.
    pub fn fail_write_at(&mut self, index: usize, kind: ErrorKind) -> &mut Self {
        self.write_events.push((index, WriteEvent::Fail(kind)));
        self
    }

    /// The write of byte number `index` returns `WouldBlock` `n` times before it is accepted.
    pub fn block_write_at(&mut self, index: usize, n: usize) -> &mut Self {
        self.write_events.push((index, WriteEvent::WouldBlock(n)));
        self
    }

    /// Every byte written so far.
    pub fn written(&self) -> &[u8] {
        &self.written
    }

    /// How many times `flush` was called.
    pub fn flushes(&self) -> usize {
        self.flushes
    }

    /// Whether every scripted read has been consumed and every trigger seen.
    pub fn is_drained(&self) -> bool {
        self.segments.is_empty() && self.ready.is_empty()
    }

    /// Moves segments whose trigger has been written into the readable queue, in order.
    fn release(&mut self) {
        while let Some(seg) = self.segments.front() {
            match &seg.trigger {
                None => {}
                Some(t) if t.is_empty() => {}
                Some(t) => {
                    let hay = &self.written[self.matched_to..];
                    match hay.windows(t.len()).position(|w| w == t.as_slice()) {
                        Some(at) => self.matched_to += at + t.len(),
                        None => return,
                    }
                }
            }
            let seg = self.segments.pop_front().expect("front exists");
            self.ready.extend(seg.events);
        }
    }
}

impl ErrorType for ScriptedSerial {
    type Error = ErrorKind;
}

impl Read<u8> for ScriptedSerial {
    fn read(&mut self) -> nb::Result<u8, ErrorKind> {
        self.release();
        match self.ready.pop_front() {
            Some(ReadEvent::Byte(b)) => Ok(b),
            Some(ReadEvent::Fail(kind)) => Err(nb::Error::Other(kind)),
            Some(ReadEvent::WouldBlock) | None => Err(nb::Error::WouldBlock),
        }
    }
}

impl Write<u8> for ScriptedSerial {
    fn write(&mut self, word: u8) -> nb::Result<(), ErrorKind> {
        let index = self.written.len();
        if let Some(i) = self.write_events.iter().position(|(at, _)| *at == index) {
            match self.write_events[i].1 {
                WriteEvent::Fail(kind) => {
                    self.write_events.remove(i);
                    return Err(nb::Error::Other(kind));
                }
                WriteEvent::WouldBlock(0) => {
                    self.write_events.remove(i);
                }
                WriteEvent::WouldBlock(n) => {
                    self.write_events[i].1 = WriteEvent::WouldBlock(n - 1);
                    return Err(nb::Error::WouldBlock);
                }
            }
        }
        self.written.push(word);
        Ok(())
    }

    fn flush(&mut self) -> nb::Result<(), ErrorKind> {
        self.flushes += 1;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write_all(port: &mut ScriptedSerial, bytes: &[u8]) {
        for &b in bytes {
            port.write(b).unwrap();
        }
    }

    fn read_all(port: &mut ScriptedSerial) -> Vec<nb::Result<u8, ErrorKind>> {
        std::iter::from_fn(|| match port.read() {
            Err(nb::Error::WouldBlock) => None,
            r => Some(r),
        })
        .collect()
    }

    #[test]
    fn triggers_release_in_order() {
        let mut port = ScriptedSerial::new();
        port.bytes(b"x")
            .after_write(b"A\r")
            .bytes(b"1")
            .after_write(b"B\r")
            .bytes(b"2");
        assert_eq!(read_all(&mut port), vec![Ok(b'x')]);
        // B before A does not release B's bytes: the triggers match in order.
        write_all(&mut port, b"B\r");
        assert_eq!(read_all(&mut port), vec![]);
        write_all(&mut port, b"A\r");
        assert_eq!(read_all(&mut port), vec![Ok(b'1')]);
        write_all(&mut port, b"B\r");
        assert_eq!(read_all(&mut port), vec![Ok(b'2')]);
        assert!(port.is_drained());
        assert_eq!(port.written(), b"B\rA\rB\r");
    }

    #[test]
    fn pauses_errors_and_write_faults() {
        let mut port = ScriptedSerial::new();
        port.bytes(b"a")
            .would_block(1)
            .read_error(ErrorKind::Noise)
            .bytes(b"b");
        assert_eq!(port.read(), Ok(b'a'));
        assert_eq!(port.read(), Err(nb::Error::WouldBlock));
        assert_eq!(port.read(), Err(nb::Error::Other(ErrorKind::Noise)));
        assert_eq!(port.read(), Ok(b'b'));

        port.block_write_at(1, 2).fail_write_at(2, ErrorKind::Other);
        assert_eq!(port.write(b'0'), Ok(()));
        assert_eq!(port.write(b'1'), Err(nb::Error::WouldBlock));
        assert_eq!(port.write(b'1'), Err(nb::Error::WouldBlock));
        assert_eq!(port.write(b'1'), Ok(()));
        assert_eq!(port.write(b'2'), Err(nb::Error::Other(ErrorKind::Other)));
        assert_eq!(port.write(b'2'), Ok(()));
        assert_eq!(port.written(), b"012");
    }
}
