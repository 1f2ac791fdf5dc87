//! Typed answers to queries, per wheel side where the answer is per channel.

use core::fmt;

use super::command::{Command, Query};
use super::reply::{MAX_VALUES, Values};
use super::{Config, Side};
use crate::hal::WheelSpeeds;

/// The controller's fault flags (`?FF`), one bit each.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct FaultFlags(u8);

impl FaultFlags {
    /// 1: overheat.
    pub const OVERHEAT: FaultFlags = FaultFlags(1);
    /// 2: overvoltage.
    pub const OVERVOLTAGE: FaultFlags = FaultFlags(2);
    /// 4: undervoltage.
    pub const UNDERVOLTAGE: FaultFlags = FaultFlags(4);
    /// 8: short circuit.
    pub const SHORT: FaultFlags = FaultFlags(8);
    /// 16: emergency stop.
    pub const EMERGENCY_STOP: FaultFlags = FaultFlags(16);
    /// 32: sensor fault (e.g. encoder).
    pub const SENSOR: FaultFlags = FaultFlags(32);
    /// 64: MOSFET failure.
    pub const MOSFET: FaultFlags = FaultFlags(64);
    /// 128: the default configuration was loaded at start-up (the stored one was lost).
    pub const DEFAULT_CONFIG: FaultFlags = FaultFlags(128);

    const NAMES: [(FaultFlags, &'static str); 8] = [
        (FaultFlags::OVERHEAT, "overheat"),
        (FaultFlags::OVERVOLTAGE, "overvoltage"),
        (FaultFlags::UNDERVOLTAGE, "undervoltage"),
        (FaultFlags::SHORT, "short circuit"),
        (FaultFlags::EMERGENCY_STOP, "emergency stop"),
        (FaultFlags::SENSOR, "sensor fault"),
        (FaultFlags::MOSFET, "MOSFET failure"),
        (FaultFlags::DEFAULT_CONFIG, "default configuration loaded"),
    ];

    /// No fault.
    pub const NONE: FaultFlags = FaultFlags(0);

    /// From the bits the controller sent (all eight bits are defined).
    pub const fn from_bits(bits: u8) -> FaultFlags {
        FaultFlags(bits)
    }

    /// The bits.
    pub const fn bits(self) -> u8 {
        self.0
    }

    /// Whether every flag of `other` is set.
    pub const fn contains(self, other: FaultFlags) -> bool {
        self.0 & other.0 == other.0
    }

    /// Whether no flag is set.
    pub const fn is_empty(self) -> bool {
        self.0 == 0
    }

    /// The flags of both.
    pub const fn union(self, other: FaultFlags) -> FaultFlags {
        FaultFlags(self.0 | other.0)
    }
}

impl fmt::Display for FaultFlags {
    /// The set flags' names, comma-separated, or `no fault`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.is_empty() {
            return f.write_str("no fault");
        }
        let mut first = true;
        for (flag, name) in FaultFlags::NAMES {
            if self.contains(flag) {
                if !first {
                    f.write_str(", ")?;
                }
                f.write_str(name)?;
                first = false;
            }
        }
        Ok(())
    }
}

/// Motor current per wheel, amps, signed as the controller reports it (not inverted).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct MotorAmps {
    /// Left motor, A.
    pub left: f32,
    /// Right motor, A.
    pub right: f32,
}

/// Supply voltages from `?V`, volts.
///
/// The controller answers three values, `V=internal:battery:5V` — the first two in volts x10,
/// the third in millivolts — and some models only the first two. All are converted to volts.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Voltages {
    /// The controller's internal (driver) supply, V.
    pub internal: f32,
    /// The battery (motor supply), V.
    pub battery: f32,
    /// The 5 V output, V, when reported.
    pub five_volt: Option<f32>,
}

/// Temperatures from `?T`, °C, in the controller's order.
///
/// Current firmware reports the MCU first, then one value per channel (`T=31:28:29`); older
/// models report only the heatsinks. The values are passed on as sent.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Temperatures {
    celsius: [i32; MAX_VALUES],
    len: usize,
}

impl Temperatures {
    /// The temperatures, °C.
    pub fn celsius(&self) -> &[i32] {
        &self.celsius[..self.len]
    }
}

/// The controller's maximum RPM per wheel (`~MXRPM`): 1000 in `!G` / `!M` means this speed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct MaxRpm {
    /// Left wheel's channel, RPM.
    pub left: u16,
    /// Right wheel's channel, RPM.
    pub right: u16,
}

