//! A pseudo-terminal pair: the master end for an emulated device, the slave's path for the
//! code under test to open as a serial port.

use std::ffi::OsStr;
use std::fs::File;
use std::io;
use std::os::unix::ffi::OsStrExt;
use std::path::PathBuf;

use rustix::fs::{OFlags, fcntl_getfl, fcntl_setfl};
use rustix::pty::{OpenptFlags, grantpt, openpt, ptsname, unlockpt};

/// A new pty: the master, non-blocking, and the slave's path (`/dev/pts/N`). Dropping the
/// master closes the line: the slave's reads then fail, as when a USB serial device is
/// unplugged.
pub fn open() -> io::Result<(File, PathBuf)> {
    let master = openpt(OpenptFlags::RDWR | OpenptFlags::NOCTTY | OpenptFlags::CLOEXEC)?;
    grantpt(&master)?;
    unlockpt(&master)?;
    let name = ptsname(&master, Vec::new())?;
    let flags = fcntl_getfl(&master)?;
    fcntl_setfl(&master, flags | OFlags::NONBLOCK)?;
    let path = PathBuf::from(OsStr::from_bytes(name.as_bytes()));
    Ok((File::from(master), path))
}
