//! The kernel side of V4L2: `#[repr(C)]` mirrors of the `linux/videodev2.h` structs this crate
//! uses, the ioctls on them, and the ring of mmap'ed capture buffers. This is the crate's only
//! `unsafe` code; everything above it is safe.
//!
//! Soundness rests on two things:
//! - **Layouts.** Each struct mirrors the kernel's field for field, with `[usize; 0]` markers where
//!   the kernel's unions hold a pointer or a `long` (so offsets match on 32- and 64-bit). An ioctl
//!   opcode embeds the size of its argument (`_IOWR('V', nr, T)`), so a struct of the wrong size
//!   would be refused by the kernel (`ENOTTY`) rather than over-read or over-written; the sizes are
//!   also asserted at compile time against the kernel's.
//! - **Buffer ownership.** A mapped buffer's bytes are lent out only while the buffer is dequeued
//!   (the driver does not write into it then), and lending borrows the [`Stream`] so it cannot be
//!   requeued, or the mapping dropped, while the bytes are in use.

use std::ffi::c_void;
use std::mem::size_of;
use std::os::fd::{AsFd, BorrowedFd, OwnedFd};
use std::path::Path;
use std::ptr::NonNull;

use rustix::event::{PollFd, PollFlags, Timespec};
use rustix::fs::{Mode, OFlags};
use rustix::io::Errno;
use rustix::ioctl::{Opcode, Setter, Updater, opcode};
use rustix::mm::{MapFlags, ProtFlags};

/// `V4L2_BUF_TYPE_VIDEO_CAPTURE`.
const BUF_TYPE_VIDEO_CAPTURE: u32 = 1;
/// `V4L2_MEMORY_MMAP`.
const MEMORY_MMAP: u32 = 1;
/// `V4L2_FIELD_NONE`: progressive frames.
const FIELD_NONE: u32 = 1;
/// `V4L2_FRMSIZE_TYPE_DISCRETE`.
const FRMSIZE_TYPE_DISCRETE: u32 = 1;

/// `V4L2_CAP_VIDEO_CAPTURE`.
pub const CAP_VIDEO_CAPTURE: u32 = 0x0000_0001;
/// `V4L2_CAP_META_CAPTURE` (the UVC metadata node next to a colour node).
pub const CAP_META_CAPTURE: u32 = 0x0080_0000;
/// `V4L2_CAP_STREAMING`.
pub const CAP_STREAMING: u32 = 0x0400_0000;
/// `V4L2_CAP_DEVICE_CAPS`: `device_caps` is filled in.
const CAP_DEVICE_CAPS: u32 = 0x8000_0000;
/// `V4L2_CAP_TIMEPERFRAME` in `v4l2_captureparm::capability`.
const CAP_TIMEPERFRAME: u32 = 0x1000;
/// `V4L2_BUF_FLAG_ERROR`: the frame is corrupt (e.g. a lost USB packet).
pub const BUF_FLAG_ERROR: u32 = 0x0040;
/// `V4L2_BUF_FLAG_TIMESTAMP_MASK`.
pub const BUF_FLAG_TIMESTAMP_MASK: u32 = 0xe000;
/// `V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC`: the timestamp is on `CLOCK_MONOTONIC`.
pub const BUF_FLAG_TIMESTAMP_MONOTONIC: u32 = 0x2000;
/// `V4L2_CID_EXPOSURE_AUTO_PRIORITY` (`V4L2_CID_CAMERA_CLASS_BASE + 3`).
pub const CID_EXPOSURE_AUTO_PRIORITY: u32 = 0x009a_0903;

/// A V4L2 four-character code.
pub const fn fourcc(code: [u8; 4]) -> u32 {
    u32::from_le_bytes(code)
}

/// `V4L2_PIX_FMT_YUYV`.
pub const PIX_FMT_YUYV: u32 = fourcc(*b"YUYV");

/// `struct v4l2_capability`.
#[repr(C)]
#[derive(Clone, Copy)]
struct Capability {
    driver: [u8; 16],
    card: [u8; 32],
    bus_info: [u8; 32],
    version: u32,
    capabilities: u32,
    device_caps: u32,
    reserved: [u32; 3],
}

