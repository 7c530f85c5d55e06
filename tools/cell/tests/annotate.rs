//! The annotation page in a real headless browser (Debian's chromium, driven by its chromedriver
//! over WebDriver): the simulator's reference views loaded, the object points clicked at the
//! simulator's true pixels, grouped, named and saved; the saved file is the simulator's
//! annotation to 0.5 px. And an inconsistent annotation refused on the page.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::{Value, json};

/// One HTTP/1.1 request with a JSON body; (status, JSON reply).
fn http(port: u16, method: &str, path: &str, body: Option<&Value>) -> (u16, Value) {
    let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(60))).unwrap();
    let body = body.map(|b| b.to_string()).unwrap_or_default();
    write!(
        s,
        "{method} {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    )
    .unwrap();
    // The head, then exactly the body its Content-Length (or chunks) says: a driver may keep
    // the connection open.
    let mut r = BufReader::new(s);
    let mut head = String::new();
    loop {
        let mut line = String::new();
        r.read_line(&mut line).unwrap();
        if line == "\r\n" || line.is_empty() {
            break;
        }
        head.push_str(&line);
    }
    let lower = head.to_ascii_lowercase();
    let mut data = Vec::new();
    if let Some(n) = lower
        .lines()
        .find_map(|l| l.strip_prefix("content-length:"))
        .map(|v| v.trim().parse::<usize>().unwrap())
    {
        data.resize(n, 0);
        r.read_exact(&mut data).unwrap();
    } else if lower.contains("transfer-encoding: chunked") {
        loop {
            let mut size = String::new();
            r.read_line(&mut size).unwrap();
            let n = usize::from_str_radix(size.trim(), 16).unwrap();
            let mut chunk = vec![0u8; n + 2];
            r.read_exact(&mut chunk).unwrap();
            if n == 0 {
                break;
            }
            data.extend_from_slice(&chunk[..n]);
        }
    } else {
        r.read_to_end(&mut data).unwrap();
    }
    let status = head.split_whitespace().nth(1).unwrap().parse().unwrap();
    (status, serde_json::from_slice(&data).unwrap_or(Value::Null))
}

struct Killed(Child);
impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A WebDriver session of headless chromium; dropped, it quits the browser, then the driver.
struct Browser {
    port: u16,
    session: String,
    _driver: Killed,
}

impl Drop for Browser {
    fn drop(&mut self) {
        self.quit();
    }
}

