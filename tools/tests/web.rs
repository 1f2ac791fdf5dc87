//! The live view (`--web`, docs/live-view.md) through the binary: the page over HTTP, the
//! snapshots over the WebSocket, the token on a non-loopback bind, and bad addresses.

mod common;

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use common::{assert_one_error_line, curve_frames, scratch, tree};
use tungstenite::Message;

/// A `trajguide ... --web ...` running in the background; killed when dropped.
struct Sim {
    child: Child,
    /// `host:port` of the page, as the banner printed it (0.0.0.0 replaced by 127.0.0.1).
    addr: String,
    token: Option<String>,
}

impl Sim {
    fn start(web: &str, extra: &[&str]) -> Sim {
        let mut args = vec!["sim", "--web", web];
        args.extend(extra);
        Sim::spawn(&args)
    }

    /// Any `trajguide` command line that has `--web` in it.
    fn spawn(args: &[&str]) -> Sim {
        let mut child = Command::new(env!("CARGO_BIN_EXE_trajguide"))
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("run trajguide");
        let mut err = BufReader::new(child.stderr.take().unwrap());
        let mut line = String::new();
        loop {
            line.clear();
            assert!(err.read_line(&mut line).unwrap() > 0, "no banner");
            if line.starts_with("live view: ") {
                break;
            }
        }
        std::thread::spawn(move || std::io::copy(&mut err, &mut std::io::sink()));
        let url = line["live view: http://".len()..]
            .split_whitespace()
            .next()
            .unwrap();
        let (addr, rest) = url.split_once('/').unwrap();
        let token = rest.strip_prefix("?token=").map(str::to_owned);
        Sim {
            child,
            addr: addr.replace("0.0.0.0", "127.0.0.1"),
            token,
        }
    }

    /// The query that carries the token, if there is one.
    fn query(&self) -> String {
        self.token
            .as_ref()
            .map_or(String::new(), |t| format!("?token={t}"))
    }

    /// What the process printed on stdout, after it ended by itself within `limit` (it is
    /// killed and the test fails otherwise).
    fn finish_within(mut self, limit: Duration) -> String {
        let pid = self.child.id();
        let done = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let flag = done.clone();
        std::thread::spawn(move || {
            let give_up = Instant::now() + limit;
            while Instant::now() < give_up {
                if flag.load(std::sync::atomic::Ordering::Relaxed) {
                    return;
                }
                std::thread::sleep(Duration::from_millis(100));
            }
            let _ = Command::new("kill").arg(pid.to_string()).status();
        });
        let out = self.finish_inner();
        done.store(true, std::sync::atomic::Ordering::Relaxed);
        out
    }

    /// What the process printed on stdout, after it ended by itself.
    fn finish(self) -> String {
        self.finish_within(Duration::from_secs(300))
    }

    fn finish_inner(&mut self) -> String {
        let mut out = String::new();
        self.child
            .stdout
            .take()
            .unwrap()
            .read_to_string(&mut out)
            .unwrap();
        assert!(self.child.wait().unwrap().success(), "{out}");
        out
    }
}

impl Drop for Sim {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A GET with the given Host (and Origin): the status code and the body.
fn get(addr: &str, path: &str, host: &str, origin: Option<&str>) -> (u16, String) {
    let mut s = TcpStream::connect(addr).unwrap();
    let origin = origin.map_or(String::new(), |o| format!("Origin: {o}\r\n"));
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: {host}\r\n{origin}Connection: close\r\n\r\n"
    )
    .unwrap();
    let mut reply = String::new();
    s.read_to_string(&mut reply).unwrap();
    let code = reply[9..12].parse().unwrap();
    let body = reply
        .split_once("\r\n\r\n")
        .map_or("", |(_, b)| b)
        .to_owned();
    (code, body)
}

/// The socket's port, from the page.
fn ws_port(page: &str) -> u16 {
    let i = page.find("/ws\"").expect("socket address in the page");
    let start = page[..i].rfind(':').unwrap() + 1;
    page[start..i].parse().unwrap()
}