/// `struct v4l2_pix_format`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PixFormat {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Four-character code.
    pub pixelformat: u32,
    field: u32,
    /// Bytes from one row to the next.
    pub bytesperline: u32,
    /// Bytes of a whole frame.
    pub sizeimage: u32,
    colorspace: u32,
    private: u32,
    flags: u32,
    ycbcr_enc: u32,
    quantization: u32,
    xfer_func: u32,
}

/// `struct v4l2_format`, its union read as `v4l2_pix_format` (the union holds pointers in
/// `v4l2_window`, hence the alignment marker).
#[repr(C)]
#[derive(Clone, Copy)]
struct Format {
    type_: u32,
    _align: [usize; 0],
    pix: PixFormat,
    rest: [u8; 200 - size_of::<PixFormat>()],
}

/// `struct v4l2_streamparm`, its union read as `v4l2_captureparm`.
#[repr(C)]
#[derive(Clone, Copy)]
struct StreamParm {
    type_: u32,
    capability: u32,
    capturemode: u32,
    /// `timeperframe`: seconds per frame as numerator / denominator.
    numerator: u32,
    denominator: u32,
    extendedmode: u32,
    readbuffers: u32,
    reserved: [u32; 4],
    rest: [u8; 200 - 40],
}

/// `struct v4l2_control`.
#[repr(C)]
#[derive(Clone, Copy)]
struct Control {
    id: u32,
    value: i32,
}

/// `struct v4l2_requestbuffers`.
#[repr(C)]
#[derive(Clone, Copy)]
struct RequestBuffers {
    count: u32,
    type_: u32,
    memory: u32,
    capabilities: u32,
    flags: u8,
    reserved: [u8; 3],
}

/// `struct timeval` as the V4L2 ABI has it (two `long`s; 32-bit userspace uses the kernel's
/// `_TIME32` variant of the buffer ioctls, which this layout matches).
#[repr(C)]
#[derive(Clone, Copy)]
struct Timeval {
    sec: std::ffi::c_long,
    usec: std::ffi::c_long,
}

/// `struct v4l2_timecode`.
#[repr(C)]
#[derive(Clone, Copy)]
struct Timecode {
    type_: u32,
    flags: u32,
    frames: u8,
    seconds: u8,
    minutes: u8,
    hours: u8,
    userbits: [u8; 4],
}

/// The `m` union of `struct v4l2_buffer`, read as the mmap `offset` (its first member; the union
/// is as large and as aligned as an `unsigned long`).
#[repr(C)]
#[derive(Clone, Copy)]
struct BufferMemory {
    _align: [usize; 0],
    offset: u32,
    rest: [u8; size_of::<usize>() - 4],
}

/// `struct v4l2_buffer`.
#[repr(C)]
#[derive(Clone, Copy)]
struct Buffer {
    index: u32,
    type_: u32,
    bytesused: u32,
    flags: u32,
    field: u32,
    timestamp: Timeval,
    timecode: Timecode,
    sequence: u32,
    memory: u32,
    m: BufferMemory,
    length: u32,
    reserved2: u32,
    request_fd: i32,
}

/// `struct v4l2_fmtdesc`.
#[repr(C)]
#[derive(Clone, Copy)]
struct FmtDesc {
    index: u32,
    type_: u32,
    flags: u32,
    description: [u8; 32],
    pixelformat: u32,
    mbus_code: u32,
    reserved: [u32; 3],
}

/// `struct v4l2_frmsizeenum`; `size` is the discrete `{width, height}` or the stepwise
/// `{min_width, max_width, step_width, min_height, max_height, step_height}`.
#[repr(C)]
#[derive(Clone, Copy)]
struct FrmSizeEnum {
    index: u32,
    pixel_format: u32,
    type_: u32,
    size: [u32; 6],
    reserved: [u32; 2],
}

// The kernel's sizes (pahole on x86_64 and armv7).
const _: () = {
    assert!(size_of::<Capability>() == 104);
    assert!(size_of::<PixFormat>() == 48);
    assert!(size_of::<StreamParm>() == 204);
    assert!(size_of::<Control>() == 8);
    assert!(size_of::<RequestBuffers>() == 20);
    assert!(size_of::<Timecode>() == 16);
    assert!(size_of::<FmtDesc>() == 64);
    assert!(size_of::<FrmSizeEnum>() == 44);
};
#[cfg(target_pointer_width = "64")]
const _: () = {
    assert!(size_of::<Format>() == 208);
    assert!(size_of::<Buffer>() == 88);
};
#[cfg(target_pointer_width = "32")]
const _: () = {
    assert!(size_of::<Format>() == 204);
    assert!(size_of::<Buffer>() == 68);
};

