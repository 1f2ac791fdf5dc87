//! End to end over a pseudo-terminal: the real `Roboteq` driver on a real `SerialDevice` (the
//! pty slave), talking to the `Emulator` running on the pty master in a thread.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant as StdInstant};

use trajguide_core::hal::{Instant, WheelSpeeds};
use trajguide_core::roboteq::{
    Channel, Command, Config, Error, FaultFlags, Query, Response, Roboteq,
};
use trajguide_hal_linux::serial::{SerialConfig, SerialDevice, SerialError, SerialErrorKind};
use trajguide_hal_mock::emulator::{self, Emulator, EmulatorThread};

/// A pty: the master, non-blocking, for the emulator; the slave's path for the port.
fn pty() -> (File, PathBuf) {
    trajguide_hal_mock::pty::open().expect("open a pty")
}

fn emulate() -> (EmulatorThread<File>, PathBuf) {
    let (master, path) = pty();
    (emulator::spawn(Emulator::new(), master), path)
}

/// The driver's clock: microseconds since `start`.
fn now(start: StdInstant) -> Instant {
    Instant(start.elapsed().as_micros() as u64)
}

type Driver = Roboteq<SerialDevice>;
type DriverError = Error<SerialError>;

fn driver(path: &Path, serial: SerialConfig) -> Driver {
    let port = SerialDevice::open(path, serial).expect("open pty slave");
    let mut config = Config::default();
    // The machine is busy; the emulator thread may be slow to be scheduled.
    config.reply_timeout_ms = 2000;
    Roboteq::new(port, config)
}

/// Polls until every outstanding reply is in; each exchange's result, in order.
fn complete(driver: &mut Driver, start: StdInstant) -> Vec<Result<Response, DriverError>> {
    let mut results = Vec::new();
    let give_up = StdInstant::now() + Duration::from_secs(10);
    while !driver.is_idle() {
        assert!(StdInstant::now() < give_up, "driver hung");
        match driver.poll(now(start)) {
            Ok(r) => results.push(Ok(r)),
            Err(nb::Error::Other(e)) => results.push(Err(e)),
            Err(nb::Error::WouldBlock) => std::thread::sleep(Duration::from_micros(200)),
        }
    }
    results
}

fn ask(driver: &mut Driver, query: Query, start: StdInstant) -> Result<Response, DriverError> {
    driver.query(query, now(start)).expect("queue query");
    let mut results = complete(driver, start);
    assert_eq!(results.len(), 1, "{results:?}");
    results.remove(0)
}

fn setup(driver: &mut Driver, start: StdInstant) {
    driver.setup(now(start)).expect("queue setup");
    let results = complete(driver, start);
    assert_eq!(
        results,
        [
            Ok(Response::Accepted(Command::EchoOff)),
            Ok(Response::Accepted(Command::Watchdog { ms: 500 })),
        ]
    );
}

#[test]
fn driver_runs_the_emulated_controller_over_a_pty() {
    let (emu, path) = emulate();
    let start = StdInstant::now();
    let mut driver = driver(&path, SerialConfig::default());

    // Echo is on at first; the driver skips the echo of `^ECHOF 1` and sees its `+`.
    assert!(emu.with(|e| e.echo()));
    setup(&mut driver, start);
    assert!(!emu.with(|e| e.echo()));
    assert_eq!(emu.with(|e| e.watchdog_ms()), 500);

    // Left is channel 1 by default.
    let speeds = WheelSpeeds {
        left_rpm: 120.0,
        right_rpm: -40.0,
    };
    driver.queue_wheels(speeds, now(start)).expect("queue");
    let results = complete(&mut driver, start);
    assert_eq!(
        results,
        [
            Ok(Response::Accepted(Command::Speed {
                channel: Channel::One,
                rpm: 120
            })),
            Ok(Response::Accepted(Command::Speed {
                channel: Channel::Two,
                rpm: -40
            })),
        ]
    );
    assert_eq!(emu.with(|e| e.speeds()), [120, -40]);

    // Queries return the emulator's values.
    assert_eq!(
        ask(&mut driver, Query::Speeds, start),
        Ok(Response::Speeds(speeds))
    );
    emu.with(|e| e.set_faults(FaultFlags::OVERHEAT.bits().into()));
    assert_eq!(
        ask(&mut driver, Query::Faults, start),
        Ok(Response::Faults(FaultFlags::OVERHEAT))
    );
    assert_eq!(driver.telemetry().faults, Some(FaultFlags::OVERHEAT));
    emu.with(|e| e.set_faults(0));

    // Noise on the line before a reply is a typed error, and the next exchange works.
    emu.with(|e| e.inject_noise(b"\x01#z"));
    match ask(&mut driver, Query::Volts, start) {
        Err(Error::Reply(Command::Query(Query::Volts), _)) => {}
        other => panic!("expected a reply error, got {other:?}"),
    }
    assert!(matches!(
        ask(&mut driver, Query::Volts, start),
        Ok(Response::Volts(_))
    ));

    // A command the controller rejects (the watchdog period is at most 65000 ms).
    let too_long = Command::Watchdog { ms: 65535 };
    driver.send(too_long, now(start)).expect("queue");
    assert_eq!(
        complete(&mut driver, start),
        [Err(Error::Rejected(too_long))]
    );
    assert_eq!(emu.with(|e| e.garbage_lines()), 1);

    // The commands stop: the controller's watchdog stops the motors.
    emu.with(|e| e.tick(Instant::from_millis(400)));
    assert_eq!(emu.with(|e| e.speeds()), [120, -40]);
    emu.with(|e| e.tick(Instant::from_millis(600)));
    assert_eq!(emu.with(|e| e.speeds()), [0, 0]);
    assert_eq!(
        ask(&mut driver, Query::Speeds, start),
        Ok(Response::Speeds(WheelSpeeds {
            left_rpm: 0.0,
            right_rpm: 0.0
        }))
    );

    emu.stop().expect("emulator ran cleanly");
}

