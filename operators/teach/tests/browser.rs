//! The teaching page in a real browser: headless Chromium driven by chromedriver (W3C WebDriver
//! over plain HTTP), against the real server and a real task store on a loopback port. It
//! creates a task in the picker, clicks on the image, sees the overlay change, presses Enter and
//! finds the demonstration in the store.
//!
//! Needs Debian's `chromium` and `chromium-driver`: `operators/teach/scripts/install-browser.sh`.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant};

use gasflow_teach::web::auth::TokenSet;
use gasflow_teach::web::task_name::TaskName;
use gasflow_teach::web::{FrameOrigin, TeachServer};
use gasflow_teach::{RgbImage, SegmenterConfig, TaskStore};
use serde_json::{Value, json};

const CHROMIUM: &str = "/usr/bin/chromium";
const CHROMEDRIVER: &str = "/usr/bin/chromedriver";
const TOKEN: &str = "browser-test-token-0123456789";
const ELEMENT: &str = "element-6066-11e4-a52e-4f735466cecf";
const WAIT: Duration = Duration::from_secs(30);

/// A red square on a grey background, 160 x 120.
fn frame() -> RgbImage {
    let (w, h) = (160u32, 120u32);
    let mut data = Vec::new();
    for y in 0..h {
        for x in 0..w {
            let inside = (50..110).contains(&x) && (30..90).contains(&y);
            data.extend_from_slice(if inside {
                &[210, 30, 30]
            } else {
                &[120, 120, 120]
            });
        }
    }
    RgbImage::new(w, h, data).unwrap()
}

/// One HTTP/1.1 request to chromedriver; the JSON answer's `value`.
fn webdriver(addr: SocketAddr, method: &str, path: &str, body: Option<Value>) -> Value {
    let mut s = TcpStream::connect(addr).unwrap_or_else(|e| panic!("chromedriver at {addr}: {e}"));
    s.set_read_timeout(Some(Duration::from_secs(60))).unwrap();
    let body = body.map(|b| b.to_string()).unwrap_or_default();
    let req = format!(
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}",
        body.len()
    );
    s.write_all(req.as_bytes()).unwrap();
    // chromedriver keeps the connection open despite `Connection: close`: read by length.
    let mut raw = Vec::new();
    let mut buf = [0u8; 64 * 1024];
    let (head, mut payload) = loop {
        let n = s
            .read(&mut buf)
            .unwrap_or_else(|e| panic!("{method} {path}: reading the answer: {e}"));
        assert!(
            n > 0,
            "{method} {path}: chromedriver closed the connection before answering"
        );
        raw.extend_from_slice(&buf[..n]);
        if let Some(split) = raw.windows(4).position(|w| w == b"\r\n\r\n") {
            break (
                String::from_utf8_lossy(&raw[..split]).into_owned(),
                raw[split + 4..].to_vec(),
            );
        }
    };
    let header = |name: &str| {
        head.lines().find_map(|l| {
            l.split_once(':')
                .filter(|(k, _)| k.trim().eq_ignore_ascii_case(name))
                .map(|(_, v)| v.trim().to_string())
        })
    };
    let chunked = header("transfer-encoding").is_some_and(|v| v.eq_ignore_ascii_case("chunked"));
    let length = header("content-length").and_then(|v| v.parse::<usize>().ok());
    loop {
        let complete = match (chunked, length) {
            (true, _) => payload.ends_with(b"0\r\n\r\n"),
            (false, Some(len)) => payload.len() >= len,
            (false, None) => false,
        };
        if complete {
            break;
        }
        let n = s
            .read(&mut buf)
            .unwrap_or_else(|e| panic!("{method} {path}: reading the answer: {e}"));
        if n == 0 {
            break;
        }
        payload.extend_from_slice(&buf[..n]);
    }
    if chunked {
        payload = dechunk(&payload);
    }
    let v: Value = serde_json::from_slice(&payload).unwrap_or_else(|e| {
        panic!(
            "{method} {path}: {e}: {}",
            String::from_utf8_lossy(&payload)
        )
    });
    let status: u16 = head
        .split_whitespace()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(0);
    assert!(status == 200, "{method} {path} answered {status}: {v}");
    v["value"].clone()
}

fn dechunk(mut data: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    loop {
        let line_end = data
            .windows(2)
            .position(|w| w == b"\r\n")
            .expect("a chunk size line");
        let size =
            usize::from_str_radix(std::str::from_utf8(&data[..line_end]).unwrap().trim(), 16)
                .unwrap();
        if size == 0 {
            return out;
        }
        out.extend_from_slice(&data[line_end + 2..line_end + 2 + size]);
        data = &data[line_end + 4 + size..];
    }
}

