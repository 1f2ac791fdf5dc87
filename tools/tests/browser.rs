//! The live view in a real browser: headless Chromium loads the page `sim --web` serves,
//! driven over the DevTools protocol. The screenshot must show a camera image and a grid
//! that are not blank, and an arrow key pressed in the page must change the wheel command the
//! simulator reports.
//!
//! Needs Debian's `chromium` (or `$CHROMIUM`); without one the test says so and passes, unless
//! `TRAJGUIDE_REQUIRE_CHROMIUM` is set (`.ci/run` sets it once it has installed Chromium).

mod common;

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::os::unix::process::CommandExt;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use rustix::process::{Pid, Signal, kill_process_group};
use serde_json::{Value, json};
use tungstenite::Message;

type Socket = tungstenite::WebSocket<tungstenite::stream::MaybeTlsStream<TcpStream>>;

/// A child in a process group of its own, killed with its group when dropped (Chromium starts
/// helpers).
struct Group(Child);

impl Drop for Group {
    fn drop(&mut self) {
        if let Some(pid) = Pid::from_raw(self.0.id() as i32) {
            let _ = kill_process_group(pid, Signal::KILL);
        }
        let _ = self.0.wait();
    }
}

fn spawn(cmd: &mut Command) -> Group {
    Group(
        cmd.stdin(Stdio::null())
            .process_group(0)
            .spawn()
            .expect("spawn"),
    )
}

/// The first line of `from` that starts with `prefix`, the rest of the stream drained.
fn line_starting(from: impl Read + Send + 'static, prefix: &str) -> String {
    let mut r = BufReader::new(from);
    let mut line = String::new();
    loop {
        line.clear();
        assert!(r.read_line(&mut line).unwrap() > 0, "no line `{prefix}...`");
        if let Some(i) = line.find(prefix) {
            let found = line[i..].trim().to_owned();
            std::thread::spawn(move || std::io::copy(&mut r, &mut std::io::sink()));
            return found;
        }
    }
}

fn chromium() -> Option<String> {
    if let Ok(c) = std::env::var("CHROMIUM") {
        return Some(c);
    }
    let path = std::env::var("PATH").unwrap_or_default();
    ["chromium", "chromium-browser"]
        .into_iter()
        .find_map(|name| {
            std::env::split_paths(&path)
                .map(|d| d.join(name))
                .find(|p| p.is_file())
                .map(|p| p.display().to_string())
        })
}

/// A GET's body; read by its `Content-Length` (DevTools keeps the connection open).
fn http_get(addr: &str, path: &str) -> String {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    let mut r = BufReader::new(s);
    let mut len = None;
    loop {
        let mut line = String::new();
        if r.read_line(&mut line).unwrap_or(0) == 0 || line == "\r\n" {
            break;
        }
        if let Some((k, v)) = line.split_once(':')
            && k.eq_ignore_ascii_case("content-length")
        {
            len = v.trim().parse::<usize>().ok();
        }
    }
    let mut body = Vec::new();
    match len {
        Some(n) => {
            body.resize(n, 0);
            r.read_exact(&mut body).unwrap();
        }
        None => {
            let _ = r.read_to_end(&mut body);
        }
    }
    String::from_utf8_lossy(&body).into_owned()
}

/// One DevTools call; its `result`.
fn call(cdp: &mut Socket, id: &mut u64, method: &str, params: Value) -> Value {
    *id += 1;
    let msg = json!({ "id": *id, "method": method, "params": params });
    cdp.send(Message::text(msg.to_string())).unwrap();
    loop {
        if let Message::Text(t) = cdp.read().unwrap() {
            let v: Value = serde_json::from_str(t.as_str()).unwrap();
            if v["id"] == json!(*id) {
                assert!(v["error"].is_null(), "{method}: {v}");
                return v["result"].clone();
            }
        }
    }
}

fn evaluate(cdp: &mut Socket, id: &mut u64, expr: &str) -> Value {
    call(
        cdp,
        id,
        "Runtime.evaluate",
        json!({ "expression": expr, "returnByValue": true }),
    )["result"]["value"]
        .clone()
}