#[test]
fn lost_port_is_reported_and_reconnects_when_the_path_returns() {
    let dir = std::env::temp_dir().join(format!("trajguide-serial-pty-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    let link = dir.join("ttyACM0");

    let (emu, slave) = emulate();
    std::os::unix::fs::symlink(&slave, &link).expect("symlink");
    let start = StdInstant::now();
    let mut serial = SerialConfig::default();
    serial.reconnect_min = Duration::from_millis(10);
    serial.reconnect_max = Duration::from_millis(40);
    let mut driver = driver(&link, serial);
    setup(&mut driver, start);

    // The device goes away mid-run (the master closes: a hang-up on the slave).
    drop(emu.stop().expect("emulator ran cleanly"));
    let queued = driver.query(Query::Speeds, now(start));
    let error = match queued {
        Err(e) => e,
        Ok(()) => {
            let results = complete(&mut driver, start);
            assert_eq!(results.len(), 1, "{results:?}");
            results
                .into_iter()
                .next()
                .and_then(Result::err)
                .expect("an error")
        }
    };
    // The driver may drop the error of the read that saw the hang-up (it was discarding stray
    // input); then the next write finds the port closed, and says why.
    match error {
        Error::Serial(e) => {
            assert!(
                matches!(
                    e.kind(),
                    SerialErrorKind::Lost | SerialErrorKind::Io | SerialErrorKind::Closed
                ),
                "{e}"
            );
            assert_eq!(e.path(), link);
        }
        other => panic!("expected a serial error, got {other:?}"),
    }
    assert!(!driver.serial().is_connected());
    let lost = driver.serial().last_error().expect("why the port closed");
    assert!(
        matches!(lost.kind(), SerialErrorKind::Lost | SerialErrorKind::Io),
        "{lost}"
    );

    // Nothing at the path yet: attempts fail, typed, without blocking.
    std::fs::remove_file(&link).expect("unlink");
    let t = StdInstant::now();
    match driver.setup(now(start)) {
        Err(Error::Serial(e)) => assert!(
            matches!(e.kind(), SerialErrorKind::Closed | SerialErrorKind::Open),
            "{e}"
        ),
        other => panic!("expected a serial error, got {other:?}"),
    }
    assert!(t.elapsed() < Duration::from_millis(500));

    // The device returns at the same path: the next attempt after the backoff reopens it.
    let (emu, slave) = emulate();
    std::os::unix::fs::symlink(&slave, &link).expect("symlink");
    let give_up = StdInstant::now() + Duration::from_secs(10);
    loop {
        assert!(StdInstant::now() < give_up, "never reconnected");
        match driver.setup(now(start)) {
            Ok(()) => break,
            Err(Error::Serial(e)) => assert!(
                matches!(e.kind(), SerialErrorKind::Closed | SerialErrorKind::Open),
                "{e}"
            ),
            Err(other) => panic!("unexpected {other:?}"),
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    assert_eq!(driver.serial().reconnects(), 1);
    let results = complete(&mut driver, start);
    assert!(results.iter().all(Result::is_ok), "{results:?}");
    assert!(!emu.with(|e| e.echo()));

    driver
        .queue_wheels(
            WheelSpeeds {
                left_rpm: -30.0,
                right_rpm: 60.0,
            },
            now(start),
        )
        .expect("queue");
    assert!(complete(&mut driver, start).iter().all(Result::is_ok));
    assert_eq!(emu.with(|e| e.speeds()), [-30, 60]);

    drop(emu.stop().expect("emulator ran cleanly"));
    let _ = std::fs::remove_dir_all(&dir);
}