impl Browser {
    /// `profile`: the browser's own profile folder (also how the test finds its processes).
    fn start(profile: &Path) -> Browser {
        let port = free_port();
        let driver = Command::new("chromedriver")
            .arg(format!("--port={port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("chromedriver (Debian's chromium-driver; scripts/setup.sh installs it)");
        let driver = Killed(driver);
        let deadline = Instant::now() + Duration::from_secs(20);
        while TcpStream::connect(("127.0.0.1", port)).is_err() {
            assert!(Instant::now() < deadline, "chromedriver did not start");
            std::thread::sleep(Duration::from_millis(100));
        }
        let caps = json!({"capabilities": {"alwaysMatch": {
            "browserName": "chrome",
            "goog:chromeOptions": {
                "binary": "/usr/bin/chromium",
                "args": ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic",
                         "--no-first-run", "--disable-background-networking",
                         "--disable-component-update", "--disable-sync", "--disable-dev-shm-usage",
                         "--window-size=2700,1500", "--force-device-scale-factor=1",
                         format!("--user-data-dir={}", profile.display())]
            }
        }}});
        let (status, v) = http(port, "POST", "/session", Some(&caps));
        assert_eq!(status, 200, "{v}");
        let session = v["value"]["sessionId"].as_str().unwrap().to_owned();
        Browser {
            port,
            session,
            _driver: driver,
        }
    }

    /// Ends the session: chromedriver quits the browser (killing the driver alone would leave
    /// chromium running).
    fn quit(&self) {
        let _ = http(
            self.port,
            "DELETE",
            &format!("/session/{}", self.session),
            None,
        );
    }

    fn call(&self, method: &str, path: &str, body: Option<Value>) -> Value {
        let (status, v) = http(
            self.port,
            method,
            &format!("/session/{}{path}", self.session),
            body.as_ref(),
        );
        assert_eq!(status, 200, "{method} {path}: {v}");
        v["value"].clone()
    }

    fn script(&self, js: &str) -> Value {
        self.call(
            "POST",
            "/execute/sync",
            Some(json!({"script": js, "args": []})),
        )
    }

    fn element(&self, css: &str) -> String {
        let v = self.call(
            "POST",
            "/element",
            Some(json!({"using": "css selector", "value": css})),
        );
        v.as_object()
            .unwrap()
            .values()
            .next()
            .unwrap()
            .as_str()
            .unwrap()
            .to_owned()
    }

    fn click(&self, css: &str) {
        let e = self.element(css);
        self.call("POST", &format!("/element/{e}/click"), Some(json!({})));
        self.settle();
    }

    fn type_into(&self, css: &str, text: &str) {
        let e = self.element(css);
        self.call("POST", &format!("/element/{e}/clear"), Some(json!({})));
        self.call(
            "POST",
            &format!("/element/{e}/value"),
            Some(json!({"text": text})),
        );
        self.settle();
    }

    /// A real pointer click at (x, y) CSS pixels from the top-left of element `css`.
    fn click_at(&self, css: &str, x: f64, y: f64) {
        let e = self.element(css);
        let rect = self.call("GET", &format!("/element/{e}/rect"), None);
        let (w, h) = (
            rect["width"].as_f64().unwrap(),
            rect["height"].as_f64().unwrap(),
        );
        // WebDriver's offsets are from the element's centre, in whole CSS pixels.
        let (dx, dy) = ((x - w / 2.0).round() as i64, (y - h / 2.0).round() as i64);
        self.call(
            "POST",
            "/actions",
            Some(json!({"actions": [{"type": "pointer", "id": "mouse",
                "parameters": {"pointerType": "mouse"},
                "actions": [
                    {"type": "pointerMove", "duration": 0, "origin": {"element-6066-11e4-a52e-4f735466cecf": e}, "x": dx, "y": dy},
                    {"type": "pointerDown", "button": 0},
                    {"type": "pointerUp", "button": 0}
                ]}]})),
        );
        self.settle();
    }

    /// Until the page has no request out.
    fn settle(&self) {
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            let ready = self.script(
                "return document.body.dataset.ready === '1' && document.body.dataset.busy !== '1'",
            );
            if ready == Value::Bool(true) {
                return;
            }
            assert!(Instant::now() < deadline, "the page stays busy");
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

/// The simulator's reference of a task: views, calibration, and the true annotation.
fn reference(dir: &Path) -> (PathBuf, PathBuf, Value) {
    pp_sim::demo::record(
        dir,
        &pp_sim::demo::DemoOptions {
            task: pp_sim::tasks::Task::BreadOnPlate,
            instance: pp_sim::scene::Instance::Train,
            distractors: false,
            count: 0,
            seed: 1,
            codec: pp_sim::demo::Codec::Mjpg,
        },
    )
    .unwrap();
    let refdir = dir.join("bread_on_plate/reference");
    let truth: Value =
        serde_json::from_str(&std::fs::read_to_string(refdir.join("annotation.json")).unwrap())
            .unwrap();
    (dir.join("calibration.json"), refdir, truth)
}

/// The page's process and the address it printed (with its token).
fn start_page(calibration: &Path, refdir: &Path, out: &Path) -> (Killed, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_pp-annotate"))
        .args(["--task", "bread_on_plate", "--port", "0", "--calibration"])
        .arg(calibration)
        .arg("--view")
        .arg(format!(
            "cam_left={}",
            refdir.join("cam_left.png").display()
        ))
        .arg("--view")
        .arg(format!(
            "cam_right={}",
            refdir.join("cam_right.png").display()
        ))
        .arg("--out")
        .arg(out)
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let url = line
        .split_whitespace()
        .find(|w| w.starts_with("http://127.0.0.1:") && w.contains("?token="))
        .unwrap_or_else(|| panic!("no address with a token in {line:?}"))
        .to_owned();
    (Killed(child), url)
}

/// The port of a page address.
fn port_of(url: &str) -> u16 {
    url.split("127.0.0.1:")
        .nth(1)
        .and_then(|r| r.split('/').next())
        .and_then(|p| p.parse().ok())
        .unwrap_or_else(|| panic!("no port in {url:?}"))
}

fn scratch(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ppann-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// The simulator's reference, the page serving it, and a browser on the page.
struct Session {
    dir: PathBuf,
    calibration: PathBuf,
    refdir: PathBuf,
    truth: Value,
    out: PathBuf,
    _page: Killed,
    b: Browser,
}

impl Session {
    fn open(tag: &str) -> Session {
        let dir = scratch(tag);
        let (calibration, refdir, truth) = reference(&dir);
        let out = dir.join("annotation.json");
        let (page, url) = start_page(&calibration, &refdir, &out);
        let b = Browser::start(&dir.join("chrome"));
        b.call("POST", "/url", Some(json!({ "url": url })));
        b.settle();
        Session {
            dir,
            calibration,
            refdir,
            truth,
            out,
            _page: page,
            b,
        }
    }
}

const SCALE: f64 = 2.0; // the page's

#[test]
fn points_clicked_in_the_browser_save_the_simulators_annotation() {
    let Session {
        dir,
        calibration,
        refdir,
        truth,
        out,
        _page,
        b,
    } = Session::open("ok");
    let names: Vec<String> = serde_json::from_value(truth["point_names"].clone()).unwrap();
    let groups: Vec<Vec<usize>> = serde_json::from_value(truth["groups"].clone()).unwrap();
    let body_of = |i: usize| groups.iter().position(|g| g.contains(&i)).unwrap();
    for (i, name) in names.iter().enumerate() {
        b.click("#add");
        b.type_into(&format!("#point{i} input.name"), name);
        b.type_into(
            &format!("#point{i} input.body"),
            &(body_of(i) + 1).to_string(),
        );
        for (v, view) in truth["views"].as_array().unwrap().iter().enumerate() {
            let p = &view["points"][i];
            let (x, y) = (p[0].as_f64().unwrap(), p[1].as_f64().unwrap());
            b.click_at(&format!("#view{v}"), (x + 0.5) * SCALE, (y + 0.5) * SCALE);
        }
    }
    b.click("#save");
    let message = b.script("return document.getElementById('message').textContent");
    assert!(message.as_str().unwrap().starts_with("saved"), "{message}");
    // The page as a person sees it (docs/report/annotate.png is one of these).
    let png = b.call("GET", "/screenshot", None);
    let shot = Path::new(env!("CARGO_TARGET_TMPDIR")).join("annotate.png");
    std::fs::write(&shot, decode_base64(png.as_str().unwrap())).unwrap();

    let a = pp_tracker::annotation::Annotation::load(&out).expect("the tracker reads it");
    assert_eq!(a.point_names, names);
    assert_eq!(a.groups, groups);
    let mut worst: f64 = 0.0;
    for (v, view) in truth["views"].as_array().unwrap().iter().enumerate() {
        assert_eq!(a.views[v].camera, view["camera"].as_str().unwrap());
        for (i, p) in a.views[v].points.iter().enumerate() {
            let t = &view["points"][i];
            let d = ((p[0] - t[0].as_f64().unwrap()).powi(2)
                + (p[1] - t[1].as_f64().unwrap()).powi(2))
            .sqrt();
            worst = worst.max(d);
            assert!(
                d <= 0.5,
                "{} in view {v}: {d:.3} px from the simulator's",
                names[i]
            );
        }
    }
    eprintln!("worst click {worst:.3} px; screenshot {}", shot.display());
    drop(b);
    assert_browser_gone(&dir.join("chrome"));

    // `--load`: the saved file opens for editing with the same points, bodies and names.
    let views = [
        ("cam_left".to_owned(), refdir.join("cam_left.png")),
        ("cam_right".to_owned(), refdir.join("cam_right.png")),
    ];
    let edit =
        pp_cell::annotate::Session::new("bread_on_plate", &calibration, &views, &out, Some(&out))
            .unwrap();
    assert_eq!(edit.points.point_names, names);
    assert_eq!(
        edit.points.bodies,
        (0..names.len()).map(body_of).collect::<Vec<_>>()
    );
    for (v, view) in a.views.iter().enumerate() {
        let loaded: Vec<[f64; 2]> = edit.points.pixels[v].iter().map(|p| p.unwrap()).collect();
        assert_eq!(loaded, view.points);
    }
}

#[test]
fn an_inconsistent_annotation_is_refused_on_the_page() {
    let Session {
        dir,
        truth,
        out,
        _page,
        b,
        ..
    } = Session::open("bad");
    let px = |v: usize, i: usize| {
        let p = &truth["views"][v]["points"][i];
        (
            (p[0].as_f64().unwrap() + 0.5) * SCALE,
            (p[1].as_f64().unwrap() + 0.5) * SCALE,
        )
    };
    // Three points of one body, the third in the left view only.
    for i in 0..3 {
        b.click("#add");
        let (x, y) = px(0, i);
        b.click_at("#view0", x, y);
        if i < 2 {
            let (x, y) = px(1, i);
            b.click_at("#view1", x, y);
        }
    }
    b.click("#save");
    let message = b.script("return document.getElementById('message').textContent");
    assert_eq!(
        message.as_str().unwrap(),
        "not saved: point_3 is not marked in cam_right (every point needs both views)"
    );
    assert!(!out.exists());
    // Marked in both views, but the third point moved to a body of its own.
    let (x, y) = px(1, 2);
    b.click_at("#view1", x, y);
    b.type_into("#point2 input.body", "2");
    b.click("#save");
    let message = b.script("return document.getElementById('message').textContent");
    assert!(
        message
            .as_str()
            .unwrap()
            .starts_with("not saved: body 1 has 2 points: a rigid body needs at least 3"),
        "{message}"
    );
    assert!(!out.exists());
    drop(b);
    assert_browser_gone(&dir.join("chrome"));
}

/// No process of the browser of `profile` is left.
fn assert_browser_gone(profile: &Path) {
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let left = Command::new("pgrep")
            .args(["-f", &profile.to_string_lossy()])
            .output()
            .unwrap();
        if left.stdout.is_empty() {
            return;
        }
        assert!(
            Instant::now() < deadline,
            "chromium left running: {}",
            String::from_utf8_lossy(&left.stdout)
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn decode_base64(s: &str) -> Vec<u8> {
    let val = |c: u8| match c {
        b'A'..=b'Z' => c - b'A',
        b'a'..=b'z' => c - b'a' + 26,
        b'0'..=b'9' => c - b'0' + 52,
        b'+' => 62,
        _ => 63,
    };
    let bytes: Vec<u8> = s
        .bytes()
        .filter(|c| *c != b'=' && !c.is_ascii_whitespace())
        .collect();
    let mut out = Vec::with_capacity(bytes.len() * 3 / 4);
    for chunk in bytes.chunks(4) {
        let v: Vec<u32> = chunk.iter().map(|&c| u32::from(val(c))).collect();
        let n = v
            .iter()
            .enumerate()
            .fold(0u32, |a, (k, x)| a | x << (18 - 6 * k));
        for k in 0..chunk.len() - 1 {
            out.push((n >> (16 - 8 * k)) as u8);
        }
    }
    out
}

/// A raw request to the page: its status line's code.
fn raw(port: u16, request: &str) -> u16 {
    let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    s.write_all(request.as_bytes()).unwrap();
    let mut head = String::new();
    BufReader::new(s).read_line(&mut head).unwrap();
    head.split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or_else(|| panic!("no status in {head:?}"))
}

#[test]
fn the_page_serves_only_its_own_requests_and_a_slow_client_blocks_no_other() {
    let dir = scratch("door");
    let (calibration, refdir, _) = reference(&dir);
    let (_page, url) = start_page(&calibration, &refdir, &dir.join("annotation.json"));
    let port = port_of(&url);
    let token = url.split("?token=").nth(1).unwrap();
    let host = format!("127.0.0.1:{port}");
    let get = |path: &str, extra: &str| {
        raw(
            port,
            &format!("GET {path} HTTP/1.1\r\nHost: {host}\r\n{extra}Connection: close\r\n\r\n"),
        )
    };
    assert_eq!(
        get(&format!("/?token={token}"), ""),
        200,
        "the printed address"
    );
    assert_eq!(
        get("/api/state", &format!("Cookie: pp_annotate={token}\r\n")),
        200
    );
    assert_eq!(get("/api/state", ""), 403, "no token");
    assert_eq!(get("/api/state?token=0123", ""), 403, "a wrong token");
    // DNS rebinding: another name for 127.0.0.1.
    let rebound = raw(
        port,
        &format!(
            "GET /api/state?token={token} HTTP/1.1\r\nHost: evil.example:{port}\r\nConnection: close\r\n\r\n"
        ),
    );
    assert_eq!(rebound, 403, "a foreign Host");
    assert_eq!(
        get(
            &format!("/api/state?token={token}"),
            "Origin: http://evil.example\r\n"
        ),
        403,
        "a foreign Origin"
    );
    // A form another page posts (no preflight): not JSON.
    let body = "point_names=x";
    let form = raw(
        port,
        &format!(
            "POST /api/save?token={token} HTTP/1.1\r\nHost: {host}\r\nContent-Type: application/x-www-form-urlencoded\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
            body.len()
        ),
    );
    assert_eq!(form, 415, "a form post");
    let huge = format!("X-Filler: {}\r\n", "a".repeat(20_000));
    assert_eq!(
        get(&format!("/?token={token}"), &huge),
        431,
        "a head over 16 kB"
    );
    // A client that connects and says nothing: the next request is answered meanwhile.
    let _slow = TcpStream::connect(("127.0.0.1", port)).unwrap();
    let t = Instant::now();
    assert_eq!(get(&format!("/api/state?token={token}"), ""), 200);
    assert!(
        t.elapsed() < Duration::from_secs(2),
        "waited {:?} behind a silent client",
        t.elapsed()
    );
    let _ = std::fs::remove_dir_all(&dir);
}