/// A chromedriver process and its browser session; both end on drop.
struct Browser {
    driver: Child,
    addr: SocketAddr,
    session: Option<String>,
}

impl Browser {
    fn start(profile: &Path) -> Self {
        assert!(
            Path::new(CHROMEDRIVER).exists() && Path::new(CHROMIUM).exists(),
            "{CHROMEDRIVER} or {CHROMIUM} is missing: run `operators/teach/scripts/install-browser.sh` (as root) to install Debian's chromium and chromium-driver"
        );
        let port = TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let driver = Command::new(CHROMEDRIVER)
            .arg(format!("--port={port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap_or_else(|e| panic!("starting {CHROMEDRIVER}: {e}"));
        let addr = SocketAddr::from(([127, 0, 0, 1], port));
        let mut browser = Browser {
            driver,
            addr,
            session: None,
        };
        let start = Instant::now();
        while TcpStream::connect(addr).is_err() {
            assert!(
                start.elapsed() < WAIT,
                "chromedriver did not listen on {addr} within {WAIT:?}"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
        let args = [
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--disable-dev-shm-usage",
            "--window-size=1200,900",
        ]
        .iter()
        .map(|a| a.to_string())
        .chain([format!("--user-data-dir={}", profile.display())])
        .collect::<Vec<_>>();
        let caps = json!({ "capabilities": { "alwaysMatch": {
            "browserName": "chrome",
            "goog:chromeOptions": { "binary": CHROMIUM, "args": args },
        }}});
        let session = webdriver(addr, "POST", "/session", Some(caps));
        browser.session = Some(
            session["sessionId"]
                .as_str()
                .expect("a session id")
                .to_string(),
        );
        browser
    }

    /// `start`, tried up to three times: on a fresh machine the first Chromium start has once
    /// ended in chromedriver resetting the session request's connection.
    fn start_with_retries(profile: &Path) -> Self {
        for attempt in 1..3 {
            match std::panic::catch_unwind(|| Browser::start(profile)) {
                Ok(browser) => return browser,
                Err(_) => eprintln!("starting the browser failed (try {attempt} of 3): again"),
            }
        }
        Browser::start(profile)
    }

    fn call(&self, method: &str, path: &str, body: Option<Value>) -> Value {
        webdriver(
            self.addr,
            method,
            &format!("/session/{}{path}", self.session.as_ref().unwrap()),
            body,
        )
    }

    fn script(&self, script: &str, args: Value) -> Value {
        self.call(
            "POST",
            "/execute/sync",
            Some(json!({ "script": script, "args": args })),
        )
    }

    fn element(&self, css: &str) -> String {
        let e = self.call(
            "POST",
            "/element",
            Some(json!({ "using": "css selector", "value": css })),
        );
        e[ELEMENT]
            .as_str()
            .expect("an element reference")
            .to_string()
    }

    /// Polls `script` until it returns something other than null / false.
    fn wait_for(&self, what: &str, script: &str) -> Value {
        let start = Instant::now();
        loop {
            let v = self.script(script, json!([]));
            if !v.is_null() && v != json!(false) {
                return v;
            }
            if start.elapsed() > WAIT {
                let status = self.script(
                    "return document.getElementById('status').textContent",
                    json!([]),
                );
                panic!("timed out waiting for {what}; the page's status line says {status}");
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    fn actions(&self, actions: Value) {
        self.call("POST", "/actions", Some(json!({ "actions": actions })));
        self.call("DELETE", "/actions", None);
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        if let Some(id) = self.session.take() {
            let addr = self.addr;
            // Closing the session ends Chromium; never let a failure here hide the test's own.
            let _ = std::panic::catch_unwind(move || {
                webdriver(addr, "DELETE", &format!("/session/{id}"), None)
            });
        }
        // chromedriver's shutdown endpoint also ends a browser whose session never started.
        if let Ok(mut s) = TcpStream::connect(self.addr) {
            let _ = s.set_read_timeout(Some(Duration::from_secs(5)));
            let _ = s.write_all(
                format!(
                    "GET /shutdown HTTP/1.1\r\nHost: {}\r\nConnection: close\r\n\r\n",
                    self.addr
                )
                .as_bytes(),
            );
            let _ = s.read(&mut [0u8; 1024]);
        }
        let start = Instant::now();
        while start.elapsed() < Duration::from_secs(5) && matches!(self.driver.try_wait(), Ok(None))
        {
            std::thread::sleep(Duration::from_millis(50));
        }
        let _ = self.driver.kill();
        let _ = self.driver.wait();
    }
}

/// The teaching server on a loopback port, with the test frame and a fresh task store.
struct Page {
    server: TeachServer,
    runtime: tokio::runtime::Runtime,
    site: SocketAddr,
    store: Arc<TaskStore>,
    store_dir: std::path::PathBuf,
    stop: tokio::sync::oneshot::Sender<()>,
    serving: tokio::task::JoinHandle<std::io::Result<()>>,
    dir: tempfile::TempDir,
}

impl Page {
    fn serve() -> Page {
        let dir = tempfile::tempdir().unwrap();
        let store_dir = dir.path().join("tasks");
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .unwrap();
        let store = Arc::new(TaskStore::open(&store_dir).unwrap());
        let server = TeachServer::new(
            TokenSet::from_tokens(&[TOKEN]).unwrap(),
            store.clone(),
            SegmenterConfig::default(),
        );
        server
            .set_frame_from(
                frame(),
                FrameOrigin {
                    scene: "scene_0007".into(),
                    frame_index: 3,
                },
            )
            .unwrap();
        let listener = runtime
            .block_on(tokio::net::TcpListener::bind("127.0.0.1:0"))
            .unwrap();
        let site = listener.local_addr().unwrap();
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let serving = runtime.spawn(server.clone().serve(listener, async move {
            let _ = stopped.await;
        }));
        Page {
            server,
            runtime,
            site,
            store,
            store_dir,
            stop,
            serving,
            dir,
        }
    }

    /// Opens the page (token in the fragment) in the browser's current tab and waits for the
    /// frame.
    fn open(&self, browser: &Browser) {
        browser.call(
            "POST",
            "/url",
            Some(json!({ "url": format!("http://{}/#token={TOKEN}", self.site) })),
        );
        browser.wait_for(
            "the frame",
            "return document.getElementById('view').dataset.frameId || null",
        );
    }

    /// Reloads the browser's current tab and waits for the frame.
    fn reload(&self, browser: &Browser) {
        browser.call("POST", "/refresh", Some(json!({})));
        browser.wait_for(
            "the frame",
            "return document.getElementById('view').dataset.frameId || null",
        );
    }

    /// Stops the server; the store's directory lives as long as the returned guard.
    fn stop(self) -> tempfile::TempDir {
        let _ = self.stop.send(());
        self.runtime.block_on(self.serving).unwrap().unwrap();
        self.dir
    }
}

/// The canvas pixel (RGBA) over image pixel (x, y).
const PIXEL_AT: &str = "const v = document.getElementById('view'); const p = imageToClient(arguments[0], arguments[1]); \
    const r = v.getBoundingClientRect(); \
    return Array.from(v.getContext('2d').getImageData(Math.floor(p.x - r.left), Math.floor(p.y - r.top), 1, 1).data);";

#[test]
fn click_accept_and_find_the_demonstration_in_the_store() {
    let page = Page::serve();
    let (server, store, store_dir) = (
        page.server.clone(),
        page.store.clone(),
        page.store_dir.clone(),
    );
    let image = frame();
    let profile = tempfile::tempdir().unwrap();
    let browser = Browser::start_with_retries(profile.path());
    page.open(&browser);
    // The token went from the fragment to sessionStorage and out of the address bar.
    assert_eq!(browser.script("return location.hash", json!([])), json!(""));
    let empty = browser.wait_for("the empty task picker", "const t = document.getElementById('taskinfo').textContent; return t.includes('create one') ? t : null");
    assert!(empty.as_str().unwrap().contains("no task"), "{empty}");

    // Create a task in the picker.
    let name = browser.element("#taskname");
    browser.call(
        "POST",
        &format!("/element/{name}/value"),
        Some(json!({ "text": "cup_handle" })),
    );
    let create = browser.element("#createtask");
    browser.call("POST", &format!("/element/{create}/click"), Some(json!({})));
    let info = browser.wait_for(
        "the new task",
        "return document.getElementById('task').value === 'cup_handle' ? document.getElementById('taskinfo').textContent : null",
    );
    assert_eq!(info, json!("0 demonstrations, not adapted"));
    assert!(store_dir.join("cup_handle").is_dir());

    // Click inside the red square: the overlay turns it green (probed away from the click
    // marker, which covers the clicked pixel).
    let (x, y) = (80, 60);
    let probe = json!([60, 40]);
    let before = browser.script(PIXEL_AT, probe.clone());
    let at = browser.script("const p = imageToClient(arguments[0], arguments[1]); return [Math.round(p.x), Math.round(p.y)]", json!([x, y]));
    browser.actions(json!([{ "type": "pointer", "id": "mouse", "parameters": { "pointerType": "mouse" }, "actions": [
        { "type": "pointerMove", "origin": "viewport", "x": at[0], "y": at[1], "duration": 0 },
        { "type": "pointerDown", "button": 0 },
        { "type": "pointerUp", "button": 0 },
    ]}]));
    let area = browser.wait_for("the mask", "const v = document.getElementById('view'); return v.dataset.clicks === '1' ? Number(v.dataset.area) : null");
    let area = area.as_u64().unwrap();
    assert!(
        (3000..4200).contains(&area),
        "the square is 60 x 60 = 3600 pixels; the mask has {area}"
    );
    let after = browser.script(PIXEL_AT, probe);
    assert_ne!(
        before, after,
        "the overlay did not change the canvas at the click"
    );
    assert!(
        after[1].as_u64().unwrap() > before[1].as_u64().unwrap(),
        "the overlay is green: {before} -> {after}"
    );
    let outside = browser.script(PIXEL_AT, json!([10, 10]));
    assert_eq!(
        outside,
        json!([120, 120, 120, 255]),
        "the background stays unmasked"
    );

    // Enter accepts; the demonstration is in the store when the page says so.
    browser.actions(json!([{ "type": "key", "id": "keyboard", "actions": [
        { "type": "keyDown", "value": "\u{E007}" },
        { "type": "keyUp", "value": "\u{E007}" },
    ]}]));
    let stored = browser.wait_for(
        "the acknowledgement",
        "return document.body.dataset.lastStored || null",
    );
    browser.wait_for(
        "the updated count",
        "return document.getElementById('taskinfo').dataset.demonstrations === '1'",
    );
    let task = TaskName::parse("cup_handle").unwrap();
    let ids = store.demonstration_ids(&task).unwrap();
    assert_eq!(ids.len(), 1);
    assert_eq!(stored, json!(format!("cup_handle/{}", ids[0])));

    // The few-shot side reports an adaptation: the picker shows it without any action.
    server
        .set_adaptation_status(&gasflow_schemas::AdaptationStatus::adapted(
            "cup_handle",
            1,
            40,
            Some(0.0625),
            Some(2.5),
            1,
        ))
        .unwrap();
    let info = browser.wait_for(
        "the adaptation status",
        "const t = document.getElementById('taskinfo').textContent; return t.includes('adapted to') ? t : null",
    );
    assert_eq!(
        info,
        json!("1 demonstration, adapted to 1 demonstration (40 steps, loss 0.0625, 2.5 s)")
    );
    drop(browser);

    // Read back from a freshly opened store, as after a restart.
    let _dir = page.stop();
    let reopened = TaskStore::open(&store_dir).unwrap();
    let d = reopened.read(&task, &ids[0]).unwrap();
    assert_eq!(
        (d.scene.as_str(), d.frame_index, d.width, d.height),
        ("scene_0007", 3, 160, 120)
    );
    assert_eq!(d.rgb, image.data);
    assert_eq!(d.mask.iter().filter(|&&v| v == 255).count() as u64, area);
    assert!(d.mask.iter().all(|&v| v == 0 || v == 255));
    assert_eq!(d.mask[(60 * 160 + 80) as usize], 255);
    assert_eq!(d.clicks.len(), 1);
    assert_eq!(
        (d.clicks[0].x, d.clicks[0].y, d.clicks[0].positive),
        (x, y, true)
    );
}

#[test]
fn a_duplicated_tab_gets_its_own_click_session() {
    // Duplicating a tab copies its sessionStorage, click session id included. The copy must
    // take a new one, or two people's clicks would land in one session.
    let page = Page::serve();
    let profile = tempfile::tempdir().unwrap();
    let browser = Browser::start_with_retries(profile.path());
    page.open(&browser);
    const ID: &str = "return sessionStorage.getItem('gasflow-session')";
    let first = browser.script(ID, json!([]));
    let first_tab = browser.call("GET", "/window", None);
    // A second tab holding the first one's id, as a duplicate would.
    let second_tab = browser.call("POST", "/window/new", Some(json!({ "type": "tab" })));
    browser.call(
        "POST",
        "/window",
        Some(json!({ "handle": second_tab["handle"] })),
    );
    page.open(&browser);
    browser.script(
        "sessionStorage.setItem('gasflow-session', arguments[0])",
        json!([first]),
    );
    page.reload(&browser);
    let second = browser.wait_for(
        "the copy to take a session of its own",
        "const id = sessionStorage.getItem('gasflow-session'); return id !== arguments[0] ? id : null"
            .replace("arguments[0]", &format!("'{}'", first.as_str().unwrap()))
            .as_str(),
    );
    assert_ne!(second, first);
    // The first tab keeps its id, also over a reload (nobody else holds it now).
    browser.call("POST", "/window", Some(json!({ "handle": first_tab })));
    assert_eq!(browser.script(ID, json!([])), first);
    page.reload(&browser);
    std::thread::sleep(Duration::from_millis(500));
    assert_eq!(browser.script(ID, json!([])), first);
    drop(browser);
    page.stop();
}