fn base64(text: &str) -> Vec<u8> {
    let val = |c: u8| match c {
        b'A'..=b'Z' => c - b'A',
        b'a'..=b'z' => c - b'a' + 26,
        b'0'..=b'9' => c - b'0' + 52,
        b'+' => 62,
        b'/' => 63,
        _ => panic!("not base64: {c}"),
    };
    let bytes: Vec<u8> = text.bytes().filter(|&c| c != b'=').map(val).collect();
    bytes
        .chunks(4)
        .flat_map(|q| {
            let n = q
                .iter()
                .enumerate()
                .fold(0u32, |n, (i, &v)| n | (v as u32) << (18 - 6 * i));
            let out = [(n >> 16) as u8, (n >> 8) as u8, n as u8];
            out.into_iter().take(q.len() - 1)
        })
        .collect()
}

/// Mean and standard deviation of the grey level in the rectangle `r` ([x, y, w, h]).
fn grey_stats(img: &image::RgbImage, r: [f64; 4]) -> (f64, f64) {
    let (x0, y0) = (r[0].max(0.0) as u32, r[1].max(0.0) as u32);
    let (x1, y1) = (
        ((r[0] + r[2]) as u32).min(img.width()),
        ((r[1] + r[3]) as u32).min(img.height()),
    );
    assert!(
        x1 > x0 + 10 && y1 > y0 + 10,
        "rectangle {r:?} off the screenshot"
    );
    let px: Vec<f64> = (y0..y1)
        .flat_map(|y| (x0..x1).map(move |x| (x, y)))
        .map(|(x, y)| {
            let p = img.get_pixel(x, y).0;
            (p[0] as f64 + p[1] as f64 + p[2] as f64) / 3.0
        })
        .collect();
    let mean = px.iter().sum::<f64>() / px.len() as f64;
    let var = px.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / px.len() as f64;
    (mean, var.sqrt())
}