type Socket = tungstenite::WebSocket<tungstenite::stream::MaybeTlsStream<TcpStream>>;

fn socket(sim: &Sim, query: &str) -> Result<Socket, tungstenite::Error> {
    let (code, page) = get(&sim.addr, &format!("/{}", sim.query()), &sim.addr, None);
    assert_eq!(code, 200, "{page}");
    let port = ws_port(&page);
    tungstenite::connect(format!("ws://127.0.0.1:{port}/ws{query}")).map(|(ws, _)| ws)
}

/// The next status (JSON) and the JPEG that follows it.
fn next_snapshot(ws: &mut Socket) -> (serde_json::Value, Vec<u8>) {
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        assert!(Instant::now() < deadline, "no snapshot");
        if let Message::Text(t) = ws.read().unwrap() {
            let status: serde_json::Value = serde_json::from_str(t.as_str()).unwrap();
            let Message::Binary(jpeg) = ws.read().unwrap() else {
                panic!("no frame after {status}");
            };
            return (status, jpeg.to_vec());
        }
    }
}

#[test]
fn the_page_is_served_and_the_socket_streams_snapshots() {
    let sim = Sim::start("127.0.0.1:0", &["--seconds", "30"]);
    let (code, page) = get(&sim.addr, "/", &sim.addr, None);
    assert_eq!(code, 200);
    assert!(page.contains("trajguide live view") && page.contains("id=\"stop\""));
    assert_eq!(get(&sim.addr, "/nothing", &sim.addr, None).0, 404);
    let mut ws = socket(&sim, "").unwrap();
    let (status, jpeg) = next_snapshot(&mut ws);
    assert_eq!(status["mode"], "sim");
    assert!(
        status["state"].is_string() && status["rpm"].is_array(),
        "{status}"
    );
    assert!(status["cte_m"].as_f64().unwrap().abs() < 0.2, "{status}");
    let grid = status["grid"].as_array().unwrap();
    assert_eq!(grid.len(), 32);
    assert!(grid.iter().all(|r| r.as_str().unwrap().len() == 32));
    assert!(
        grid.iter().any(|r| r.as_str().unwrap().contains('1')),
        "{status}"
    );
    let img = image::load_from_memory(&jpeg).unwrap();
    assert_eq!((img.width(), img.height()), (320, 240));
    // Newer snapshots keep coming, in order, about at the camera's rate (6 fps).
    let t0 = Instant::now();
    let (a, _) = next_snapshot(&mut ws);
    let (b, _) = next_snapshot(&mut ws);
    assert!(b["seq"].as_u64() > a["seq"].as_u64() && b["t_s"].as_f64() > a["t_s"].as_f64());
    assert!(t0.elapsed() < Duration::from_secs(3));
    // The stop button ends a run that takes no teleop, long before its 30 s.
    send(&mut ws, r#"{"key":"stop"}"#);
    let text = sim.finish();
    assert!(text.contains("stopped by the observer"), "{text}");
    assert!(t0.elapsed() < Duration::from_secs(10));
}

#[test]
fn a_loopback_bind_refuses_other_hosts_and_other_sites() {
    let sim = Sim::start("127.0.0.1:0", &["--seconds", "30"]);
    // DNS rebinding: a name that is not ours.
    assert_eq!(get(&sim.addr, "/", "evil.example:8080", None).0, 403);
    // A socket opened by another site's page.
    let (_, page) = get(&sim.addr, "/", &sim.addr, None);
    let port = ws_port(&page);
    let mut req = tungstenite::client::IntoClientRequest::into_client_request(format!(
        "ws://127.0.0.1:{port}/ws"
    ))
    .unwrap();
    req.headers_mut()
        .insert("Origin", "http://evil.example".parse().unwrap());
    match tungstenite::connect(req) {
        Err(tungstenite::Error::Http(r)) => assert_eq!(r.status(), 403),
        other => panic!("a foreign origin was let in: {:?}", other.map(|_| ())),
    }
    // The page's own origin is fine.
    let mut req = tungstenite::client::IntoClientRequest::into_client_request(format!(
        "ws://127.0.0.1:{port}/ws"
    ))
    .unwrap();
    let own = format!("http://{}", sim.addr);
    req.headers_mut().insert("Origin", own.parse().unwrap());
    assert!(tungstenite::connect(req).is_ok());
}

#[test]
fn a_non_loopback_bind_needs_the_token_on_every_request_and_socket() {
    let sim = Sim::start("0.0.0.0:0", &["--seconds", "30"]);
    let token = sim.token.clone().expect("a token is printed");
    assert_eq!(token.len(), 32);
    let host = sim.addr.clone();
    assert_eq!(get(&sim.addr, "/", &host, None).0, 403);
    assert_eq!(get(&sim.addr, "/?token=0123", &host, None).0, 403);
    let (code, page) = get(&sim.addr, &format!("/?token={token}"), &host, None);
    assert_eq!(code, 200);
    let port = ws_port(&page);
    for query in [String::new(), "?token=wrong".into()] {
        match tungstenite::connect(format!("ws://127.0.0.1:{port}/ws{query}")) {
            Err(tungstenite::Error::Http(r)) => assert_eq!(r.status(), 403),
            other => panic!("{query:?} was let in: {:?}", other.map(|_| ())),
        }
    }
    let mut ws = socket(&sim, &format!("?token={token}")).unwrap();
    let (status, _) = next_snapshot(&mut ws);
    assert_eq!(status["mode"], "sim");
}

#[test]
fn bad_addresses_and_a_port_in_use_are_one_error_line() {
    let d = scratch("web-bad");
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let in_use = taken.local_addr().unwrap().to_string();
    assert_one_error_line(
        &[
            (&["sim", "--web", "localhost"], "is not IP:PORT"),
            (&["sim", "--web", "127.0.0.1:99999"], "is not IP:PORT"),
            (&["sim", "--web", ""], "is not IP:PORT"),
            (&["sim", "--web", in_use.as_str()], "--web"),
            // An address this machine does not have (TEST-NET-3).
            (&["sim", "--web", "203.0.113.7:8080"], "--web"),
        ],
        &d,
    );
    let o = common::trajguide(&["sim", "--web", "nonsense"], &d);
    assert_eq!(o.status.code(), Some(2));
    let o = common::trajguide(&["sim", "--web", in_use.as_str()], &d);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        common::stderr(&o).contains("in use"),
        "{}",
        common::stderr(&o)
    );
}

