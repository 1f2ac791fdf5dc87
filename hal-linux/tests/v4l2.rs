//! V4L2 discovery and opening, as far as a machine without a camera allows: sysfs trees built in
//! a temporary directory (laid out as the kernel lays out a D415 and other USB cameras), and
//! device paths that are missing, regular files, directories or `/dev/null`.

use std::path::{Path, PathBuf};

use trajguide_core::hal::{Camera as _, Error as _, ErrorKind, Instant};
use trajguide_hal_linux::camera::{self, CameraConfig, CameraError, FileCameraConfig, Source};
use trajguide_hal_linux::v4l2::sysfs::{self, VideoNode};
use trajguide_hal_linux::v4l2::{self, V4l2Camera, V4l2Config, V4l2Error};

/// A scratch directory, emptied.
fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("tg-v4l2-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A video node to put in a fake sysfs: `videoN`, its name, and its USB place (`None`: not USB).
struct Node {
    n: u32,
    name: &'static str,
    usb: Option<(&'static str, u16, u16, u8)>,
}

const D415: &str = "Intel(R) RealSense(TM) Depth Ca";

fn usb(n: u32, name: &'static str, port: &'static str, vid: u16, pid: u16, iface: u8) -> Node {
    Node {
        n,
        name,
        usb: Some((port, vid, pid, iface)),
    }
}

/// A sysfs tree as the kernel makes it: `class/video4linux/videoN/device` links to the USB
/// interface directory (`2-1:1.3`, with `bInterfaceNumber`), inside the USB device directory
/// (`2-1`, with `idVendor` and `idProduct`).
fn fake_sysfs(name: &str, nodes: &[Node]) -> PathBuf {
    let root = scratch(name);
    std::fs::create_dir_all(root.join("class/video4linux")).unwrap();
    for node in nodes {
        let target = match node.usb {
            Some((port, vid, pid, iface)) => {
                let device = root.join("devices/pci0000:00/usb2").join(port);
                let interface = device.join(format!("{port}:1.{iface}"));
                std::fs::create_dir_all(&interface).unwrap();
                std::fs::write(device.join("idVendor"), format!("{vid:04x}\n")).unwrap();
                std::fs::write(device.join("idProduct"), format!("{pid:04x}\n")).unwrap();
                std::fs::write(interface.join("bInterfaceNumber"), format!("{iface:02x}\n"))
                    .unwrap();
                interface
            }
            None => {
                let platform = root.join("devices/platform/vivid.0");
                std::fs::create_dir_all(&platform).unwrap();
                platform
            }
        };
        // The kernel's own layout: the node directory lives under the interface, and the
        // class entry is a link to it.
        let node_dir = target.join("video4linux").join(format!("video{}", node.n));
        std::fs::create_dir_all(&node_dir).unwrap();
        std::fs::write(node_dir.join("name"), format!("{}\n", node.name)).unwrap();
        std::os::unix::fs::symlink("../..", node_dir.join("device")).unwrap();
        std::os::unix::fs::symlink(
            &node_dir,
            root.join(format!("class/video4linux/video{}", node.n)),
        )
        .unwrap();
    }
    root
}

/// A D415 as the kernel shows it: depth (interface 0), infrared (interface 1 and 2 here, to
/// cover every non-colour interface) and colour (interface 3) with its metadata node.
fn d415_nodes(first: u32) -> Vec<Node> {
    [0u8, 0, 1, 2, 3, 3]
        .into_iter()
        .enumerate()
        .map(|(i, iface)| usb(first + i as u32, D415, "2-1", 0x8086, 0x0ad3, iface))
        .collect()
}

fn numbers(nodes: &[VideoNode]) -> Vec<u32> {
    nodes.iter().map(|n| n.number).collect()
}

#[test]
fn sysfs_scan_reads_names_ids_and_interfaces() {
    let mut nodes = d415_nodes(2);
    nodes.push(usb(0, "Integrated Camera", "1-5", 0x04f2, 0xb6d9, 0));
    nodes.push(Node {
        n: 12,
        name: "vivid-000-vid-cap",
        usb: None,
    });
    let root = fake_sysfs("scan", &nodes);
    // Not a video node: ignored.
    std::fs::create_dir_all(root.join("class/video4linux/v4l-subdev0")).unwrap();

    let found = sysfs::scan(&root).unwrap();
    assert_eq!(numbers(&found), [0, 2, 3, 4, 5, 6, 7, 12]);
    let webcam = &found[0];
    assert_eq!(webcam.name, "Integrated Camera");
    let place = webcam.usb.as_ref().unwrap();
    assert_eq!(
        (place.vendor, place.product, place.interface),
        (0x04f2, 0xb6d9, 0)
    );
    assert_eq!(place.sysfs_name, "1-5:1.0");
    let colour = &found[5];
    assert_eq!(colour.usb.as_ref().unwrap().sysfs_name, "2-1:1.3");
    assert_eq!(
        colour.to_string(),
        "video6 \"Intel(R) RealSense(TM) Depth Ca\" 8086:0ad3 interface 3"
    );
    assert_eq!(found[7].usb, None);
    assert_eq!(
        found[7].to_string(),
        "video12 \"vivid-000-vid-cap\" (not USB)"
    );
    assert_eq!(colour.path(Path::new("/dev")), Path::new("/dev/video6"));
    std::fs::remove_dir_all(&root).unwrap();
}

#[test]
fn the_d415_colour_nodes_are_those_on_interface_3_only() {
    let mut nodes = d415_nodes(0);
    nodes.push(usb(6, "USB Camera", "1-2", 0x046d, 0x0825, 3));
    // Another RealSense model (D435) on its interface 3: not a D415.
    nodes.push(usb(
        8,
        "Intel(R) RealSense(TM) Depth Ca",
        "3-1",
        0x8086,
        0x0b07,
        3,
    ));
    let root = fake_sysfs("d415", &nodes);
    let colour = sysfs::d415_colour_nodes(&root).unwrap();
    assert_eq!(numbers(&colour), [4, 5]);
    for node in &colour {
        assert!(node.is_d415_colour());
        assert_eq!(node.usb.as_ref().unwrap().interface, 3);
    }
    // The depth and infrared nodes of the same camera are not colour nodes.
    let all = sysfs::scan(&root).unwrap();
    for node in &all[..4] {
        assert!(!node.is_d415_colour(), "{node}");
    }
    std::fs::remove_dir_all(&root).unwrap();
}

#[test]
fn no_d415_is_an_error_listing_what_was_found() {
    let root = fake_sysfs(
        "none",
        &[
            usb(0, "Integrated Camera", "1-5", 0x04f2, 0xb6d9, 0),
            usb(2, D415, "2-1", 0x8086, 0x0ad3, 0),
            usb(
                4,
                "Intel(R) RealSense(TM) Depth Ca",
                "3-1",
                0x8086,
                0x0b07,
                3,
            ),
            Node {
                n: 9,
                name: "vivid",
                usb: None,
            },
        ],
    );
    let e = sysfs::d415_colour_nodes(&root).unwrap_err();
    let V4l2Error::NoD415 { found } = &e else {
        panic!("expected NoD415, got {e:?}");
    };
    assert_eq!(numbers(found), [0, 2, 4, 9]);
    let text = e.to_string();
    for part in [
        "no RealSense D415 colour camera (USB 8086:0ad3, interface 3)",
        "video0 \"Integrated Camera\" 04f2:b6d9 interface 0",
        "video2 \"Intel(R) RealSense(TM) Depth Ca\" 8086:0ad3 interface 0",
        "video4 \"Intel(R) RealSense(TM) Depth Ca\" 8086:0b07 interface 3",
        "video9 \"vivid\" (not USB)",
    ] {
        assert!(text.contains(part), "{part:?} missing from {text:?}");
    }
    assert_eq!(e.kind(), ErrorKind::Disconnected);
    // The same from the top: `find_d415` never gets to the devices.
    assert!(matches!(
        v4l2::find_d415(&root, Path::new("/nonexistent")),
        Err(V4l2Error::NoD415 { .. })
    ));
    std::fs::remove_dir_all(&root).unwrap();
}

#[test]
fn no_video_devices_at_all_is_its_own_error() {
    // The class directory exists but is empty...
    let root = fake_sysfs("empty", &[]);
    let e = v4l2::find_d415(&root, Path::new("/dev")).unwrap_err();
    let V4l2Error::NoVideoDevices { dir } = &e else {
        panic!("expected NoVideoDevices, got {e:?}");
    };
    assert_eq!(dir, &root.join("class/video4linux"));
    assert!(e.to_string().contains("no video devices"), "{e}");
    assert!(e.to_string().contains("class/video4linux"), "{e}");
    // ...or missing (no `videodev` module).
    let bare = scratch("bare");
    assert!(matches!(
        sysfs::d415_colour_nodes(&bare),
        Err(V4l2Error::NoVideoDevices { .. })
    ));
    assert!(sysfs::scan(&bare).unwrap().is_empty());
    std::fs::remove_dir_all(&root).unwrap();
    std::fs::remove_dir_all(&bare).unwrap();
}

#[test]
fn d415_nodes_whose_devices_are_unusable_are_each_reported() {
    let root = fake_sysfs("unusable", &d415_nodes(0));
    // video4 is a regular file (not a device), video5 is missing.
    let dev = scratch("unusable-dev");
    std::fs::write(dev.join("video4"), b"").unwrap();
    let e = v4l2::find_d415(&root, &dev).unwrap_err();
    let V4l2Error::D415Unusable { tried } = &e else {
        panic!("expected D415Unusable, got {e:?}");
    };
    assert_eq!(tried.len(), 2, "{e}");
    assert!(
        matches!(&tried[0], V4l2Error::NotV4l2 { path, .. } if path == &dev.join("video4")),
        "{e}"
    );
    assert!(
        matches!(&tried[1], V4l2Error::Missing(path) if path == &dev.join("video5")),
        "{e}"
    );
    let text = e.to_string();
    assert!(
        text.contains("video4: not a V4L2 device (a regular file)"),
        "{text}"
    );
    assert!(text.contains("video5: no such device"), "{text}");
    std::fs::remove_dir_all(&root).unwrap();
    std::fs::remove_dir_all(&dev).unwrap();
}

#[test]
fn a_missing_device_is_a_clear_error_naming_it() {
    let config = V4l2Config::default();
    let dir = scratch("missing");
    let missing = dir.join("video99");
    let e = V4l2Camera::open(&missing, config).unwrap_err();
    assert!(
        matches!(&e, V4l2Error::Missing(p) if p == &missing),
        "{e:?}"
    );
    assert!(e.to_string().contains("video99: no such device"), "{e}");
    assert_eq!(e.kind(), ErrorKind::Disconnected);
    assert!(matches!(v4l2::probe(&missing), Err(V4l2Error::Missing(_))));

    // The real path, unless this machine happens to have such a node.
    let video99 = Path::new("/dev/video99");
    if !video99.exists() {
        let e = camera::open("/dev/video99", CameraConfig::default()).unwrap_err();
        assert!(
            matches!(&e, CameraError::V4l2(V4l2Error::Missing(p)) if p == video99),
            "{e:?}"
        );
        assert!(
            e.to_string()
                .starts_with("camera: /dev/video99: no such device"),
            "{e}"
        );
        assert_eq!(e.kind(), ErrorKind::Disconnected);
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn files_and_other_devices_are_not_v4l2_devices() {
    let dir = scratch("not-v4l2");
    let file = dir.join("video0");
    std::fs::write(&file, [0u8; 16]).unwrap();
    for (path, why) in [(&file, "a regular file"), (&dir, "a directory")] {
        let e = V4l2Camera::open(path, V4l2Config::default()).unwrap_err();
        assert!(
            matches!(&e, V4l2Error::NotV4l2 { path: p, .. } if p == path),
            "{e:?}"
        );
        assert_eq!(
            e.to_string(),
            format!("{}: not a V4L2 device ({why})", path.display())
        );
    }
    // A character device that is not a video device: the kernel refuses VIDIOC_QUERYCAP.
    let null = Path::new("/dev/null");
    if null.exists() {
        let e = V4l2Camera::open(null, V4l2Config::default()).unwrap_err();
        assert!(
            matches!(&e, V4l2Error::NotV4l2 { path, why } if path == null && why.starts_with("VIDIOC_QUERYCAP")),
            "{e:?}"
        );
        assert!(
            e.to_string().starts_with("/dev/null: not a V4L2 device"),
            "{e}"
        );
        assert!(matches!(v4l2::probe(null), Err(V4l2Error::NotV4l2 { .. })));
        // `camera::open` takes anything under /dev for a device.
        let e = camera::open("/dev/null", CameraConfig::default()).unwrap_err();
        assert!(
            matches!(e, CameraError::V4l2(V4l2Error::NotV4l2 { .. })),
            "{e:?}"
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn an_unsupported_frame_rate_is_refused_before_touching_the_device() {
    // The path is missing too: the frame rate must be what is reported.
    let missing = Path::new("/nonexistent/video0");
    for fps in [7, 0, 60, 14] {
        let mut config = V4l2Config::default();
        config.fps = fps;
        let e = V4l2Camera::open(missing, config).unwrap_err();
        assert!(
            matches!(e, V4l2Error::UnsupportedFps(f) if f == fps as f32),
            "{fps}: {e:?}"
        );
        assert!(
            matches!(
                V4l2Camera::open_d415(config),
                Err(V4l2Error::UnsupportedFps(_))
            ),
            "{fps}"
        );
    }
    let mut config = FileCameraConfig::default();
    config.fps = 7.0;
    for spec in ["/dev/null", "/dev/video99", "auto"] {
        let e = camera::open(spec, config).unwrap_err();
        assert!(
            matches!(e, CameraError::V4l2(V4l2Error::UnsupportedFps(f)) if f == 7.0),
            "{spec}: {e:?}"
        );
        assert_eq!(
            e.to_string(),
            "camera: frame rate 7 is not one the D415 colour camera offers at 640x480 YUYV \
             (6, 15 or 30)"
        );
    }
    // A directory of frames may play at any rate.
    let dir = scratch("fps7");
    std::fs::write(dir.join("a.yuyv"), vec![0u8; 640 * 480 * 2]).unwrap();
    assert!(matches!(
        camera::open(dir.to_str().unwrap(), config),
        Ok(Source::Files(_))
    ));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_directory_opens_as_a_file_source_with_the_drive_loops_methods() {
    let dir = scratch("source");
    for (file, y) in [("a.yuyv", 10u8), ("b.yuyv", 20)] {
        std::fs::write(dir.join(file), [y, 128, y, 128]).unwrap();
    }
    // As `trajguide drive` builds its settings.
    let mut config = FileCameraConfig::default();
    config.fps = 10.0;
    config.looping = false;
    config.raw.width = 2;
    config.raw.height = 1;
    let mut cam = camera::open(dir.to_str().unwrap(), config).unwrap();
    assert!(matches!(cam, Source::Files(_)));
    assert_eq!(cam.next_due(), None);
    let ms = Instant::from_millis;
    let first = cam.poll_frame(ms(0)).map(|c| c.frame.row(0).unwrap()[0]);
    assert_eq!(first.unwrap(), 10);
    assert_eq!(cam.next_due(), Some(ms(100)));
    assert!(matches!(cam.poll_frame(ms(50)), Err(nb::Error::WouldBlock)));
    assert!(cam.poll_frame(ms(300)).is_ok());
    assert!(matches!(
        cam.poll_frame(ms(400)),
        Err(nb::Error::Other(CameraError::EndOfStream { .. }))
    ));
    assert_eq!((cam.delivered(), cam.dropped()), (2, 0));
    assert_eq!(cam.last_timestamp(), Some(ms(100)));
    assert!(cam.ended());
    assert!(cam.last_error().unwrap().contains("end of frames"));
    std::fs::remove_dir_all(&dir).unwrap();
}