/// One completed exchange.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Response {
    /// The controller answered `+` to this command.
    Accepted(Command),
    /// `?S`: encoder speeds per wheel, RPM, with the configured inversion undone, so they
    /// compare directly with what [`Roboteq::queue_wheels`](super::Roboteq::queue_wheels)
    /// asked.
    Speeds(WheelSpeeds),
    /// `?A`.
    MotorAmps(MotorAmps),
    /// `?V`.
    Volts(Voltages),
    /// `?T`.
    Temperatures(Temperatures),
    /// `?FF`.
    Faults(FaultFlags),
    /// `~MXRPM`; the driver also takes it into its [`Config::max_rpm`].
    MaxRpm(MaxRpm),
    /// `~RWD`, ms: the answer that ends a resynchronisation.
    Watchdog(u16),
}

/// The latest answer to each query, kept by the driver as replies complete.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Telemetry {
    /// Latest `?S`.
    pub speeds: Option<WheelSpeeds>,
    /// Latest `?A`.
    pub motor_amps: Option<MotorAmps>,
    /// Latest `?V`.
    pub volts: Option<Voltages>,
    /// Latest `?T`.
    pub temperatures: Option<Temperatures>,
    /// Latest `?FF`.
    pub faults: Option<FaultFlags>,
}

impl Telemetry {
    pub(super) fn record(&mut self, response: &Response) {
        match *response {
            Response::Speeds(s) => self.speeds = Some(s),
            Response::MotorAmps(a) => self.motor_amps = Some(a),
            Response::Volts(v) => self.volts = Some(v),
            Response::Temperatures(t) => self.temperatures = Some(t),
            Response::Faults(f) => self.faults = Some(f),
            Response::Accepted(_) | Response::MaxRpm(_) | Response::Watchdog(_) => {}
        }
    }
}

/// Decodes the answer to `query`; `None` if the key, the number of values or a value's range
/// does not fit the query.
pub(super) fn decode(query: Query, values: &Values, config: &Config) -> Option<Response> {
    if values.key() != query.key() {
        return None;
    }
    let v = values.values();
    // (left, right) from a per-channel pair.
    let sides = |v: &[i32]| -> Option<(i32, i32)> {
        match v {
            [a, b] => Some(match config.left_channel.number() {
                1 => (*a, *b),
                _ => (*b, *a),
            }),
            _ => None,
        }
    };
    Some(match query {
        Query::Speeds => {
            let (l, r) = sides(v)?;
            Response::Speeds(WheelSpeeds {
                left_rpm: config.undo_inversion(Side::Left, l) as f32,
                right_rpm: config.undo_inversion(Side::Right, r) as f32,
            })
        }
        Query::MotorAmps => {
            let (l, r) = sides(v)?;
            Response::MotorAmps(MotorAmps {
                left: l as f32 / 10.0,
                right: r as f32 / 10.0,
            })
        }
        Query::Volts => {
            let (internal, battery, five_volt) = match *v {
                [i, b] => (i, b, None),
                [i, b, f] => (i, b, Some(f as f32 / 1000.0)),
                _ => return None,
            };
            Response::Volts(Voltages {
                internal: internal as f32 / 10.0,
                battery: battery as f32 / 10.0,
                five_volt,
            })
        }
        Query::Temperatures => {
            let mut t = Temperatures::default();
            t.celsius[..v.len()].copy_from_slice(v);
            t.len = v.len();
            Response::Temperatures(t)
        }
        Query::Faults => match *v {
            [bits] => Response::Faults(FaultFlags::from_bits(u8::try_from(bits).ok()?)),
            _ => return None,
        },
        Query::MaxRpm => {
            let (l, r) = sides(v)?;
            let rpm = |x: i32| u16::try_from(x).ok().filter(|&x| x > 0);
            Response::MaxRpm(MaxRpm {
                left: rpm(l)?,
                right: rpm(r)?,
            })
        }
        Query::Watchdog => match *v {
            [ms] => Response::Watchdog(u16::try_from(ms).ok()?),
            _ => return None,
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fault_flags() {
        let f = FaultFlags::from_bits(8 | 16);
        assert!(f.contains(FaultFlags::SHORT) && f.contains(FaultFlags::EMERGENCY_STOP));
        assert!(!f.contains(FaultFlags::OVERHEAT) && !f.is_empty());
        assert_eq!(f, FaultFlags::SHORT.union(FaultFlags::EMERGENCY_STOP));
        assert_eq!(format!("{f}"), "short circuit, emergency stop");
        assert_eq!(format!("{}", FaultFlags::NONE), "no fault");
        let all: u8 = FaultFlags::NAMES.iter().map(|(f, _)| f.bits()).sum();
        assert_eq!(all, 255);
    }
}
