//! The threads behind the page: HTTP (tiny_http) for the page itself, a WebSocket listener
//! (tungstenite) on a second port of the same address for the live data, one encoder, and one
//! thread per open page. None of them is ever waited on by the loop.

use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use anyhow::{Context, Result, anyhow};
use tungstenite::handshake::server::{ErrorResponse, Request, Response};
use tungstenite::{Message, WebSocket};

use super::View;
use super::auth::Access;
use super::encode::{self, Encoded};
use super::snapshot::{Slot, Snapshot};
use super::teleop::Teleop;

/// The page, with `__WS_PORT__` where the socket's port goes.
const PAGE: &str = include_str!("../../web/index.html");

/// How often an idle page thread looks for a new snapshot or command.
const POLL: Duration = Duration::from_millis(20);

/// What the threads share.
pub(super) struct Shared {
    pub snapshots: Slot<Snapshot>,
    pub encoded: Slot<Encoded>,
    pub viewers: AtomicUsize,
    /// The encoder will take the next snapshot (it is not busy, nor pausing between two).
    pub ready: AtomicBool,
    pub stop: AtomicBool,
    pub access: Access,
    pub view: View,
    pub teleop: Teleop,
    page: String,
}

/// The running server; dropping it stops every thread.
pub(super) struct Server {
    pub shared: Arc<Shared>,
    pub http_addr: SocketAddr,
    threads: Vec<JoinHandle<()>>,
}