/// The structs above: plain integers and byte arrays, for which all-zero bytes are a valid value
/// (the kernel's convention for "unset").
///
/// # Safety
/// Implementors must be `#[repr(C)]` and made only of integers and arrays of integers.
unsafe trait Plain: Copy {
    fn zeroed() -> Self {
        // SAFETY: the trait's contract — every field is an integer, so all-zero is a valid value.
        unsafe { std::mem::zeroed() }
    }
}

// SAFETY: each is `#[repr(C)]` of integers and integer arrays only.
unsafe impl Plain for Capability {}
// SAFETY: as above.
unsafe impl Plain for Format {}
// SAFETY: as above.
unsafe impl Plain for StreamParm {}
// SAFETY: as above.
unsafe impl Plain for Control {}
// SAFETY: as above.
unsafe impl Plain for RequestBuffers {}
// SAFETY: as above (`Timeval`, `Timecode` and `BufferMemory` are integers too).
unsafe impl Plain for Buffer {}
// SAFETY: as above.
unsafe impl Plain for FmtDesc {}
// SAFETY: as above.
unsafe impl Plain for FrmSizeEnum {}

const VIDIOC_QUERYCAP: Opcode = opcode::read::<Capability>(b'V', 0);
const VIDIOC_ENUM_FMT: Opcode = opcode::read_write::<FmtDesc>(b'V', 2);
const VIDIOC_S_FMT: Opcode = opcode::read_write::<Format>(b'V', 5);
const VIDIOC_REQBUFS: Opcode = opcode::read_write::<RequestBuffers>(b'V', 8);
const VIDIOC_QUERYBUF: Opcode = opcode::read_write::<Buffer>(b'V', 9);
const VIDIOC_QBUF: Opcode = opcode::read_write::<Buffer>(b'V', 15);
const VIDIOC_DQBUF: Opcode = opcode::read_write::<Buffer>(b'V', 17);
const VIDIOC_STREAMON: Opcode = opcode::write::<i32>(b'V', 18);
const VIDIOC_STREAMOFF: Opcode = opcode::write::<i32>(b'V', 19);
const VIDIOC_S_PARM: Opcode = opcode::read_write::<StreamParm>(b'V', 22);
const VIDIOC_S_CTRL: Opcode = opcode::read_write::<Control>(b'V', 28);
const VIDIOC_ENUM_FRAMESIZES: Opcode = opcode::read_write::<FrmSizeEnum>(b'V', 74);

/// Runs the read-write ioctl `OPCODE` on `value`, retrying when a signal interrupts it.
///
/// # Safety
/// `OPCODE` must be an ioctl whose argument is a `*mut T` for exactly this `T` (as the opcodes
/// above are, each built from the size of the struct it is paired with at its call sites).
unsafe fn update<const OPCODE: Opcode, T: Plain>(
    fd: BorrowedFd<'_>,
    value: &mut T,
) -> Result<(), Errno> {
    loop {
        // SAFETY: the caller guarantees that `OPCODE` takes a `*mut T`; `value` is a valid,
        // exclusive `T` for the duration of the call.
        match unsafe { rustix::ioctl::ioctl(fd, Updater::<'_, OPCODE, T>::new(value)) } {
            Err(Errno::INTR) => continue,
            other => return other,
        }
    }
}

/// Runs `VIDIOC_STREAMON` or `VIDIOC_STREAMOFF` (`OPCODE`) for the capture queue.
fn stream_switch<const OPCODE: Opcode>(fd: BorrowedFd<'_>) -> Result<(), Errno> {
    let type_ = BUF_TYPE_VIDEO_CAPTURE as i32;
    // SAFETY: both opcodes take a `*const int`, the buffer type; `Setter` passes a pointer to it.
    unsafe { rustix::ioctl::ioctl(fd, Setter::<OPCODE, i32>::new(type_)) }
}

/// What `VIDIOC_QUERYCAP` tells about a device.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Caps {
    /// Driver name (`uvcvideo`).
    pub driver: String,
    /// Device name (`Intel(R) RealSense(TM) Depth Ca`).
    pub card: String,
    /// The capabilities of this node (`device_caps`, or `capabilities` on old drivers).
    pub caps: u32,
}

