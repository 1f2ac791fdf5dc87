//! Finding the D415's colour node through sysfs, and checking a device file is a usable
//! capture device before it is opened for streaming.

use std::io;
use std::path::{Path, PathBuf};

use rustix::io::Errno;

use super::error::{V4l2Error, ioctl_error};
use super::sys::{self, Device};
use super::{HEIGHT, WIDTH, sysfs};

/// Opens `path` if it is a character device that answers `VIDIOC_QUERYCAP` as a streaming video
/// capture device.
pub(super) fn open_capture(path: &Path) -> Result<(Device, sys::Caps), V4l2Error> {
    use std::os::unix::fs::FileTypeExt;
    let meta = match std::fs::metadata(path) {
        Ok(m) => m,
        Err(e) if e.kind() == io::ErrorKind::NotFound => {
            return Err(V4l2Error::Missing(path.to_owned()));
        }
        Err(error) => {
            return Err(V4l2Error::Open {
                path: path.to_owned(),
                error,
            });
        }
    };
    let kind = meta.file_type();
    if !kind.is_char_device() {
        let what = if kind.is_dir() {
            "a directory"
        } else if kind.is_file() {
            "a regular file"
        } else {
            "not a character device"
        };
        return Err(V4l2Error::NotV4l2 {
            path: path.to_owned(),
            why: what.to_owned(),
        });
    }
    let device = Device::open(path).map_err(|e| match e {
        Errno::NOENT => V4l2Error::Missing(path.to_owned()),
        Errno::NODEV | Errno::NXIO => V4l2Error::Disconnected {
            path: path.to_owned(),
        },
        e => V4l2Error::Open {
            path: path.to_owned(),
            error: e.into(),
        },
    })?;
    let caps = device.capabilities().map_err(|e| match e {
        Errno::NOTTY | Errno::INVAL => V4l2Error::NotV4l2 {
            path: path.to_owned(),
            why: format!("VIDIOC_QUERYCAP: {}", io::Error::from(e)),
        },
        e => ioctl_error(path, "query its capabilities (VIDIOC_QUERYCAP)", e),
    })?;
    let needed = sys::CAP_VIDEO_CAPTURE | sys::CAP_STREAMING;
    if caps.caps & needed != needed {
        return Err(V4l2Error::NotCapture {
            path: path.to_owned(),
            card: caps.card,
            caps: caps.caps,
        });
    }
    Ok((device, caps))
}

/// Checks, changing nothing on the device, that `path` is a streaming video capture device that
/// offers YUYV at 640x480 (`VIDIOC_QUERYCAP`, `VIDIOC_ENUM_FMT`, `VIDIOC_ENUM_FRAMESIZES`).
pub fn probe(path: &Path) -> Result<(), V4l2Error> {
    let (device, caps) = open_capture(path)?;
    let formats = device
        .capture_formats()
        .map_err(|e| ioctl_error(path, "list its formats (VIDIOC_ENUM_FMT)", e))?;
    let sizes = if formats.contains(&sys::PIX_FMT_YUYV) {
        device
            .frame_sizes(sys::PIX_FMT_YUYV)
            .map_err(|e| ioctl_error(path, "list its frame sizes (VIDIOC_ENUM_FRAMESIZES)", e))?
    } else {
        Vec::new()
    };
    if sizes.iter().any(|s| s.contains(WIDTH, HEIGHT)) {
        Ok(())
    } else {
        Err(V4l2Error::NoYuyv640x480 {
            path: path.to_owned(),
            card: caps.card,
        })
    }
}

/// The D415 colour camera's device file: of the nodes that sysfs (under `sysfs`, normally
/// `/sys`) places on a D415's USB interface 3 ([`sysfs::d415_colour_nodes`]), the
/// lowest-numbered whose device file in `dev` (normally `/dev`) passes [`probe`].
///
/// Errors: [`V4l2Error::NoVideoDevices`], [`V4l2Error::NoD415`] (listing the nodes found), or
/// [`V4l2Error::D415Unusable`] (with each node's reason).
pub fn find_d415(sysfs: &Path, dev: &Path) -> Result<PathBuf, V4l2Error> {
    find_d415_with(sysfs, dev, probe)
}

fn find_d415_with(
    sysfs: &Path,
    dev: &Path,
    mut probe: impl FnMut(&Path) -> Result<(), V4l2Error>,
) -> Result<PathBuf, V4l2Error> {
    let mut tried = Vec::new();
    for node in sysfs::d415_colour_nodes(sysfs)? {
        let path = node.path(dev);
        match probe(&path) {
            Ok(()) => return Ok(path),
            Err(e) => tried.push(e),
        }
    }
    Err(V4l2Error::D415Unusable { tried })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_sizes_match_discrete_and_stepwise_ranges() {
        use sys::FrameSize;
        assert!(FrameSize::Discrete(640, 480).contains(640, 480));
        assert!(!FrameSize::Discrete(1280, 720).contains(640, 480));
        assert!(FrameSize::Range([16, 1920, 16], [16, 1080, 16]).contains(640, 480));
        assert!(!FrameSize::Range([16, 1920, 16], [16, 1080, 7]).contains(640, 480));
        assert!(!FrameSize::Range([800, 1920, 1], [16, 1080, 1]).contains(640, 480));
        assert!(FrameSize::Range([640, 640, 0], [480, 480, 0]).contains(640, 480));
    }

    #[test]
    fn the_lowest_node_that_passes_the_probe_is_chosen() {
        let root = std::env::temp_dir().join(format!("tg-v4l2-pick-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        // Two nodes on the colour interface (capture and metadata), one on the depth interface.
        for (n, interface) in [(2u32, 0u8), (4, 3), (5, 3)] {
            let usb = root.join("devices/usb2/2-1");
            let iface = usb.join(format!("2-1:1.{interface}"));
            std::fs::create_dir_all(&iface).unwrap();
            std::fs::write(usb.join("idVendor"), "8086\n").unwrap();
            std::fs::write(usb.join("idProduct"), "0ad3\n").unwrap();
            std::fs::write(iface.join("bInterfaceNumber"), format!("{interface:02x}\n")).unwrap();
            let node = root.join(format!("class/video4linux/video{n}"));
            std::fs::create_dir_all(&node).unwrap();
            std::fs::write(node.join("name"), "Intel(R) RealSense(TM) Depth Ca\n").unwrap();
            std::os::unix::fs::symlink(&iface, node.join("device")).unwrap();
        }
        let dev = Path::new("/dev-fake");
        let mut probed = Vec::new();
        let found = find_d415_with(&root, dev, |p| {
            probed.push(p.to_owned());
            Ok(())
        })
        .unwrap();
        assert_eq!(found, dev.join("video4"));
        assert_eq!(probed, [dev.join("video4")]);
        // When video4 fails the probe (say it is the metadata node), video5 is next.
        let found = find_d415_with(&root, dev, |p| {
            if p.ends_with("video4") {
                Err(V4l2Error::NotCapture {
                    path: p.to_owned(),
                    card: "meta".into(),
                    caps: sys::CAP_META_CAPTURE,
                })
            } else {
                Ok(())
            }
        })
        .unwrap();
        assert_eq!(found, dev.join("video5"));
        std::fs::remove_dir_all(&root).unwrap();
    }
}