impl Server {
    pub fn start(addr: SocketAddr, view: View) -> Result<Server> {
        let http = TcpListener::bind(addr).with_context(|| format!("--web {addr}"))?;
        let http_addr = http.local_addr()?;
        let ws = TcpListener::bind((addr.ip(), 0)).with_context(|| format!("--web {addr}"))?;
        let ws_port = ws.local_addr()?.port();
        ws.set_nonblocking(true)?;
        let http = tiny_http::Server::from_listener(http, None)
            .map_err(|e| anyhow!("--web {addr}: {e}"))?;
        let access = Access::for_bind(addr.ip(), http_addr.port())?;
        let shared = Arc::new(Shared {
            snapshots: Slot::default(),
            encoded: Slot::default(),
            viewers: AtomicUsize::new(0),
            ready: AtomicBool::new(true),
            stop: AtomicBool::new(false),
            access,
            teleop: Teleop::new(view.teleop),
            view,
            page: PAGE.replace("__WS_PORT__", &ws_port.to_string()),
        });
        let spawn = |name: &str, f: Box<dyn FnOnce() + Send>| {
            std::thread::Builder::new()
                .name(name.into())
                .spawn(f)
                .context("cannot start a web thread")
        };
        let s = shared.clone();
        let t_http = spawn("web-http", Box::new(move || serve_http(&http, &s)))?;
        let s = shared.clone();
        let t_ws = spawn("web-socket", Box::new(move || accept_sockets(&ws, &s)))?;
        let s = shared.clone();
        let t_enc = spawn("web-encode", Box::new(move || encode::run(&s)))?;
        Ok(Server {
            shared,
            http_addr,
            threads: vec![t_http, t_ws, t_enc],
        })
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

fn header<'a>(req: &'a tiny_http::Request, name: &'static str) -> Option<&'a str> {
    req.headers()
        .iter()
        .find(|h| h.field.equiv(name))
        .map(|h| h.value.as_str())
}

fn serve_http(server: &tiny_http::Server, shared: &Shared) {
    while !shared.stop.load(Ordering::Relaxed) {
        let req = match server.recv_timeout(Duration::from_millis(100)) {
            Ok(Some(req)) => req,
            Ok(None) => continue,
            Err(_) => break,
        };
        let text = |code: u16, body: &str| {
            tiny_http::Response::from_string(body.to_owned()).with_status_code(code)
        };
        let response = if !matches!(
            req.method(),
            tiny_http::Method::Get | tiny_http::Method::Head
        ) {
            text(405, "only GET")
        } else if let Err(why) =
            shared
                .access
                .check(req.url(), header(&req, "Host"), header(&req, "Origin"))
        {
            text(403, why)
        } else {
            let path = req.url().split('?').next().unwrap_or("");
            if path == "/" || path == "/index.html" {
                let mut r = text(200, &shared.page);
                for (k, v) in [
                    ("Content-Type", "text/html; charset=utf-8"),
                    ("Cache-Control", "no-store"),
                    ("Referrer-Policy", "no-referrer"),
                    ("X-Frame-Options", "DENY"),
                ] {
                    if let Ok(h) = tiny_http::Header::from_bytes(k, v) {
                        r.add_header(h);
                    }
                }
                r
            } else {
                text(404, "not found")
            }
        };
        let _ = req.respond(response);
    }
}

fn accept_sockets(listener: &TcpListener, shared: &Arc<Shared>) {
    while !shared.stop.load(Ordering::Relaxed) {
        match listener.accept() {
            Ok((stream, _)) => {
                let s = shared.clone();
                let _ = std::thread::Builder::new()
                    .name("web-page".into())
                    .spawn(move || page(stream, &s));
            }
            Err(_) => std::thread::sleep(Duration::from_millis(50)),
        }
    }
}

/// One open page: the newest snapshot out as soon as it is encoded (JSON text, then the JPEG),
/// commands in.
fn page(stream: TcpStream, shared: &Shared) {
    if stream.set_nonblocking(false).is_err()
        || stream
            .set_read_timeout(Some(Duration::from_secs(2)))
            .is_err()
        || stream
            .set_write_timeout(Some(Duration::from_secs(2)))
            .is_err()
    {
        return;
    }
    let check = |req: &Request, resp: Response| -> Result<Response, ErrorResponse> {
        let h = |name: &str| req.headers().get(name).and_then(|v| v.to_str().ok());
        let url = req.uri().to_string();
        match shared.access.check(&url, h("host"), h("origin")) {
            Ok(()) if url.split('?').next() == Some("/ws") => Ok(resp),
            Ok(()) => Err(refusal(404, "not found")),
            Err(why) => Err(refusal(403, why)),
        }
    };
    let Ok(mut ws) = tungstenite::accept_hdr(stream, check) else {
        return;
    };
    if ws.get_ref().set_read_timeout(Some(POLL)).is_err() {
        return;
    }
    shared.viewers.fetch_add(1, Ordering::SeqCst);
    let id = shared.teleop.connect();
    let _ = serve_page(&mut ws, shared, id);
    shared.teleop.disconnect(id);
    shared.viewers.fetch_sub(1, Ordering::SeqCst);
}

fn serve_page(
    ws: &mut WebSocket<TcpStream>,
    shared: &Shared,
    id: u64,
) -> Result<(), tungstenite::Error> {
    let mut seen = 0;
    loop {
        if shared.stop.load(Ordering::Relaxed) {
            let _ = ws.close(None);
            return ws.flush();
        }
        if let Some((n, e)) = shared.encoded.newer(seen) {
            seen = n;
            ws.send(Message::text(e.json.clone()))?;
            if let Some(jpeg) = &e.jpeg {
                ws.send(Message::binary(jpeg.clone()))?;
            }
        }
        match ws.read() {
            Ok(Message::Text(t)) => {
                if let Some(reply) = shared.teleop.command(id, t.as_str()) {
                    ws.send(Message::text(reply))?;
                }
            }
            Ok(Message::Close(_)) => return Ok(()),
            Ok(_) => {}
            Err(tungstenite::Error::Io(e))
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) => {}
            Err(e) => return Err(e),
        }
    }
}

fn refusal(code: u16, why: &str) -> ErrorResponse {
    let mut r = ErrorResponse::new(Some(why.to_owned()));
    *r.status_mut() = tungstenite::http::StatusCode::from_u16(code)
        .unwrap_or(tungstenite::http::StatusCode::FORBIDDEN);
    r
}