/// A frame size a device offers for a pixel format.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FrameSize {
    /// Exactly this width and height.
    Discrete(u32, u32),
    /// A range: `[min, max, step]` for the width, then for the height.
    Range([u32; 3], [u32; 3]),
}

impl FrameSize {
    /// Whether `width` x `height` is one of the sizes.
    pub fn contains(self, width: u32, height: u32) -> bool {
        let fits = |[min, max, step]: [u32; 3], v: u32| {
            (min..=max).contains(&v) && (v - min).is_multiple_of(step.max(1))
        };
        match self {
            FrameSize::Discrete(w, h) => (w, h) == (width, height),
            FrameSize::Range(w, h) => fits(w, width) && fits(h, height),
        }
    }
}

fn text(bytes: &[u8]) -> String {
    let end = bytes.iter().position(|&b| b == 0).unwrap_or(bytes.len());
    String::from_utf8_lossy(&bytes[..end]).into_owned()
}

/// An open V4L2 device node (non-blocking).
#[derive(Debug)]
pub struct Device {
    fd: OwnedFd,
}

impl Device {
    /// Opens `path` read-write, non-blocking, close-on-exec.
    pub fn open(path: &Path) -> Result<Device, Errno> {
        let flags = OFlags::RDWR | OFlags::NONBLOCK | OFlags::CLOEXEC;
        let fd = rustix::fs::open(path, flags, Mode::empty())?;
        Ok(Device { fd })
    }

    /// `VIDIOC_QUERYCAP`.
    pub fn capabilities(&self) -> Result<Caps, Errno> {
        // SAFETY: `VIDIOC_QUERYCAP` writes a `struct v4l2_capability`, which `Capability` mirrors;
        // `Getter` provides uninitialised storage of that type and reads it after the call.
        let cap: Capability = unsafe {
            rustix::ioctl::ioctl(
                self.fd.as_fd(),
                rustix::ioctl::Getter::<VIDIOC_QUERYCAP, Capability>::new(),
            )
        }?;
        let caps = if cap.capabilities & CAP_DEVICE_CAPS != 0 {
            cap.device_caps
        } else {
            cap.capabilities
        };
        Ok(Caps {
            driver: text(&cap.driver),
            card: text(&cap.card),
            caps,
        })
    }

    /// The capture pixel formats (`VIDIOC_ENUM_FMT`), as four-character codes.
    pub fn capture_formats(&self) -> Result<Vec<u32>, Errno> {
        let mut formats = Vec::new();
        for index in 0.. {
            let mut desc = FmtDesc::zeroed();
            desc.index = index;
            desc.type_ = BUF_TYPE_VIDEO_CAPTURE;
            // SAFETY: `VIDIOC_ENUM_FMT` takes a `struct v4l2_fmtdesc`, mirrored by `FmtDesc`.
            match unsafe { update::<VIDIOC_ENUM_FMT, _>(self.fd.as_fd(), &mut desc) } {
                Ok(()) => formats.push(desc.pixelformat),
                // EINVAL ends the list.
                Err(Errno::INVAL) => break,
                Err(e) => return Err(e),
            }
        }
        Ok(formats)
    }

    /// The frame sizes offered for `pixel_format` (`VIDIOC_ENUM_FRAMESIZES`).
    pub fn frame_sizes(&self, pixel_format: u32) -> Result<Vec<FrameSize>, Errno> {
        let mut sizes = Vec::new();
        for index in 0.. {
            let mut e = FrmSizeEnum::zeroed();
            e.index = index;
            e.pixel_format = pixel_format;
            // SAFETY: `VIDIOC_ENUM_FRAMESIZES` takes a `struct v4l2_frmsizeenum`, mirrored by
            // `FrmSizeEnum`.
            match unsafe { update::<VIDIOC_ENUM_FRAMESIZES, _>(self.fd.as_fd(), &mut e) } {
                Ok(()) if e.type_ == FRMSIZE_TYPE_DISCRETE => {
                    sizes.push(FrameSize::Discrete(e.size[0], e.size[1]));
                }
                Ok(()) => {
                    let s = e.size;
                    // Continuous and stepwise sizes come as one entry (index 0).
                    sizes.push(FrameSize::Range([s[0], s[1], s[2]], [s[3], s[4], s[5]]));
                    break;
                }
                Err(Errno::INVAL) => break,
                Err(e) => return Err(e),
            }
        }
        Ok(sizes)
    }

