//! The bounds of every numeric option, checked as the command line is parsed, before anything
//! is read, allocated or created.
//!
//! Each option names its parser here (`#[arg(value_parser = bounds::count(1, 100_000))]`), so
//! a value out of range is one error line naming the option, the value and the range, in clap's
//! words: ``error: invalid value '0' for '--epochs <EPOCHS>': 0 is not in 1..=100000``. The
//! bounds are documented in `docs/cli.md`; they are generous for real use and keep every run's
//! effort and memory bounded.

/// A clap value parser: `&str` to `T`, or the reason.
pub trait Parser<T>: Fn(&str) -> Result<T, String> + Clone + Send + Sync + 'static {}
impl<T, F: Fn(&str) -> Result<T, String> + Clone + Send + Sync + 'static> Parser<T> for F {}

/// A whole number in `lo..=hi`.
pub fn count<T>(lo: u64, hi: u64) -> impl Parser<T>
where
    T: TryFrom<u64>,
{
    move |s: &str| {
        let n: u64 = s
            .trim()
            .parse()
            .map_err(|_| format!("`{s}` is not a whole number in {lo}..={hi}"))?;
        if !(lo..=hi).contains(&n) {
            return Err(format!("{n} is not in {lo}..={hi}"));
        }
        T::try_from(n).map_err(|_| format!("{n} is too large for this machine"))
    }
}

/// `f32` or `f64`.
pub trait Real: std::str::FromStr + PartialOrd + Copy + std::fmt::Display {
    /// Neither NaN nor infinite.
    fn finite(self) -> bool;
}

impl Real for f32 {
    fn finite(self) -> bool {
        self.is_finite()
    }
}

impl Real for f64 {
    fn finite(self) -> bool {
        self.is_finite()
    }
}

/// A finite number accepted by `ok`, described as `range` in the error.
fn number<T: Real>(s: &str, range: &str, ok: impl Fn(T) -> bool) -> Result<T, String> {
    let x: T = s
        .trim()
        .parse()
        .map_err(|_| format!("`{s}` is not a number in {range}"))?;
    if !(x.finite() && ok(x)) {
        return Err(format!("{x} is not in {range}"));
    }
    Ok(x)
}

/// A finite real in `lo..=hi`.
pub fn real(lo: f32, hi: f32) -> impl Parser<f32> {
    move |s: &str| number(s, &format!("{lo}..={hi}"), |x| lo <= x && x <= hi)
}

/// A finite real above 0 and at most `hi`.
pub fn positive(hi: f32) -> impl Parser<f32> {
    move |s: &str| number(s, &format!("(0, {hi}]"), |x| 0.0 < x && x <= hi)
}

/// [`positive`] for an `f64` option.
pub fn positive64(hi: f64) -> impl Parser<f64> {
    move |s: &str| number(s, &format!("(0, {hi}]"), |x| 0.0 < x && x <= hi)
}

/// A fraction strictly between 0 and 1.
pub fn open64() -> impl Parser<f64> {
    |s: &str| number(s, "(0, 1)", |x: f64| 0.0 < x && x < 1.0)
}

/// A Gaussian blur kernel size: 1 (none), 3, 5 or 7.
pub fn blur(s: &str) -> Result<usize, String> {
    match s.trim().parse::<usize>() {
        Ok(k @ (1 | 3 | 5 | 7)) => Ok(k),
        _ => Err(format!("`{s}` is not one of 1, 3, 5, 7")),
    }
}

/// A text option checked by `check` (which gives the reason), kept as text.
pub fn checked<T: 'static>(check: fn(&str) -> anyhow::Result<T>) -> impl Parser<String> {
    move |s: &str| check(s).map(|_| s.to_owned()).map_err(|e| format!("{e:#}"))
}

/// A text option parsed by `parse` into its value (the error gives the reason).
pub fn parsed<T: Clone + Send + Sync + 'static>(
    parse: fn(&str) -> anyhow::Result<T>,
) -> impl Parser<T> {
    move |s: &str| parse(s).map_err(|e| format!("{e:#}"))
}

/// Largest simulated run (s): a day.
pub const MAX_SIM_SECONDS: f32 = 86_400.0;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_and_reals_keep_to_their_ranges() {
        let c = count::<u32>(1, 10);
        assert_eq!(c("10"), Ok(10));
        for bad in ["0", "11", "-1", "x", "", "18446744073709551616"] {
            assert!(c(bad).is_err(), "{bad}");
        }
        let big = count::<u8>(0, 1000);
        assert_eq!(big("300"), Err("300 is too large for this machine".into()));
        let r = real(0.0, 1.0);
        assert_eq!(r("0"), Ok(0.0));
        assert_eq!(r(" 1 "), Ok(1.0));
        for bad in ["nan", "inf", "-inf", "1.01", "-0.1", "x"] {
            assert!(r(bad).is_err(), "{bad}");
        }
        let p = positive(5.0);
        assert!(p("0").is_err() && p("5").is_ok() && p("5.1").is_err() && p("nan").is_err());
    }
}