/// What a page costs the loop, by mechanism rather than by wall-clock step times (those are
/// measured in docs/live-view.md; on two shared cores a timed bound fails by chance): the
/// loop copies a frame only when [`Viewer::wants_frame`] says the encoder will take it, and
/// the encoder takes at most `MAX_VIEW_FPS` (10) a second. Here a loop far faster than the
/// camera asks every 2 ms for 3 s, with one page reading and one that never reads.
#[test]
fn the_loop_copies_at_most_ten_frames_a_second_for_the_pages() {
    use trajguide_tools::web::{MAX_VIEW_FPS, Picture, Snapshot, View, Viewer};
    let tree = trajguide_tools::assets::default_tree("red")
        .unwrap()
        .trees()[0]
        .clone();
    let view = View {
        config: trajguide_core::Config::default(),
        tree,
        teleop: false,
    };
    let viewer = Viewer::start("127.0.0.1:0".parse().unwrap(), view).unwrap();
    let url = viewer
        .url()
        .trim_start_matches("http://")
        .trim_end_matches('/');
    let (code, page) = get(url, "/", url, None);
    assert_eq!(code, 200);
    let ws_url = format!("ws://127.0.0.1:{}/ws", ws_port(&page));
    let _stalled = tungstenite::connect(&ws_url).unwrap();
    let (mut ws, _) = tungstenite::connect(&ws_url).unwrap();
    let reader = std::thread::spawn(move || {
        let mut pictures = 0u32;
        while let Ok(m) = ws.read() {
            pictures += matches!(m, Message::Binary(_)) as u32;
        }
        pictures
    });
    let deadline = Instant::now() + Duration::from_secs(10);
    while viewer.viewers() < 2 {
        assert!(Instant::now() < deadline, "the pages never counted");
        std::thread::sleep(Duration::from_millis(10));
    }
    let (w, h) = (64, 48);
    let started = Instant::now();
    let (mut asked, mut copied) = (0u32, 0u32);
    while started.elapsed() < Duration::from_secs(3) {
        asked += 1;
        let picture = viewer.wants_frame().then(|| {
            copied += 1;
            Picture {
                data: vec![128; w * h * 3],
                width: w,
                height: h,
                format: trajguide_core::PixelFormat::Rgb888,
            }
        });
        viewer.publish(Snapshot {
            picture,
            ..Snapshot::default()
        });
        std::thread::sleep(Duration::from_millis(2));
    }
    let took = started.elapsed().as_secs_f32();
    drop(viewer);
    let pictures = reader.join().unwrap();
    println!("{copied} frames copied of {asked} steps in {took:.2} s; the page got {pictures}");
    assert!(
        copied >= 3 && pictures >= 1,
        "{copied} copied, {pictures} shown"
    );
    assert!(
        copied as f32 <= MAX_VIEW_FPS * took + 2.0,
        "{copied} frames copied in {took:.2} s"
    );
    assert!(pictures <= copied, "{pictures} shown of {copied}");
    assert!(asked > 10 * copied, "{asked} steps, {copied} copies");
}

