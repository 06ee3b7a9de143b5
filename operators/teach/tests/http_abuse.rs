//! The teaching server under hostile and careless clients, over real HTTP on loopback: slow
//! headers and slow bodies are cut off, connections are bounded, unknown paths and frames get
//! a JSON 404, every answer has the security headers; and under 200 clients at once, half of
//! them slow-loris, the page still answers a real teacher quickly.

mod common;

use std::time::{Duration, Instant};

use common::{TOKEN, frame, request, start_with};
use gasflow_teach::web::serve::HttpLimits;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

/// Reads until the server closes the connection or `limit` passes; what was read, and when
/// the connection ended (None: still open at `limit`).
async fn read_until_closed(s: &mut TcpStream, limit: Duration) -> (Vec<u8>, Option<Duration>) {
    let start = Instant::now();
    let mut got = Vec::new();
    let mut buf = [0u8; 4096];
    loop {
        let left = limit.saturating_sub(start.elapsed());
        match tokio::time::timeout(left, s.read(&mut buf)).await {
            Err(_) => return (got, None),
            Ok(Ok(0)) | Ok(Err(_)) => return (got, Some(start.elapsed())),
            Ok(Ok(n)) => got.extend_from_slice(&buf[..n]),
        }
    }
}

fn limits(header: f64, request: f64, connections: usize) -> HttpLimits {
    HttpLimits {
        max_connections: connections,
        header_read_timeout_s: header,
        request_timeout_s: request,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn slow_headers_and_slow_bodies_are_cut_off() {
    let (addr, server, _sink, _stop) =
        start_with(|s| s.with_http_limits(limits(1.0, 1.5, 64))).await;
    server.set_frame(frame()).unwrap();

    // Headers trickled in a byte every 200 ms: closed after about a second.
    let mut loris = TcpStream::connect(addr).await.unwrap();
    loris
        .write_all(b"GET /api/state HTTP/1.1\r\nHost: x\r\n")
        .await
        .unwrap();
    let trickle = async {
        for b in b"X-Slow: aaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaa".iter() {
            tokio::time::sleep(Duration::from_millis(200)).await;
            if loris.write_all(&[*b]).await.is_err() {
                return true;
            }
        }
        false
    };
    assert!(
        tokio::time::timeout(Duration::from_secs(6), trickle)
            .await
            .unwrap_or(false),
        "a client trickling its headers was not cut off"
    );

    // A body announced and then trickled: 503 with a JSON error once the request time is up.
    let mut slow = TcpStream::connect(addr).await.unwrap();
    let body = r#"{"x":40,"y":30,"positive":true}"#;
    let head = format!(
        "POST /api/click HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {TOKEN}\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n{}",
        body.len(),
        &body[..3]
    );
    slow.write_all(head.as_bytes()).await.unwrap();
    let (reply, closed) = read_until_closed(&mut slow, Duration::from_secs(5)).await;
    let reply = String::from_utf8_lossy(&reply);
    assert!(reply.starts_with("HTTP/1.1 503"), "{reply}");
    assert!(reply.contains("request_timeout_s"), "{reply}");
    assert!(
        closed.is_some(),
        "the connection stayed open after the timeout"
    );

    // An honest client is served as before.
    assert_eq!(
        request(addr, "GET", "/api/state", Some(TOKEN), None)
            .await
            .status,
        200
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn connections_are_bounded() {
    let (addr, server, _sink, _stop) =
        start_with(|s| s.with_http_limits(limits(30.0, 30.0, 4))).await;
    server.set_frame(frame()).unwrap();
    let mut idle = Vec::new();
    for _ in 0..4 {
        idle.push(TcpStream::connect(addr).await.unwrap());
    }
    // Give the server a moment to take them all.
    tokio::time::sleep(Duration::from_millis(200)).await;
    // The fifth is closed at once, without an answer.
    let mut fifth = TcpStream::connect(addr).await.unwrap();
    let _ = fifth
        .write_all(b"GET / HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n")
        .await;
    let (reply, closed) = read_until_closed(&mut fifth, Duration::from_secs(3)).await;
    assert!(
        reply.is_empty() && closed.is_some(),
        "{:?}",
        String::from_utf8_lossy(&reply)
    );
    // One closed: room for another.
    drop(idle.pop());
    tokio::time::sleep(Duration::from_millis(200)).await;
    assert_eq!(request(addr, "GET", "/", None, None).await.status, 200);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn answers_carry_security_headers_and_unknown_things_a_json_404() {
    let (addr, server, _sink, _stop) = start_with(|s| s).await;
    server.set_frame(frame()).unwrap();
    let page = request(addr, "GET", "/", None, None).await;
    let api = request(addr, "GET", "/api/state", Some(TOKEN), None).await;
    for (what, r) in [("page", &page), ("api", &api)] {
        let h = r.headers.to_ascii_lowercase();
        for header in [
            "content-security-policy: default-src 'self'",
            "x-content-type-options: nosniff",
            "x-frame-options: deny",
            "referrer-policy: no-referrer",
        ] {
            assert!(h.contains(header), "{what} lacks {header}: {h}");
        }
    }
    assert!(
        api.headers
            .to_ascii_lowercase()
            .contains("cache-control: no-store")
    );

    for path in ["/api/frames/3", "/api/nothing"] {
        let r = request(addr, "GET", path, Some(TOKEN), None).await;
        assert_eq!(r.status, 404, "{path}");
        let e: serde_json::Value = serde_json::from_slice(&r.body).unwrap();
        assert!(e["error"].as_str().unwrap().contains(path), "{e}");
    }
    let state: serde_json::Value = serde_json::from_slice(&api.body).unwrap();
    let id = state["frame_id"].as_u64().unwrap();
    let ok = request(
        addr,
        "GET",
        &format!("/api/frame.png?id={id}"),
        Some(TOKEN),
        None,
    )
    .await;
    assert_eq!(ok.status, 200);
    let missing = request(addr, "GET", "/api/frame.png?id=999", Some(TOKEN), None).await;
    assert_eq!(missing.status, 404);
    let e: serde_json::Value = serde_json::from_slice(&missing.body).unwrap();
    assert!(e["error"].as_str().unwrap().contains("frame 999"), "{e}");
    let bad = request(addr, "GET", "/api/frame.png?id=x", Some(TOKEN), None).await;
    assert_eq!(bad.status, 400);
}

/// 100 slow-loris clients (headers a byte a second, reconnecting when cut off) and 100 busy
/// ones (a state request every 50 ms each, keep-alive, in the token's default session) for
/// 30 s; a teacher's state, click and reset requests meanwhile, at the default limits.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_teacher_is_answered_quickly_under_200_hostile_and_busy_clients() {
    let (addr, server, _sink, _stop) = start_with(|s| s).await;
    server.set_frame(frame()).unwrap();
    let run = Duration::from_secs(30);
    let until = Instant::now() + run;

    let mut clients = Vec::new();
    for i in 0..100 {
        clients.push(tokio::spawn(async move {
            let mut cut_off = 0u32;
            while Instant::now() < until {
                let Ok(mut s) = TcpStream::connect(addr).await else {
                    tokio::time::sleep(Duration::from_millis(100)).await;
                    continue;
                };
                let _ = s.write_all(b"GET /api/state HTTP/1.1\r\nHost: x\r\n").await;
                let mut alive = true;
                while alive && Instant::now() < until {
                    tokio::time::sleep(Duration::from_millis(1000 + i)).await;
                    alive = s.write_all(b"a").await.is_ok() && s.flush().await.is_ok();
                    // A closed connection shows on the read side first.
                    let mut b = [0u8; 1];
                    if let Ok(Ok(0)) =
                        tokio::time::timeout(Duration::from_millis(1), s.read(&mut b)).await
                    {
                        alive = false;
                    }
                }
                cut_off += u32::from(!alive);
            }
            cut_off
        }));
    }
    let mut busy = Vec::new();
    for i in 0..100 {
        busy.push(tokio::spawn(async move {
            tokio::time::sleep(Duration::from_millis(i)).await;
            let mut answered = 0u32;
            let mut s = TcpStream::connect(addr).await.unwrap();
            while Instant::now() < until {
                let req = format!(
                    "GET /api/state HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {TOKEN}\r\n\r\n"
                );
                if s.write_all(req.as_bytes()).await.is_err() {
                    s = TcpStream::connect(addr).await.unwrap();
                    continue;
                }
                // Read one answer: headers, then Content-Length bytes.
                let mut got = Vec::new();
                let mut buf = [0u8; 8192];
                let complete = loop {
                    match s.read(&mut buf).await {
                        Ok(0) | Err(_) => break false,
                        Ok(n) => got.extend_from_slice(&buf[..n]),
                    }
                    if let Some(end) = got.windows(4).position(|w| w == b"\r\n\r\n") {
                        let head = String::from_utf8_lossy(&got[..end]).to_ascii_lowercase();
                        let len: usize = head
                            .lines()
                            .find_map(|l| l.strip_prefix("content-length: "))
                            .and_then(|v| v.trim().parse().ok())
                            .unwrap_or(0);
                        if got.len() >= end + 4 + len {
                            break true;
                        }
                    }
                };
                if complete {
                    answered += 1;
                } else {
                    s = TcpStream::connect(addr).await.unwrap();
                }
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
            answered
        }));
    }

    // The teacher: a fresh connection per request, as after a page reload; from 2 s in.
    tokio::time::sleep(Duration::from_secs(2)).await;
    let mut latencies = Vec::new();
    let mut n = 0u32;
    while Instant::now() + Duration::from_secs(1) < until {
        let clock = Instant::now();
        let r = if n % 10 == 0 {
            request(addr, "POST", "/api/reset", Some(TOKEN), None).await
        } else if n % 2 == 0 {
            request(addr, "GET", "/api/state", Some(TOKEN), None).await
        } else {
            let body = format!(r#"{{"x":{},"y":30,"positive":true}}"#, 32 + n % 30);
            request(addr, "POST", "/api/click", Some(TOKEN), Some(&body)).await
        };
        latencies.push(clock.elapsed());
        assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
        n += 1;
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    let mut cut_off = 0;
    for c in clients {
        cut_off += c.await.unwrap();
    }
    let mut answered = 0;
    for b in busy {
        answered += b.await.unwrap();
    }
    latencies.sort();
    let at = |q: f64| latencies[((latencies.len() - 1) as f64 * q) as usize];
    let summary = format!(
        "{} teacher requests: median {:?}, p95 {:?}, max {:?}; busy clients answered {answered} times; slow-loris connections cut off {cut_off} times",
        latencies.len(),
        at(0.5),
        at(0.95),
        latencies.last().unwrap()
    );
    eprintln!("{summary}");
    assert!(at(0.95) < Duration::from_millis(200), "{summary}");
    // Each slow-loris connection is cut at the 10 s header limit: two or more times in 30 s.
    assert!(cut_off >= 150, "{summary}");
    assert!(answered > 100 * 100, "{summary}");
}

/// Malformed JSON bodies on every route that takes one (random bytes, cut-off and mutated valid
/// bodies, deep nesting, wrong types, huge numbers): each a 4xx with a JSON error, never a 5xx,
/// and the server answers a valid request after them.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn malformed_bodies_get_a_4xx_and_leave_the_server_up() {
    use rand::rngs::StdRng;
    use rand::{Rng, SeedableRng};
    let (addr, server, _sink, _stop) = start_with(|s| s).await;
    server.set_frame(frame()).unwrap();
    let valid = [
        ("/api/click", r#"{"x":40,"y":30,"positive":true}"#),
        ("/api/accept", r#"{"task":"cup_handle"}"#),
        ("/api/tasks", r#"{"name":"cup_handle"}"#),
        ("/api/tasks/rename", r#"{"from":"cup","to":"cup_handle"}"#),
    ];
    let mut rng = StdRng::seed_from_u64(3);
    let mut bodies: Vec<Vec<u8>> = vec![
        b"[".repeat(5000),
        br#"{"x":1e400,"y":-1,"positive":"yes"}"#.to_vec(),
        br#"{"x":4294967296,"y":0,"positive":true}"#.to_vec(),
        br#"{"task":"../../etc"}"#.to_vec(),
        br#"{"name":""}"#.to_vec(),
        b"null".to_vec(),
    ];
    for (_, body) in valid {
        for _ in 0..25 {
            let mut b = body.as_bytes().to_vec();
            match rng.random_range(0..3) {
                0 => b.truncate(rng.random_range(0..b.len())),
                1 => {
                    let i = rng.random_range(0..b.len());
                    b[i] = rng.random();
                }
                _ => b = (0..rng.random_range(1..64)).map(|_| rng.random()).collect(),
            }
            bodies.push(b);
        }
    }
    for (path, _) in valid {
        for body in &bodies {
            let body = String::from_utf8_lossy(body);
            let r = request(addr, "POST", path, Some(TOKEN), Some(&body)).await;
            assert!(
                (200..500).contains(&r.status),
                "POST {path} {body:?}: {} {}",
                r.status,
                String::from_utf8_lossy(&r.body)
            );
            if r.status >= 400 {
                let e: serde_json::Value = serde_json::from_slice(&r.body).unwrap_or_else(|_| {
                    panic!(
                        "POST {path} {body:?}: not a JSON error: {}",
                        String::from_utf8_lossy(&r.body)
                    )
                });
                assert!(e["error"].is_string(), "{e}");
            }
        }
    }
    assert_eq!(
        request(addr, "GET", "/api/state", Some(TOKEN), None)
            .await
            .status,
        200
    );
}