#[test]
fn chromium_shows_the_camera_and_grid_and_a_key_steers() {
    let Some(browser) = chromium() else {
        assert!(
            std::env::var_os("TRAJGUIDE_REQUIRE_CHROMIUM").is_none(),
            "TRAJGUIDE_REQUIRE_CHROMIUM is set but no chromium was found"
        );
        println!("SKIPPED: no chromium on PATH (apt-get install chromium, or set CHROMIUM)");
        return;
    };
    let mut sim = spawn(
        Command::new(env!("CARGO_BIN_EXE_trajguide"))
            .args(["sim", "--web", "127.0.0.1:0", "--controller", "teleop"])
            .args(["--seconds", "300", "--fps", "10"])
            .stdout(Stdio::null())
            .stderr(Stdio::piped()),
    );
    let banner = line_starting(sim.0.stderr.take().unwrap(), "live view: ");
    let url = banner["live view: ".len()..].to_owned();
    let addr = url
        .trim_start_matches("http://")
        .trim_end_matches('/')
        .to_owned();
    let profile = common::scratch("chromium-profile");
    let mut chrome = spawn(
        Command::new(&browser)
            .args([
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--disable-background-networking",
                "--disable-component-update",
                "--disable-sync",
                "--no-first-run",
                "--remote-debugging-port=0",
                "--window-size=1280,1000",
            ])
            .arg(format!("--user-data-dir={}", profile.display()))
            .arg(&url)
            .stdout(Stdio::null())
            .stderr(Stdio::piped()),
    );
    let listening = line_starting(chrome.0.stderr.take().unwrap(), "DevTools listening on ");
    let devtools = listening["DevTools listening on ws://".len()..]
        .split('/')
        .next()
        .unwrap()
        .to_owned();
    // The page's target.
    let deadline = Instant::now() + Duration::from_secs(30);
    let target = loop {
        let list: Value = serde_json::from_str(&http_get(&devtools, "/json")).unwrap_or_default();
        let found = list.as_array().and_then(|l| {
            l.iter()
                .find(|t| {
                    t["type"] == "page" && t["url"].as_str().is_some_and(|u| u.contains(&addr))
                })
                .cloned()
        });
        if let Some(t) = found {
            break t;
        }
        assert!(Instant::now() < deadline, "no page target: {list}");
        std::thread::sleep(Duration::from_millis(200));
    };
    let (mut cdp, _) =
        tungstenite::connect(target["webSocketDebuggerUrl"].as_str().unwrap()).unwrap();
    let mut id = 0;
    // Wait until the page has drawn a frame and a grid with a line in it.
    let ready = "(() => { const c = document.getElementById('cam'); \
                 return c.naturalWidth > 0 && document.getElementById('conn').textContent === 'live' \
                 && document.getElementById('state').textContent === 'following'; })()";
    let deadline = Instant::now() + Duration::from_secs(60);
    while evaluate(&mut cdp, &mut id, ready) != json!(true) {
        assert!(Instant::now() < deadline, "the page never showed a frame");
        std::thread::sleep(Duration::from_millis(200));
    }
    let rects = evaluate(
        &mut cdp,
        &mut id,
        "JSON.stringify(['cam', 'grid'].map(i => { const r = document.getElementById(i)\
         .getBoundingClientRect(); return [r.x, r.y, r.width, r.height]; }))",
    );
    let rects: Vec<[f64; 4]> = serde_json::from_str(rects.as_str().unwrap()).unwrap();
    let shot = call(
        &mut cdp,
        &mut id,
        "Page.captureScreenshot",
        json!({ "format": "png" }),
    );
    let png = base64(shot["data"].as_str().unwrap());
    let img = image::load_from_memory(&png).unwrap().to_rgb8();
    let kept = std::env::temp_dir().join("trajguide-live-view.png");
    let _ = std::fs::write(&kept, &png);
    let (cam_mean, cam_sd) = grey_stats(&img, rects[0]);
    let (grid_mean, grid_sd) = grey_stats(&img, rects[1]);
    println!(
        "screenshot {} ({}x{}): camera mean {cam_mean:.0} sd {cam_sd:.1}, grid mean {grid_mean:.0} sd {grid_sd:.1}",
        kept.display(),
        img.width(),
        img.height()
    );
    // A floor with tape, not an empty box; a grid with line cells (white) among dark ones.
    assert!(cam_sd > 8.0 && cam_mean > 20.0, "blank camera image");
    assert!(grid_sd > 20.0, "blank grid");
    // The simulator's own report of the wheel command, through a socket of our own.
    let body = http_get(&addr, "/");
    let i = body.find("/ws\"").unwrap();
    let port: u16 = body[body[..i].rfind(':').unwrap() + 1..i].parse().unwrap();
    let (mut watch, _) = tungstenite::connect(format!("ws://127.0.0.1:{port}/ws")).unwrap();
    let status = |ws: &mut Socket| loop {
        if let Message::Text(t) = ws.read().unwrap() {
            break serde_json::from_str::<Value>(t.as_str()).unwrap();
        }
    };
    let before = status(&mut watch);
    assert_eq!(before["rpm"], json!([0.0, 0.0]), "{before}");
    for kind in ["keyDown", "keyUp"] {
        call(
            &mut cdp,
            &mut id,
            "Input.dispatchKeyEvent",
            json!({ "type": kind, "key": "ArrowUp", "code": "ArrowUp",
                    "windowsVirtualKeyCode": 38, "nativeVirtualKeyCode": 38 }),
        );
    }
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        let s = status(&mut watch);
        if s["direction"] == json!([0.10000000149011612, 0.0])
            && s["rpm"][0].as_f64() > Some(0.0)
            && s["rpm"][1].as_f64() > Some(0.0)
        {
            println!("after ArrowUp in the page: {} {}", s["direction"], s["rpm"]);
            break;
        }
        assert!(
            Instant::now() < deadline,
            "ArrowUp did not change the command: {s}"
        );
    }
    drop(chrome);
    let _ = std::fs::remove_dir_all(&profile);
    drop(sim);
}