/// A page that never reads its socket must not hold the simulated run up: the run ends by
/// itself, with every frame taken and timed, while a second page keeps being served.
#[test]
fn a_stalled_page_holds_the_loop_up_nowhere() {
    let sim = Sim::start("127.0.0.1:0", &["--seconds", "10", "--fps", "15"]);
    let _stalled = socket(&sim, "").unwrap();
    std::thread::sleep(Duration::from_secs(2));
    let mut ws = socket(&sim, "").unwrap();
    let mut pictures = 0;
    while let Ok(m) = ws.read() {
        pictures += matches!(m, Message::Binary(_)) as u32;
    }
    let out = sim.finish_within(Duration::from_secs(120));
    println!("{out}\n{pictures} pictures");
    assert!(pictures > 10, "{pictures} pictures");
    let number_before = |text: &str, word: &str| -> u32 {
        let i = text
            .find(word)
            .unwrap_or_else(|| panic!("no {word:?} in {text}"));
        text[..i]
            .split_whitespace()
            .last()
            .unwrap()
            .parse()
            .unwrap()
    };
    let frames = number_before(&out, " frames)");
    let line = out
        .lines()
        .find(|l| l.starts_with("loop step with a frame"))
        .unwrap();
    let timed: u32 = line
        .split(" over ")
        .skip(1)
        .map(|s| s.split(' ').next().unwrap().parse::<u32>().unwrap())
        .sum();
    assert!(frames >= 140, "{out}");
    assert_eq!(timed, frames, "{out}");
}

/// Waits for a status that satisfies `want`; the status and when it came.
fn wait_for(
    ws: &mut Socket,
    what: &str,
    mut want: impl FnMut(&serde_json::Value) -> bool,
) -> (serde_json::Value, Instant) {
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        assert!(Instant::now() < deadline, "never saw {what}");
        if let Message::Text(t) = ws.read().unwrap() {
            let s: serde_json::Value = serde_json::from_str(t.as_str()).unwrap();
            if want(&s) {
                return (s, Instant::now());
            }
        }
    }
}

