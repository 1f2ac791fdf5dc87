//! Reply lines from the controller: splitting the byte stream into lines, and parsing a line.
//!
//! The controller ends every line with `\r`. A line is one of
//!
//! - `+` — the command was accepted; `-` — it was rejected;
//! - `KEY=a:b:...` — a query's answer, one signed integer per channel (`S=120:-30`), or a
//!   single one (`FF=0`);
//! - an echo of a command (starts with `!`, `?`, `^` or `~`) while echo is on.
//!
//! Anything else is a [`ReplyError`]; nothing here panics, whatever the bytes.

use core::fmt;

/// Longest line kept, `\r` excluded; a longer one is [`ReplyError::Overlong`].
pub const MAX_LINE: usize = 32;

/// Most values in one `KEY=...` answer.
pub const MAX_VALUES: usize = 4;

/// Longest key (`MXRPM`).
pub const MAX_KEY: usize = 5;

/// Collects received bytes into one line.
///
/// `\r` ends a line; empty lines and a `\n` at the start of a line (as after `\r\n`) are
/// skipped. Bytes past [`MAX_LINE`] are dropped and the line reports
/// [`ReplyError::Overlong`].
#[derive(Clone, Debug, Default)]
pub struct LineBuffer {
    buf: [u8; MAX_LINE],
    len: usize,
    overlong: bool,
}

/// The bytes received so far, and whether the line overflowed.
#[cfg(feature = "defmt")]
impl defmt::Format for LineBuffer {
    fn format(&self, f: defmt::Formatter<'_>) {
        defmt::write!(
            f,
            "line {=[u8]:a} (overlong: {=bool})",
            &self.buf[..self.len],
            self.overlong
        );
    }
}

impl LineBuffer {
    /// An empty buffer.
    pub const fn new() -> LineBuffer {
        LineBuffer {
            buf: [0; MAX_LINE],
            len: 0,
            overlong: false,
        }
    }

    /// Adds one byte; `true` when it completed a non-empty line, which [`LineBuffer::line`]
    /// then returns until [`LineBuffer::clear`].
    pub fn push(&mut self, byte: u8) -> bool {
        match byte {
            b'\r' => !self.is_empty(),
            b'\n' if self.is_empty() => false,
            _ => {
                match self.buf.get_mut(self.len) {
                    Some(slot) => {
                        *slot = byte;
                        self.len += 1;
                    }
                    None => self.overlong = true,
                }
                false
            }
        }
    }

    /// The line so far (the completed line after [`LineBuffer::push`] returned `true`).
    pub fn line(&self) -> Result<&[u8], ReplyError> {
        if self.overlong {
            Err(ReplyError::Overlong)
        } else {
            Ok(&self.buf[..self.len])
        }
    }

    /// Whether no byte of a line has arrived.
    pub fn is_empty(&self) -> bool {
        self.len == 0 && !self.overlong
    }

    /// Forgets the line.
    pub fn clear(&mut self) {
        self.len = 0;
        self.overlong = false;
    }
}

/// What a line says.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Reply {
    /// `+`: the command was accepted.
    Accepted,
    /// `-`: the command was rejected.
    Rejected,
    /// An echoed command (the line starts with `!`, `?`, `^` or `~`).
    Echo,
    /// `KEY=a:b:...`.
    Values(Values),
}

/// The answer to a query: a key and one to [`MAX_VALUES`] signed integers.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Values {
    key: [u8; MAX_KEY],
    key_len: usize,
    values: [i32; MAX_VALUES],
    len: usize,
}

impl Values {
    /// The key, e.g. `"S"` (upper-case ASCII letters).
    pub fn key(&self) -> &str {
        core::str::from_utf8(&self.key[..self.key_len]).unwrap_or("")
    }

    /// The values in the order sent (channel 1 first).
    pub fn values(&self) -> &[i32] {
        &self.values[..self.len]
    }
}

/// Why a line could not be understood.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum ReplyError {
    /// Longer than [`MAX_LINE`] bytes.
    Overlong,
    /// Neither `+`, `-`, an echo nor `KEY=...` (stray bytes, noise).
    Unrecognised,
    /// The part before `=` is not 1 to [`MAX_KEY`] upper-case letters.
    BadKey,
    /// A value is missing: `S=` or `S=120:` (a cut-off answer).
    MissingValue,
    /// A value is not a decimal integer in `i32` range.
    BadNumber,
    /// More than [`MAX_VALUES`] values.
    TooManyValues,
}

impl fmt::Display for ReplyError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            ReplyError::Overlong => "reply line too long",
            ReplyError::Unrecognised => "unrecognised reply",
            ReplyError::BadKey => "bad key before '='",
            ReplyError::MissingValue => "reply is missing a value",
            ReplyError::BadNumber => "reply value is not an integer",
            ReplyError::TooManyValues => "reply has too many values",
        })
    }
}

impl core::error::Error for ReplyError {}