    /// `VIDIOC_S_FMT` for progressive capture; returns the format the driver chose.
    pub fn set_format(
        &self,
        width: u32,
        height: u32,
        pixelformat: u32,
    ) -> Result<PixFormat, Errno> {
        let mut format = Format::zeroed();
        format.type_ = BUF_TYPE_VIDEO_CAPTURE;
        format.pix.width = width;
        format.pix.height = height;
        format.pix.pixelformat = pixelformat;
        format.pix.field = FIELD_NONE;
        // SAFETY: `VIDIOC_S_FMT` takes a `struct v4l2_format`, mirrored by `Format`.
        unsafe { update::<VIDIOC_S_FMT, _>(self.fd.as_fd(), &mut format) }?;
        Ok(format.pix)
    }

    /// `VIDIOC_S_PARM` with `numerator / denominator` seconds per frame; returns the interval the
    /// driver chose, or `None` if the driver cannot set one (no `V4L2_CAP_TIMEPERFRAME`).
    pub fn set_frame_interval(
        &self,
        numerator: u32,
        denominator: u32,
    ) -> Result<Option<(u32, u32)>, Errno> {
        let mut parm = StreamParm::zeroed();
        parm.type_ = BUF_TYPE_VIDEO_CAPTURE;
        parm.numerator = numerator;
        parm.denominator = denominator;
        // SAFETY: `VIDIOC_S_PARM` takes a `struct v4l2_streamparm`, mirrored by `StreamParm`.
        unsafe { update::<VIDIOC_S_PARM, _>(self.fd.as_fd(), &mut parm) }?;
        Ok((parm.capability & CAP_TIMEPERFRAME != 0).then_some((parm.numerator, parm.denominator)))
    }

    /// `VIDIOC_S_CTRL`.
    pub fn set_control(&self, id: u32, value: i32) -> Result<(), Errno> {
        let mut control = Control { id, value };
        // SAFETY: `VIDIOC_S_CTRL` takes a `struct v4l2_control`, mirrored by `Control`.
        unsafe { update::<VIDIOC_S_CTRL, _>(self.fd.as_fd(), &mut control) }
    }

    /// Requests `count` mmap buffers, maps and queues them all and starts streaming. The driver
    /// may grant fewer buffers (at least one, or this fails with `ENOMEM`).
    pub fn into_stream(self, count: u32) -> Result<Stream, Errno> {
        let mut req = RequestBuffers::zeroed();
        req.count = count;
        req.type_ = BUF_TYPE_VIDEO_CAPTURE;
        req.memory = MEMORY_MMAP;
        // SAFETY: `VIDIOC_REQBUFS` takes a `struct v4l2_requestbuffers`, mirrored by
        // `RequestBuffers`.
        unsafe { update::<VIDIOC_REQBUFS, _>(self.fd.as_fd(), &mut req) }?;
        if req.count == 0 {
            return Err(Errno::NOMEM);
        }
        let mut stream = Stream {
            device: self,
            maps: Vec::with_capacity(req.count as usize),
            queued: vec![false; req.count as usize],
            streaming: false,
        };
        for index in 0..req.count {
            let mut buf = Buffer::zeroed();
            buf.index = index;
            buf.type_ = BUF_TYPE_VIDEO_CAPTURE;
            buf.memory = MEMORY_MMAP;
            // SAFETY: `VIDIOC_QUERYBUF` takes a `struct v4l2_buffer`, mirrored by `Buffer`.
            unsafe { update::<VIDIOC_QUERYBUF, _>(stream.device.fd.as_fd(), &mut buf) }?;
            let len = buf.length as usize;
            // SAFETY: a new read-only shared mapping chosen by the kernel (null hint, no FIXED),
            // so it cannot alias any Rust memory; `offset` and `length` are the driver's own.
            let ptr = unsafe {
                rustix::mm::mmap(
                    std::ptr::null_mut(),
                    len,
                    ProtFlags::READ,
                    MapFlags::SHARED,
                    stream.device.fd.as_fd(),
                    u64::from(buf.m.offset),
                )
            }?;
            let ptr = NonNull::new(ptr).ok_or(Errno::NOMEM)?;
            stream.maps.push(Mapping { ptr, len });
        }
        for index in 0..req.count {
            stream.requeue(index)?;
        }
        stream_switch::<VIDIOC_STREAMON>(stream.device.fd.as_fd())?;
        stream.streaming = true;
        Ok(stream)
    }
}