/// [`wait_for`] on `watch` while `driver` sends the page's heartbeat after every message.
fn wait_alive(
    watch: &mut Socket,
    driver: &mut Socket,
    what: &str,
    want: impl Fn(&serde_json::Value) -> bool,
) -> serde_json::Value {
    wait_for(watch, what, |s| {
        let _ = driver.send(Message::text(r#"{"alive":true}"#));
        want(s)
    })
    .0
}

/// The latest a deadman may be seen, in ms after the last message: 0.4 s, then up to two
/// loop periods (the loop polls the page once per cycle; a loaded machine stretches the
/// period, which `latency_ms` shows) and 100 ms of margin.
fn within(s: &serde_json::Value) -> u64 {
    let period =
        (1000.0 / s["fps"].as_f64().unwrap().max(5.0)).max(s["latency_ms"].as_f64().unwrap());
    400 + (2.0 * period) as u64 + 100
}

fn now_ms() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_millis() as u64
}

fn direction(s: &serde_json::Value) -> Option<(f64, f64)> {
    let d = s["direction"].as_array()?;
    Some((d[0].as_f64()?, d[1].as_f64()?))
}

fn send(ws: &mut Socket, msg: &str) {
    ws.send(Message::text(msg.to_owned())).unwrap();
}

/// `sim --controller teleop`: keys from a page latch the command as the terminal's do; a page
/// that goes silent is stopped by the deadman 0.4 s after its last message (and not
/// before: within 0.5 s of its going), one that closes at once.
#[test]
fn teleop_drives_and_the_deadman_stops_a_page_that_goes_away() {
    let sim = Sim::start(
        "127.0.0.1:0",
        &["--controller", "teleop", "--seconds", "120", "--fps", "30"],
    );
    let mut watch = socket(&sim, "").unwrap();
    let mut driver = socket(&sim, "").unwrap();
    wait_for(&mut watch, "teleop offered", |s| {
        s["teleop"] == true && s["state"] == "following"
    });
    for _ in 0..3 {
        send(&mut driver, r#"{"key":"up"}"#);
    }
    send(&mut driver, r#"{"key":"left"}"#);
    // The page's heartbeat goes on while we wait (the deadman would stop it otherwise).
    let s = wait_alive(&mut watch, &mut driver, "the latched command", |s| {
        direction(s).is_some_and(|(l, a)| (l - 0.3).abs() < 1e-6 && (a - 0.1).abs() < 1e-6)
    });
    // Forward and to the left: both wheels turn, the right one faster (the shaper ramps
    // them up at the robot's acceleration limit).
    let left_turn = |s: &serde_json::Value| {
        let (l, r) = (s["rpm"][0].as_f64().unwrap(), s["rpm"][1].as_f64().unwrap());
        l > 0.5 && r > l + 0.5
    };
    assert!(direction(&s).is_some());
    wait_alive(&mut watch, &mut driver, "a left turn", left_turn);
    // A last heartbeat, then silence: the page froze (its socket stays open). Times are the
    // loop's own (`command_ms`, when it changed the command), not when the view reached us.
    send(&mut driver, r#"{"alive":true}"#);
    let (silent, silent_at) = (now_ms(), Instant::now());
    let (zero, seen) = wait_for(&mut watch, "the deadman", |s| {
        direction(s) == Some((0.0, 0.0))
    });
    let fired = zero["command_ms"].as_u64().unwrap() - silent;
    let (s, _) = wait_for(&mut watch, "stopped wheels", |s| {
        s["rpm"][0].as_f64() == Some(0.0) && s["rpm"][1].as_f64() == Some(0.0)
    });
    let wheels = s["wall_ms"].as_u64().unwrap() - silent;
    println!(
        "deadman: command zeroed {fired} ms, wheels at 0 rpm {wheels} ms after the last message \
         (the page saw it {} ms after)",
        (seen - silent_at).as_millis()
    );
    assert!(fired >= 350, "fired early: {fired} ms");
    // 0.4 s, then the frame that shows it (the sim polls the page once per frame) and a
    // margin for a loaded machine.
    assert!(fired <= within(&zero), "{fired} ms");
    // A page that is closed stops at once.
    send(&mut driver, r#"{"key":"up"}"#);
    wait_alive(&mut watch, &mut driver, "moving again", |s| {
        direction(s).is_some_and(|(l, _)| l > 0.05)
    });
    driver.close(None).unwrap();
    let _ = driver.flush();
    let closed = now_ms();
    let (s, _) = wait_for(&mut watch, "the stop on close", |s| {
        direction(s) == Some((0.0, 0.0))
    });
    let zeroed = s["command_ms"].as_u64().unwrap() - closed;
    println!("closed page: command zeroed {zeroed} ms after the close");
    assert!(zeroed < 200, "{zeroed} ms");
    // A watching page cannot steer a run that takes no teleop: see the unit tests of
    // web::teleop; here, a bad message is answered, not obeyed.
    send(&mut watch, r#"{"key":"jump"}"#);
    let reply = loop {
        if let Message::Text(t) = watch.read().unwrap()
            && t.as_str().contains("error")
        {
            break t.to_string();
        }
    };
    assert!(reply.contains("unknown key"), "{reply}");
}

#[test]
fn teleop_needs_the_page() {
    let d = scratch("web-teleop");
    assert_one_error_line(
        &[
            (&["sim", "--controller", "teleop"], "--web"),
            (
                &[
                    "record", "--camera", "none", "--motor", "none", "--teleop", "web", "--output",
                    "o.csv",
                ],
                "--teleop web",
            ),
        ],
        &d,
    );
}

/// `record --web --teleop web`: the page steers (keys latch, the deadman zeroes), pauses and
/// resumes the recording, marks rows bad and ends it; the rows follow.
#[test]
fn record_is_steered_paused_and_ended_from_the_page() {
    let d = scratch("web-record");
    let (frames, _) = curve_frames(&d, 4);
    let out = d.join("run.csv");
    let sim = Sim::spawn(&[
        "record",
        "--camera",
        frames.to_str().unwrap(),
        "--loop",
        "--fps",
        "20",
        "--motor",
        "none",
        "--teleop",
        "web",
        "--web",
        "127.0.0.1:0",
        "--output",
        out.to_str().unwrap(),
    ]);
    let mut watch = socket(&sim, "").unwrap();
    let mut page = socket(&sim, "").unwrap();
    // The first snapshots may be from before the socket opened: without a frame.
    let (s, _) = wait_for(&mut watch, "recording", |s| s["grid"].is_array());
    assert_eq!(
        (&s["mode"], &s["recording"]),
        (&"record".into(), &true.into()),
        "{s}"
    );
    send(&mut page, r#"{"key":"up"}"#);
    send(&mut page, r#"{"key":"up"}"#);
    wait_alive(&mut watch, &mut page, "the latched command", |s| {
        direction(s).is_some_and(|(l, a)| (l - 0.2).abs() < 1e-6 && a == 0.0)
            && s["rpm"][0].as_f64() > Some(1.0)
    });
    // Silence: the deadman zeroes the command, as in `sim`, within the loop's 20 ms.
    send(&mut page, r#"{"alive":true}"#);
    let silent = now_ms();
    let (s, _) = wait_for(&mut watch, "the deadman", |s| {
        direction(s) == Some((0.0, 0.0))
    });
    let fired = s["command_ms"].as_u64().unwrap() - silent;
    println!("record: deadman zeroed the wheels {fired} ms after the last message");
    assert!(fired >= 350 && fired <= within(&s), "{fired} ms");
    assert_eq!(
        s["rpm"][0].as_f64(),
        Some(0.0),
        "record sends the command as is: {s}"
    );
    send(&mut page, r#"{"joy":[0.5,0.5]}"#);
    wait_alive(&mut watch, &mut page, "the joystick", |s| {
        direction(s) == Some((0.5, 0.5))
    });
    send(&mut page, r#"{"record":false}"#);
    wait_alive(&mut watch, &mut page, "paused", |s| s["recording"] == false);
    let paused = Instant::now();
    wait_alive(&mut watch, &mut page, "a while", |_| {
        paused.elapsed() > Duration::from_millis(300)
    });
    send(&mut page, r#"{"record":true}"#);
    wait_alive(&mut watch, &mut page, "resumed", |s| s["recording"] == true);
    send(&mut page, r#"{"key":"quit"}"#);
    let text = sim.finish();
    assert!(text.contains("quit key"), "{text}");
    let csv = std::fs::read_to_string(&out).unwrap();
    let rows: Vec<(f32, f32, f32)> = csv
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<f32> = l
                .rsplitn(5, ',')
                .map(|x| x.parse().unwrap_or(f32::NAN))
                .collect();
            (f[3], f[2], f[1])
        })
        .collect();
    // Forward rows (after the ups), stopped rows (after the deadman), and the joystick's.
    assert!(
        rows.iter().any(|r| r.0 == 1.0 && r.1 == 0.0),
        "no forward row"
    );
    assert!(
        rows.iter().any(|r| r.0 == 0.0 && r.1 == 0.0),
        "no stopped row"
    );
    let half = 0.5f32.sqrt();
    assert!(
        rows.iter()
            .any(|r| (r.0 - half).abs() < 1e-4 && (r.1 - half).abs() < 1e-4)
    );
    // The pause left a gap of at least 0.3 s in the times.
    let gap = rows.windows(2).map(|w| w[1].2 - w[0].2).fold(0.0, f32::max);
    assert!(gap >= 0.3, "largest gap {gap} s");
}

/// `drive --web`: the live view of the robot's loop, and its stop button ends the run (the
/// motors stop as on Ctrl-C); teleop is refused.
#[test]
fn drive_shows_the_loop_and_stops_on_the_page_button() {
    let d = scratch("web-drive");
    let (frames, _) = curve_frames(&d, 4);
    let tree = tree();
    let sim = Sim::spawn(&[
        "drive",
        "--camera",
        frames.to_str().unwrap(),
        "--loop",
        "--motor",
        "none",
        "--model",
        "baseline",
        "--tree",
        &tree,
        "--web",
        "127.0.0.1:0",
    ]);
    let mut page = socket(&sim, "").unwrap();
    let (s, _) = wait_for(&mut page, "the drive's view", |s| {
        s["mode"] == "drive" && s["state"] == "following" && s["rpm"][0].as_f64() > Some(0.0)
    });
    assert!(s["grid"].is_array() && s["fps"].as_f64() > Some(0.0), "{s}");
    send(&mut page, r#"{"key":"up"}"#);
    let reply = loop {
        if let Message::Text(t) = page.read().unwrap()
            && t.as_str().contains("error")
        {
            break t.to_string();
        }
    };
    assert!(reply.contains("only stop"), "{reply}");
    send(&mut page, r#"{"key":"stop"}"#);
    let text = sim.finish();
    assert!(
        text.contains("stopped: the stop button on the page"),
        "{text}"
    );
}

/// `capture --web` shows the frames and its stop button ends the capture, keeping what it
/// wrote.
#[test]
fn capture_shows_the_frames_and_stops_on_the_page_button() {
    let d = scratch("web-capture");
    let (frames, _) = curve_frames(&d, 8);
    let out = d.join("shots");
    let sim = Sim::spawn(&[
        "capture",
        "--camera",
        frames.to_str().unwrap(),
        "--output",
        out.to_str().unwrap(),
        "--count",
        "8",
        "--every",
        "0",
        "--fps",
        "2",
        "--web",
        "127.0.0.1:0",
    ]);
    let mut page = socket(&sim, "").unwrap();
    let (s, _) = wait_for(&mut page, "the capture's view", |s| s["mode"] == "capture");
    assert!(s["state"].as_str().unwrap().starts_with("captured"), "{s}");
    send(&mut page, r#"{"key":"stop"}"#);
    let text = sim.finish();
    assert!(text.contains("stopped from the page"), "{text}");
}
