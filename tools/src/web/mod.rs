//! The live view and browser teleop (`--web [ADDR]`, `docs/live-view.md`).
//!
//! The loop hands a [`Snapshot`] to [`Viewer::publish`] once per camera frame and reads the
//! page's commands with [`Viewer::teleop`]; neither call waits on the network. Behind them:
//!
//! - [`snapshot`] — what the loop shows, and the slot that keeps only the newest;
//! - [`auth`] — the token and the checks every request and socket pass;
//! - [`teleop`] — the page's keys, joystick and switches, and the deadman;
//! - [`robot`] — the live view of `drive`, `record` and `capture` (frame copies, telemetry);
//! - [`sim`] — the live view of a simulated run (real-time pacing, latency);
//! - `encode` — one thread that turns the newest snapshot into the page's JSON and JPEG;
//! - `server` — the page over HTTP (tiny_http), the data over a WebSocket (tungstenite) on a
//!   second port of the same address, one thread per open page.

pub mod auth;
mod encode;
pub mod robot;
mod server;
pub mod sim;
pub mod snapshot;
pub mod teleop;

use std::net::SocketAddr;
use std::sync::atomic::Ordering;

use anyhow::Result;
use trajguide_core::{Config, Tree};

pub use encode::MAX_VIEW_FPS;
pub use snapshot::{Picture, Snapshot, Status};
pub use teleop::{DEADMAN, Input, Teleop};

/// The address `--web` means when it is given without one.
pub const DEFAULT_ADDR: &str = "127.0.0.1:8080";

/// `--web [ADDR]`, shared by `sim`, `drive`, `record` and `capture`.
#[derive(clap::Args, Clone, Debug, Default)]
pub struct WebArgs {
    /// Serve the live view on ADDR (IP:PORT; 127.0.0.1:8080 when given alone). An address
    /// that is not loopback needs the token printed at start (docs/live-view.md).
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = DEFAULT_ADDR, value_parser = parse_addr)]
    pub web: Option<SocketAddr>,
}

/// `IP:PORT` (`[v6]:PORT` for IPv6).
pub fn parse_addr(s: &str) -> Result<SocketAddr, String> {
    s.parse().map_err(|_| {
        format!("`{s}` is not IP:PORT (e.g. 127.0.0.1:8080, 0.0.0.0:8080 or [::1]:8080)")
    })
}

/// What the page's picture is made with: the run's preprocessing and colour tree.
#[derive(Clone, Debug)]
pub struct View {
    /// The preprocessing (the grid, the region of interest).
    pub config: Config,
    /// The tree whose mask is tinted in.
    pub tree: Tree,
    /// Whether the run takes teleop from the page (otherwise only stop).
    pub teleop: bool,
}

/// The running live view; dropping it closes every page and stops its threads.
pub struct Viewer {
    server: server::Server,
    url: String,
}

impl Viewer {
    /// Binds `addr` (the page) and a second port on the same IP (the socket) and starts the
    /// threads. A port in use or an address this machine does not have is an error naming
    /// `--web`.
    pub fn start(addr: SocketAddr, view: View) -> Result<Viewer> {
        let server = server::Server::start(addr, view)?;
        let a = server.http_addr;
        let url = match &server.shared.access.token {
            Some(t) => format!("http://{a}/?token={t}"),
            None => format!("http://{a}/"),
        };
        Ok(Viewer { server, url })
    }

    /// The page's address, with its token when it needs one.
    pub fn url(&self) -> &str {
        &self.url
    }

    /// The address the page is served on.
    pub fn addr(&self) -> SocketAddr {
        self.server.http_addr
    }

    /// The line to print at start.
    pub fn banner(&self) -> String {
        let a = self.addr();
        let mut s = format!("live view: {}", self.url);
        if a.ip().is_unspecified() {
            s.push_str(" (with this machine's address for the 0.0.0.0)");
        }
        s
    }

    /// Leaves `snap` for the pages; never waits on them.
    pub fn publish(&self, snap: Snapshot) {
        self.server.shared.snapshots.publish(snap);
    }

    /// Whether a snapshot published now would be shown: a page is open and the encoder is
    /// free. The loop copies a frame only then (at most 10 a second, not one per frame).
    pub fn wants_frame(&self) -> bool {
        self.viewers() > 0 && self.server.shared.ready.load(Ordering::Relaxed)
    }

    /// Pages open now.
    pub fn viewers(&self) -> usize {
        self.server.shared.viewers.load(Ordering::Relaxed)
    }

    /// The page's commands.
    pub fn teleop(&self) -> &Teleop {
        &self.server.shared.teleop
    }
}