/// One mmap'ed buffer, unmapped on drop.
#[derive(Debug)]
struct Mapping {
    ptr: NonNull<c_void>,
    len: usize,
}

impl Drop for Mapping {
    fn drop(&mut self) {
        // SAFETY: `ptr`/`len` are exactly one mapping made in `into_stream`, unmapped only here;
        // no slice of it outlives the `Stream` that owns it (`bytes` borrows the stream).
        let _ = unsafe { rustix::mm::munmap(self.ptr.as_ptr(), self.len) };
    }
}

/// A buffer the driver filled and handed back (`VIDIOC_DQBUF`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Dequeued {
    /// Buffer index.
    pub index: u32,
    /// Bytes of frame data in it.
    pub bytesused: u32,
    /// `V4L2_BUF_FLAG_*`.
    pub flags: u32,
    /// The driver's frame counter.
    pub sequence: u32,
    /// Capture time in microseconds, on the clock `flags` names.
    pub timestamp_us: u64,
}

/// A streaming capture queue of mmap'ed buffers; streaming stops on drop.
#[derive(Debug)]
pub struct Stream {
    device: Device,
    maps: Vec<Mapping>,
    /// Whether the driver owns buffer `i` (queued) or we do (dequeued).
    queued: Vec<bool>,
    streaming: bool,
}

// SAFETY: the mappings are owned by the stream alone (the raw pointers are only what keeps
// `Stream` from being `Send` automatically); moving it to another thread moves that ownership.
unsafe impl Send for Stream {}

impl Stream {
    /// The number of buffers the driver granted.
    pub fn buffers(&self) -> usize {
        self.maps.len()
    }

    /// Waits until a filled buffer can be dequeued or `timeout` has passed (`poll(2)`);
    /// whether one can. A signal ends the wait early (`false`).
    pub fn wait(&self, timeout: std::time::Duration) -> Result<bool, Errno> {
        let mut fds = [PollFd::new(&self.device.fd, PollFlags::IN)];
        let timeout = Timespec {
            tv_sec: i64::try_from(timeout.as_secs()).unwrap_or(i64::MAX),
            tv_nsec: i64::from(timeout.subsec_nanos()),
        };
        match rustix::event::poll(&mut fds, Some(&timeout)) {
            Ok(n) => Ok(n > 0),
            Err(Errno::INTR) => Ok(false),
            Err(e) => Err(e),
        }
    }

    /// The next filled buffer, `None` if none is ready (`EAGAIN`: the device is non-blocking).
    pub fn dequeue(&mut self) -> Result<Option<Dequeued>, Errno> {
        let mut buf = Buffer::zeroed();
        buf.type_ = BUF_TYPE_VIDEO_CAPTURE;
        buf.memory = MEMORY_MMAP;
        // SAFETY: `VIDIOC_DQBUF` takes a `struct v4l2_buffer`, mirrored by `Buffer`.
        match unsafe { update::<VIDIOC_DQBUF, _>(self.device.fd.as_fd(), &mut buf) } {
            Ok(()) => {}
            Err(Errno::AGAIN) => return Ok(None),
            Err(e) => return Err(e),
        }
        let Some(queued) = self.queued.get_mut(buf.index as usize) else {
            return Err(Errno::RANGE);
        };
        *queued = false;
        let sec = u64::try_from(buf.timestamp.sec).unwrap_or(0);
        let usec = u64::try_from(buf.timestamp.usec).unwrap_or(0);
        Ok(Some(Dequeued {
            index: buf.index,
            bytesused: buf.bytesused,
            flags: buf.flags,
            sequence: buf.sequence,
            timestamp_us: sec.saturating_mul(1_000_000).saturating_add(usec),
        }))
    }