/// Parses one line (without its `\r`).
pub fn parse_line(line: &[u8]) -> Result<Reply, ReplyError> {
    match line {
        b"+" => return Ok(Reply::Accepted),
        b"-" => return Ok(Reply::Rejected),
        [b'!' | b'?' | b'^' | b'~', ..] => return Ok(Reply::Echo),
        _ => {}
    }
    let eq = line
        .iter()
        .position(|&b| b == b'=')
        .ok_or(ReplyError::Unrecognised)?;
    let (key, rest) = (&line[..eq], &line[eq + 1..]);
    if key.is_empty() || key.len() > MAX_KEY || !key.iter().all(u8::is_ascii_uppercase) {
        return Err(ReplyError::BadKey);
    }
    let mut out = Values {
        key: [0; MAX_KEY],
        key_len: key.len(),
        values: [0; MAX_VALUES],
        len: 0,
    };
    out.key[..key.len()].copy_from_slice(key);
    for field in rest.split(|&b| b == b':') {
        let slot = out
            .values
            .get_mut(out.len)
            .ok_or(ReplyError::TooManyValues)?;
        *slot = parse_int(field)?;
        out.len += 1;
    }
    Ok(Reply::Values(out))
}

/// A decimal `i32` with an optional sign.
fn parse_int(field: &[u8]) -> Result<i32, ReplyError> {
    let (negative, digits) = match field {
        [b'-', rest @ ..] => (true, rest),
        [b'+', rest @ ..] => (false, rest),
        _ => (false, field),
    };
    if digits.is_empty() {
        return Err(ReplyError::MissingValue);
    }
    let mut n: i64 = 0;
    for &d in digits {
        if !d.is_ascii_digit() {
            return Err(ReplyError::BadNumber);
        }
        n = n * 10 + i64::from(d - b'0');
        if n > i64::from(i32::MAX) + 1 {
            return Err(ReplyError::BadNumber);
        }
    }
    let n = if negative { -n } else { n };
    i32::try_from(n).map_err(|_| ReplyError::BadNumber)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn values(line: &[u8]) -> (heapless::String<8>, heapless::Vec<i32, MAX_VALUES>) {
        match parse_line(line) {
            Ok(Reply::Values(v)) => (
                heapless::String::try_from(v.key()).unwrap(),
                heapless::Vec::from_slice(v.values()).unwrap(),
            ),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn acks_echo_and_values() {
        assert_eq!(parse_line(b"+"), Ok(Reply::Accepted));
        assert_eq!(parse_line(b"-"), Ok(Reply::Rejected));
        assert_eq!(parse_line(b"!S 1 100"), Ok(Reply::Echo));
        assert_eq!(parse_line(b"~MXRPM"), Ok(Reply::Echo));
        let (k, v) = values(b"S=120:-30");
        assert_eq!((k.as_str(), v.as_slice()), ("S", &[120, -30][..]));
        let (k, v) = values(b"FF=0");
        assert_eq!((k.as_str(), v.as_slice()), ("FF", &[0][..]));
        let (k, v) = values(b"MXRPM=3000:3000");
        assert_eq!((k.as_str(), v.as_slice()), ("MXRPM", &[3000, 3000][..]));
        let (_, v) = values(b"X=-2147483648:2147483647");
        assert_eq!(v.as_slice(), &[i32::MIN, i32::MAX]);
    }

    #[test]
    fn malformed_lines() {
        let cases: [(&[u8], ReplyError); 12] = [
            (b"++", ReplyError::Unrecognised),
            (b"xx+", ReplyError::Unrecognised),
            (b"\x00\xff", ReplyError::Unrecognised),
            (b"=1", ReplyError::BadKey),
            (b"s=1", ReplyError::BadKey),
            (b"TOOLONG=1", ReplyError::BadKey),
            (b"S=", ReplyError::MissingValue),
            (b"S=120:", ReplyError::MissingValue),
            (b"S=1-2", ReplyError::BadNumber),
            (b"S=2147483648", ReplyError::BadNumber),
            (b"S=99999999999999999999", ReplyError::BadNumber),
            (b"S=1:2:3:4:5", ReplyError::TooManyValues),
        ];
        for (line, err) in cases {
            assert_eq!(parse_line(line), Err(err), "{:?}", line);
        }
    }

    #[test]
    fn line_buffer() {
        let mut buf = LineBuffer::new();
        let done: heapless::Vec<bool, 8> = b"\r\nS=1\r".iter().map(|&b| buf.push(b)).collect();
        assert_eq!(done.as_slice(), &[false, false, false, false, false, true]);
        assert_eq!(buf.line(), Ok(&b"S=1"[..]));
        buf.clear();
        assert!(buf.is_empty());
        for _ in 0..MAX_LINE + 5 {
            assert!(!buf.push(b'9'));
        }
        assert!(buf.push(b'\r'));
        assert_eq!(buf.line(), Err(ReplyError::Overlong));
    }
}
