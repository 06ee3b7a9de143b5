//! The teaching API over real HTTP on loopback.

mod common;

use std::sync::Arc;

use common::{Reply, TOKEN, frame, request, request_in, start};
use gasflow_teach::web::auth::TokenSet;
use gasflow_teach::web::{SessionState, TeachServer};
use gasflow_teach::{ProbabilityMap, RgbImage, SegmenterConfig};

fn state(r: &Reply) -> SessionState {
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    serde_json::from_slice(&r.body).unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn clicks_undo_and_accept_over_http() {
    let (addr, server, sink, stop) = start().await;
    // Before any frame: a clear conflict, not a hang or a panic.
    assert_eq!(
        request(addr, "GET", "/api/state", Some(TOKEN), None)
            .await
            .status,
        409
    );
    server.set_frame(frame()).unwrap();

    let page = request(addr, "GET", "/", None, None).await;
    assert_eq!(page.status, 200);
    assert!(String::from_utf8_lossy(&page.body).contains("app.js"));

    let png = request(addr, "GET", "/api/frame.png", Some(TOKEN), None).await;
    assert_eq!(png.status, 200);
    assert!(png.body.starts_with(b"\x89PNG"));

    let s = state(
        &request(
            addr,
            "POST",
            "/api/click",
            Some(TOKEN),
            Some(r#"{"x":48,"y":32,"positive":true}"#),
        )
        .await,
    );
    assert_eq!((s.width, s.height, s.clicks.len()), (96, 64, 1));
    // The square is 36 x 32 = 1152 pixels.
    assert!((1000..1300).contains(&s.area), "area {}", s.area);
    assert_eq!(
        s.mask_rle.iter().map(|&r| r as usize).sum::<usize>(),
        96 * 64
    );

    let s2 = state(
        &request(
            addr,
            "POST",
            "/api/click",
            Some(TOKEN),
            Some(r#"{"x":5,"y":5,"positive":false}"#),
        )
        .await,
    );
    assert_eq!(s2.clicks.len(), 2);
    let back = state(&request(addr, "POST", "/api/undo", Some(TOKEN), None).await);
    assert_eq!(back.mask_rle, s.mask_rle);
    assert!(back.can_redo);
    let again = state(&request(addr, "POST", "/api/redo", Some(TOKEN), None).await);
    assert_eq!(again.clicks.len(), 2);

    let ok = request(
        addr,
        "POST",
        "/api/accept",
        Some(TOKEN),
        Some(r#"{"task":"cup_handle"}"#),
    )
    .await;
    assert_eq!(ok.status, 200, "{}", String::from_utf8_lossy(&ok.body));
    {
        let stored = sink.0.lock().unwrap();
        assert_eq!(stored.len(), 1);
        assert_eq!(stored[0].task.as_str(), "cup_handle");
        assert_eq!(stored[0].clicks.len(), 2);
    }

    let cleared = state(&request(addr, "POST", "/api/reset", Some(TOKEN), None).await);
    assert_eq!((cleared.clicks.len(), cleared.area), (0, 0));
    let _ = stop.send(());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn refuses_missing_tokens_and_bad_input() {
    let (addr, server, sink, stop) = start().await;
    server.set_frame(frame()).unwrap();
    let none = request(addr, "GET", "/api/state", None, None).await;
    assert_eq!(none.status, 401);
    assert!(
        none.headers
            .to_ascii_lowercase()
            .contains("www-authenticate: bearer")
    );
    assert_eq!(
        request(
            addr,
            "GET",
            "/api/state",
            Some("wrong-token-0123456789"),
            None
        )
        .await
        .status,
        401
    );
    assert_eq!(
        request(
            addr,
            "POST",
            "/api/click",
            Some("x"),
            Some(r#"{"x":1,"y":1,"positive":true}"#)
        )
        .await
        .status,
        401
    );

    // Outside the frame, malformed, unknown fields, too large.
    assert_eq!(
        request(
            addr,
            "POST",
            "/api/click",
            Some(TOKEN),
            Some(r#"{"x":96,"y":0,"positive":true}"#)
        )
        .await
        .status,
        400
    );
    assert!(
        request(
            addr,
            "POST",
            "/api/click",
            Some(TOKEN),
            Some(r#"{"x":-1,"y":0,"positive":true}"#)
        )
        .await
        .status
            >= 400
    );
    assert!(
        request(addr, "POST", "/api/click", Some(TOKEN), Some("not json"))
            .await
            .status
            >= 400
    );
    assert!(
        request(
            addr,
            "POST",
            "/api/click",
            Some(TOKEN),
            Some(r#"{"x":1,"y":1,"positive":true,"z":1}"#)
        )
        .await
        .status
            >= 400
    );
    let huge = format!(r#"{{"task":"{}"}}"#, "a".repeat(64 * 1024));
    assert_eq!(
        request(addr, "POST", "/api/accept", Some(TOKEN), Some(&huge))
            .await
            .status,
        413
    );

    // Accepting an empty mask or a name that escapes the store is refused.
    assert_eq!(
        request(
            addr,
            "POST",
            "/api/accept",
            Some(TOKEN),
            Some(r#"{"task":"cup"}"#)
        )
        .await
        .status,
        400
    );
    state(
        &request(
            addr,
            "POST",
            "/api/click",
            Some(TOKEN),
            Some(r#"{"x":48,"y":32,"positive":true}"#),
        )
        .await,
    );
    for bad in ["../etc", "a/b", "..", ""] {
        let body = serde_json::json!({ "task": bad }).to_string();
        assert_eq!(
            request(addr, "POST", "/api/accept", Some(TOKEN), Some(&body))
                .await
                .status,
            400,
            "{bad:?}"
        );
    }
    assert!(sink.0.lock().unwrap().is_empty());
    let _ = stop.send(());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn review_mode_starts_from_the_prediction() {
    let (addr, server, sink, stop) = start().await;
    let prediction: Vec<f32> = (0..96 * 64)
        .map(|i| {
            if (30..66).contains(&(i % 96)) && (16..48).contains(&(i / 96)) {
                0.8
            } else {
                0.1
            }
        })
        .collect();
    server
        .set_frame_with_prediction(
            frame(),
            Some(ProbabilityMap::new(96, 64, prediction).unwrap()),
        )
        .unwrap();
    let s = state(&request(addr, "GET", "/api/state", Some(TOKEN), None).await);
    assert!(s.reviewing);
    assert!(s.clicks.is_empty());
    assert!((1000..1300).contains(&s.area), "area {}", s.area);
    let ok = request(
        addr,
        "POST",
        "/api/accept",
        Some(TOKEN),
        Some(r#"{"task":"review"}"#),
    )
    .await;
    assert_eq!(ok.status, 200);
    assert_eq!(sink.0.lock().unwrap()[0].clicks.len(), 0);
    // A prediction of the wrong size is refused.
    assert!(
        server
            .set_frame_with_prediction(
                frame(),
                Some(ProbabilityMap::new(2, 2, vec![0.0; 4]).unwrap())
            )
            .is_err()
    );
    let _ = stop.send(());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn task_picker_over_http_with_the_task_store() {
    use gasflow_teach::TaskStore;
    use gasflow_teach::web::task_name::TaskName;
    use gasflow_teach::web::{AdaptationStatus, FrameOrigin, TaskList};

    let dir = tempfile::tempdir().unwrap();
    let store = Arc::new(TaskStore::open(dir.path()).unwrap());
    let server = TeachServer::new(
        TokenSet::from_tokens(&[TOKEN]).unwrap(),
        store.clone(),
        SegmenterConfig::default(),
    );
    let (addr, stop) = common::serve_on_loopback(&server).await;
    let list = |r: Reply| -> TaskList {
        assert!(
            r.status == 200 || r.status == 201,
            "{} {}",
            r.status,
            String::from_utf8_lossy(&r.body)
        );
        serde_json::from_slice(&r.body).unwrap()
    };

    assert_eq!(
        request(addr, "GET", "/api/tasks", None, None).await.status,
        401
    );
    assert!(
        list(request(addr, "GET", "/api/tasks", Some(TOKEN), None).await)
            .tasks
            .is_empty()
    );
    let created = request(
        addr,
        "POST",
        "/api/tasks",
        Some(TOKEN),
        Some(r#"{"name":"cup"}"#),
    )
    .await;
    assert_eq!(created.status, 201);
    let l = list(created);
    assert_eq!(
        (l.tasks[0].name.as_str(), l.tasks[0].demonstrations),
        ("cup", 0)
    );
    assert_eq!(l.tasks[0].adaptation, AdaptationStatus::NotAdapted);
    assert_eq!(
        request(
            addr,
            "POST",
            "/api/tasks",
            Some(TOKEN),
            Some(r#"{"name":"cup"}"#)
        )
        .await
        .status,
        409
    );
    for bad in ["../x", "..", "a/b", ""] {
        let body = serde_json::json!({ "name": bad }).to_string();
        assert_eq!(
            request(addr, "POST", "/api/tasks", Some(TOKEN), Some(&body))
                .await
                .status,
            400,
            "{bad:?}"
        );
        let body = serde_json::json!({ "from": "cup", "to": bad }).to_string();
        assert_eq!(
            request(addr, "POST", "/api/tasks/rename", Some(TOKEN), Some(&body))
                .await
                .status,
            400,
            "{bad:?}"
        );
    }
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);

    // Accept into it, then rename: the count follows, the adaptation status too.
    server
        .set_frame_from(
            frame(),
            FrameOrigin {
                scene: "s".into(),
                frame_index: 9,
            },
        )
        .unwrap();
    state(
        &request(
            addr,
            "POST",
            "/api/click",
            Some(TOKEN),
            Some(r#"{"x":48,"y":32,"positive":true}"#),
        )
        .await,
    );
    let ok = request(
        addr,
        "POST",
        "/api/accept",
        Some(TOKEN),
        Some(r#"{"task":"cup"}"#),
    )
    .await;
    assert_eq!(ok.status, 200, "{}", String::from_utf8_lossy(&ok.body));
    let accepted: serde_json::Value = serde_json::from_slice(&ok.body).unwrap();
    assert_eq!(accepted["published"], false);
    // The dataflow's messages: a newer one replaces, an older one (out of order) does not.
    let adapted = gasflow_schemas::AdaptationStatus::adapted("cup", 1, 30, Some(0.5), None, 200);
    assert!(server.set_adaptation_status(&adapted).unwrap());
    let late = gasflow_schemas::AdaptationStatus::adapting("cup", 1, 100);
    assert!(!server.set_adaptation_status(&late).unwrap());
    let bad = gasflow_schemas::AdaptationStatus::adapting("../cup", 1, 300);
    assert!(server.set_adaptation_status(&bad).is_err());
    let expected = AdaptationStatus::Adapted {
        demonstrations: 1,
        steps: 30,
        loss: Some(0.5),
        seconds: None,
        updated_ns: 200,
    };
    let renamed = list(
        request(
            addr,
            "POST",
            "/api/tasks/rename",
            Some(TOKEN),
            Some(r#"{"from":"cup","to":"cup_handle"}"#),
        )
        .await,
    );
    assert_eq!(renamed.tasks.len(), 1);
    assert_eq!(
        (
            renamed.tasks[0].name.as_str(),
            renamed.tasks[0].demonstrations
        ),
        ("cup_handle", 1)
    );
    assert_eq!(renamed.tasks[0].adaptation, expected);
    assert_eq!(
        request(
            addr,
            "POST",
            "/api/tasks/rename",
            Some(TOKEN),
            Some(r#"{"from":"cup","to":"x"}"#)
        )
        .await
        .status,
        404
    );
    request(
        addr,
        "POST",
        "/api/tasks",
        Some(TOKEN),
        Some(r#"{"name":"fork"}"#),
    )
    .await;
    assert_eq!(
        request(
            addr,
            "POST",
            "/api/tasks/rename",
            Some(TOKEN),
            Some(r#"{"from":"fork","to":"cup_handle"}"#)
        )
        .await
        .status,
        409
    );
    let d = store
        .read(
            &TaskName::parse("cup_handle").unwrap(),
            accepted["id"].as_str().unwrap(),
        )
        .unwrap();
    assert_eq!((d.scene.as_str(), d.frame_index), ("s", 9));
    assert_eq!(d.rgb, frame().data);
    let _ = stop.send(());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn predictions_find_their_frame_for_review() {
    use gasflow_teach::web::FrameOrigin;

    let (addr, server, _sink, stop) = start().await;
    let origin = |i| FrameOrigin {
        scene: "s".into(),
        frame_index: i,
    };
    let square: Vec<f32> = (0..96 * 64)
        .map(|i| {
            if (30..66).contains(&(i % 96)) && (16..48).contains(&(i / 96)) {
                0.9
            } else {
                0.05
            }
        })
        .collect();
    let prediction = ProbabilityMap::new(96, 64, square).unwrap();
    assert!(
        server
            .offer_prediction(&origin(1), None, prediction.clone())
            .unwrap()
            .is_none(),
        "no frame yet"
    );
    assert_eq!(
        request(addr, "POST", "/api/review", Some(TOKEN), None)
            .await
            .status,
        409
    );
    let first = server.set_frame_from(frame(), origin(1)).unwrap();
    let newest = server.set_frame_from(frame(), origin(2)).unwrap();
    // The prediction arrives after a newer frame: it still finds its own.
    assert_eq!(
        server
            .offer_prediction(&origin(1), Some("cup".into()), prediction.clone())
            .unwrap(),
        Some(first)
    );
    assert!(
        server
            .offer_prediction(
                &origin(1),
                None,
                ProbabilityMap::new(2, 2, vec![0.5; 4]).unwrap()
            )
            .is_err()
    );
    let plain = state(&request(addr, "POST", "/api/session", Some(TOKEN), None).await);
    assert_eq!(
        (plain.frame_id, plain.reviewing, plain.review_frame_id),
        (newest, false, Some(first))
    );
    let review = state(&request(addr, "POST", "/api/review", Some(TOKEN), None).await);
    assert_eq!((review.frame_id, review.reviewing), (first, true));
    assert_eq!(review.prediction_task.as_deref(), Some("cup"));
    assert!((1000..1300).contains(&review.area), "area {}", review.area);
    let _ = stop.send(());
}

/// A frame with a different colour, so that sessions on different frames can be told apart.
fn frame_blue() -> RgbImage {
    let mut f = frame();
    for px in f.data.chunks_mut(3) {
        if px == [210, 30, 30] {
            px.copy_from_slice(&[30, 30, 210]);
        }
    }
    f
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_teachers_click_at_once_without_mixing() {
    let (addr, server, sink, stop) = start().await;
    server.set_frame(frame()).unwrap();
    let click = |session: &'static str, x: u32, y: u32, positive: bool| {
        let body = format!(r#"{{"x":{x},"y":{y},"positive":{positive}}}"#);
        async move {
            request_in(
                addr,
                "POST",
                "/api/click",
                Some(TOKEN),
                Some(session),
                Some(&body),
            )
            .await
        }
    };
    let call = |session: &'static str, method: &'static str, path: &'static str| async move {
        request_in(addr, method, path, Some(TOKEN), Some(session), None).await
    };

    // Both click at the same time: teacher A on the square, teacher B on the background.
    let (a, b) = tokio::join!(
        click("teacher-a", 48, 32, true),
        click("teacher-b", 5, 5, true)
    );
    let (a, b) = (state(&a), state(&b));
    assert_eq!((a.clicks.len(), a.clicks[0].x), (1, 48));
    assert_eq!((b.clicks.len(), b.clicks[0].x), (1, 5));
    assert!(
        (1000..1300).contains(&a.area),
        "A's mask is the square: {}",
        a.area
    );
    // B's click near the border (a weak background seed) makes a small mask of its own.
    assert!(b.area < 1000, "B's mask is not A's square: {}", b.area);
    // A clicks again while B undoes: neither sees the other's change.
    let (a, b) = tokio::join!(
        click("teacher-a", 10, 10, false),
        call("teacher-b", "POST", "/api/undo")
    );
    let (a, b) = (state(&a), state(&b));
    assert_eq!(a.clicks.len(), 2);
    assert!(b.clicks.is_empty() && b.can_redo);

    // The camera moves on; B starts over on the new frame, A keeps its own.
    let blue = server.set_frame(frame_blue()).unwrap();
    let b = state(&call("teacher-b", "POST", "/api/session").await);
    assert_eq!(b.frame_id, blue);
    let a = state(&call("teacher-a", "GET", "/api/state").await);
    assert_eq!(
        (a.frame_id, a.latest_frame_id, a.clicks.len()),
        (1, blue, 2)
    );
    let png = call("teacher-b", "GET", "/api/frame.png").await;
    let b_frame = image::load_from_memory(&png.body).unwrap().to_rgb8();
    assert_eq!(b_frame.get_pixel(48, 32).0, [30, 30, 210]);

    // A accepts: the demonstration is A's mask on A's frame, with A's clicks only.
    let ok = request_in(
        addr,
        "POST",
        "/api/accept",
        Some(TOKEN),
        Some("teacher-a"),
        Some(r#"{"task":"cup_handle"}"#),
    )
    .await;
    assert_eq!(ok.status, 200, "{}", String::from_utf8_lossy(&ok.body));
    {
        let stored = sink.0.lock().unwrap();
        assert_eq!(stored.len(), 1);
        assert_eq!(stored[0].frame_id, 1);
        assert_eq!(stored[0].clicks.len(), 2);
        assert_eq!(stored[0].frame.data, frame().data);
    }

    // A client without the header has its own session per token, on the newest frame.
    let plain = state(&request(addr, "GET", "/api/state", Some(TOKEN), None).await);
    assert_eq!((plain.frame_id, plain.clicks.len()), (blue, 0));
    assert_eq!(server.session_count(), 3);
    // A session id that is not a plain word is refused.
    let bad = request_in(addr, "GET", "/api/state", Some(TOKEN), Some("../a"), None).await;
    assert_eq!(bad.status, 400, "{}", String::from_utf8_lossy(&bad.body));
    let _ = stop.send(());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sessions_are_bounded_and_expire() {
    use gasflow_teach::web::session_table::SessionLimits;
    let (addr, server, _sink, stop) = start().await;
    let server = server.with_session_limits(SessionLimits {
        max_sessions: 2,
        idle_seconds: 1,
        ..SessionLimits::default()
    });
    server.set_frame(frame()).unwrap();
    let get = |session: &'static str| async move {
        request_in(addr, "GET", "/api/state", Some(TOKEN), Some(session), None).await
    };
    assert_eq!(get("one").await.status, 200);
    assert_eq!(get("two").await.status, 200);
    let full = get("three").await;
    assert_eq!(full.status, 503);
    assert!(
        String::from_utf8_lossy(&full.body).contains("2 teaching sessions"),
        "{}",
        String::from_utf8_lossy(&full.body)
    );
    // The existing ones still answer; once they are unused for a second, a new one fits.
    assert_eq!(get("one").await.status, 200);
    tokio::time::sleep(std::time::Duration::from_millis(1100)).await;
    assert_eq!(get("three").await.status, 200);
    assert_eq!(server.session_count(), 1);
    let _ = stop.send(());
}