    /// Hands buffer `index` back to the driver (`VIDIOC_QBUF`); a no-op if it is queued already.
    pub fn requeue(&mut self, index: u32) -> Result<(), Errno> {
        match self.queued.get(index as usize) {
            None => return Err(Errno::RANGE),
            Some(true) => return Ok(()),
            Some(false) => {}
        }
        let mut buf = Buffer::zeroed();
        buf.index = index;
        buf.type_ = BUF_TYPE_VIDEO_CAPTURE;
        buf.memory = MEMORY_MMAP;
        // SAFETY: `VIDIOC_QBUF` takes a `struct v4l2_buffer`, mirrored by `Buffer`.
        unsafe { update::<VIDIOC_QBUF, _>(self.device.fd.as_fd(), &mut buf) }?;
        self.queued[index as usize] = true;
        Ok(())
    }

    /// The first `len` bytes (at most the buffer's size) of dequeued buffer `index`; `None` if
    /// the buffer is queued (the driver may be writing it) or does not exist.
    pub fn bytes(&self, index: u32, len: usize) -> Option<&[u8]> {
        let i = index as usize;
        if *self.queued.get(i)? {
            return None;
        }
        let map = &self.maps[i];
        // SAFETY: the mapping is live for as long as `self` (unmapped only on drop) and is
        // `map.len` readable bytes; the buffer is dequeued, so the driver does not write it, and
        // it stays dequeued while the slice lives because requeueing needs `&mut self`.
        Some(unsafe { std::slice::from_raw_parts(map.ptr.as_ptr().cast::<u8>(), len.min(map.len)) })
    }
}

impl Drop for Stream {
    fn drop(&mut self) {
        if self.streaming {
            // Stops the device and takes every buffer back from the driver before the mappings go.
            let _ = stream_switch::<VIDIOC_STREAMOFF>(self.device.fd.as_fd());
        }
    }
}

#[cfg(all(
    test,
    target_pointer_width = "64",
    any(target_arch = "x86_64", target_arch = "aarch64")
))]
mod tests {
    use super::*;

    /// The opcodes as `linux/videodev2.h` computes them on 64-bit x86 and ARM (from the header's
    /// `_IOR`/`_IOWR` with the kernel's struct sizes): a layout off by one byte changes them.
    #[test]
    fn opcodes_match_the_kernel_header() {
        let expected: [(Opcode, u32); 12] = [
            (VIDIOC_QUERYCAP, 0x8068_5600),
            (VIDIOC_ENUM_FMT, 0xc040_5602),
            (VIDIOC_S_FMT, 0xc0d0_5605),
            (VIDIOC_REQBUFS, 0xc014_5608),
            (VIDIOC_QUERYBUF, 0xc058_5609),
            (VIDIOC_QBUF, 0xc058_560f),
            (VIDIOC_DQBUF, 0xc058_5611),
            (VIDIOC_STREAMON, 0x4004_5612),
            (VIDIOC_STREAMOFF, 0x4004_5613),
            (VIDIOC_S_PARM, 0xc0cc_5616),
            (VIDIOC_S_CTRL, 0xc008_561c),
            (VIDIOC_ENUM_FRAMESIZES, 0xc02c_564a),
        ];
        for (i, (opcode, want)) in expected.into_iter().enumerate() {
            assert_eq!(opcode as u64, u64::from(want), "opcode {i}");
        }
    }

    #[test]
    fn union_members_sit_where_the_kernel_puts_them() {
        // `v4l2_format.fmt` after 4 bytes of padding; `v4l2_buffer.timestamp` at 24 and `m` at 64.
        assert_eq!(std::mem::offset_of!(Format, pix), 8);
        assert_eq!(std::mem::offset_of!(Buffer, timestamp), 24);
        assert_eq!(std::mem::offset_of!(Buffer, sequence), 56);
        assert_eq!(std::mem::offset_of!(Buffer, m), 64);
        assert_eq!(std::mem::offset_of!(Buffer, length), 72);
        assert_eq!(std::mem::offset_of!(StreamParm, numerator), 12);
    }
}
