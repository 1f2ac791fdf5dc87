//! Finding video nodes from sysfs, without udev.
//!
//! Each `<sysfs>/class/video4linux/videoN` has a `name` and a `device` link. For a USB camera the
//! link leads to the USB interface the node belongs to (a directory named like `2-1:1.3`, holding
//! `bInterfaceNumber`), whose parent is the USB device (holding `idVendor` and `idProduct`). The
//! D415 exposes depth and infrared nodes on interfaces 0 to 2 and its colour camera on
//! interface 3 — with, on kernels since 4.16, a UVC metadata node next to it on the same
//! interface, which only a look at the device itself tells apart (see
//! [`find_d415`](super::find_d415)).

use std::fmt;
use std::path::{Path, PathBuf};

use super::V4l2Error;

/// Intel's USB vendor id.
pub const INTEL_VENDOR: u16 = 0x8086;
/// The RealSense D415's USB product id.
pub const D415_PRODUCT: u16 = 0x0ad3;
/// The D415's USB interface of the colour camera.
pub const D415_COLOUR_INTERFACE: u8 = 3;

/// Where a video node sits on USB.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct UsbPlace {
    /// `idVendor`.
    pub vendor: u16,
    /// `idProduct`.
    pub product: u16,
    /// `bInterfaceNumber`.
    pub interface: u8,
    /// The interface's sysfs name (`2-1:1.3`: bus 2, port 1, configuration 1, interface 3).
    pub sysfs_name: String,
}

/// A video node as sysfs describes it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct VideoNode {
    /// `N` of `videoN`.
    pub number: u32,
    /// The device's `name` (for the D415: `Intel(R) RealSense(TM) Depth Ca`, cut by the kernel).
    pub name: String,
    /// The USB interface, `None` for a node that is not on USB (or whose ids could not be read).
    pub usb: Option<UsbPlace>,
}

impl VideoNode {
    /// The device file in `dev` (normally `/dev`): `dev/videoN`.
    pub fn path(&self, dev: &Path) -> PathBuf {
        dev.join(format!("video{}", self.number))
    }

    /// Whether this is the node of a D415's colour camera (vendor, product and interface match).
    pub fn is_d415_colour(&self) -> bool {
        matches!(&self.usb, Some(u) if u.vendor == INTEL_VENDOR
            && u.product == D415_PRODUCT
            && u.interface == D415_COLOUR_INTERFACE)
    }
}

impl fmt::Display for VideoNode {
    /// `video4 "Intel(R) RealSense(TM) Depth Ca" 8086:0ad3 interface 3`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "video{} {:?}", self.number, self.name)?;
        match &self.usb {
            Some(u) => write!(
                f,
                " {:04x}:{:04x} interface {}",
                u.vendor, u.product, u.interface
            ),
            None => f.write_str(" (not USB)"),
        }
    }
}

/// The directory listing the video nodes: `<sysfs>/class/video4linux`.
pub fn class_dir(sysfs: &Path) -> PathBuf {
    sysfs.join("class").join("video4linux")
}

/// Every video node sysfs lists under `sysfs` (normally `/sys`), by number. A missing
/// `class/video4linux` (the `videodev` module not loaded) is no nodes, not an error.
pub fn scan(sysfs: &Path) -> Result<Vec<VideoNode>, V4l2Error> {
    let dir = class_dir(sysfs);
    let entries = match std::fs::read_dir(&dir) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(error) => return Err(V4l2Error::Sysfs { path: dir, error }),
    };
    let mut nodes = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|error| V4l2Error::Sysfs {
            path: dir.clone(),
            error,
        })?;
        let file_name = entry.file_name();
        let Some(number) = file_name
            .to_str()
            .and_then(|n| n.strip_prefix("video"))
            .and_then(|n| n.parse::<u32>().ok())
        else {
            continue;
        };
        let node_dir = entry.path();
        let name = read_attr(&node_dir.join("name")).unwrap_or_default();
        nodes.push(VideoNode {
            number,
            name,
            usb: usb_place(&node_dir.join("device")),
        });
    }
    nodes.sort_by_key(|n| n.number);
    Ok(nodes)
}

/// The D415 colour nodes under `sysfs`, by number: [`V4l2Error::NoVideoDevices`] if sysfs lists
/// no video node at all, [`V4l2Error::NoD415`] (listing the nodes) if none is a D415's colour
/// node.
pub fn d415_colour_nodes(sysfs: &Path) -> Result<Vec<VideoNode>, V4l2Error> {
    let nodes = scan(sysfs)?;
    if nodes.is_empty() {
        return Err(V4l2Error::NoVideoDevices {
            dir: class_dir(sysfs),
        });
    }
    let (d415, others): (Vec<_>, Vec<_>) = nodes.into_iter().partition(VideoNode::is_d415_colour);
    if d415.is_empty() {
        return Err(V4l2Error::NoD415 { found: others });
    }
    Ok(d415)
}

/// A sysfs attribute, trimmed; `None` if unreadable.
fn read_attr(path: &Path) -> Option<String> {
    std::fs::read_to_string(path)
        .ok()
        .map(|s| s.trim().to_owned())
}

fn hex_attr<T>(
    path: &Path,
    parse: fn(&str, u32) -> Result<T, std::num::ParseIntError>,
) -> Option<T> {
    parse(&read_attr(path)?, 16).ok()
}

/// The USB interface `device` (a node's `device` link) leads to, with its device's ids.
fn usb_place(device: &Path) -> Option<UsbPlace> {
    let interface_dir = std::fs::canonicalize(device).ok()?;
    let interface = hex_attr(&interface_dir.join("bInterfaceNumber"), u8::from_str_radix)?;
    let usb_device = interface_dir.parent()?;
    Some(UsbPlace {
        vendor: hex_attr(&usb_device.join("idVendor"), u16::from_str_radix)?,
        product: hex_attr(&usb_device.join("idProduct"), u16::from_str_radix)?,
        interface,
        sysfs_name: interface_dir.file_name()?.to_string_lossy().into_owned(),
    })
}
