//! The load generator's library against an in-process server: a few
//! wearables for a short while. Checks that fixes come back and that the
//! summary adds up; never timings (speed is measured with the generator
//! itself and criterion, see docs/PERFORMANCE.md).

use retroloc_tools::demo::LocalServer;
use retroloc_tools::loadgen::{self, LoadConfig, Mode, Summary, Target};

#[track_caller]
fn check_consistent(s: &Summary) {
    assert!(s.answered <= s.sent, "{s:?}");
    assert_eq!(s.fixes + s.no_fix, s.answered, "{s:?}");
    let l = &s.latency;
    assert!(
        0.0 < l.p50_ms && l.p50_ms <= l.p90_ms && l.p90_ms <= l.p99_ms,
        "{l:?}"
    );
    assert!(l.p99_ms <= l.p999_ms && l.p999_ms <= l.max_ms, "{l:?}");
    assert!((s.fixes_per_s - s.answered as f64 / s.seconds).abs() < 1e-9);
    assert!(s.cores >= 1);
    // Every send of the window is answered, replaced by a newer one, left
    // unanswered or was never made (late): nothing is counted twice.
    assert!(s.answered + s.unanswered <= s.sent, "{s:?}");
    let text = s.to_text();
    assert!(text.contains("latency ms: p50"), "{text}");
    let json: serde_json::Value = serde_json::to_value(s).unwrap();
    assert_eq!(json["answered"].as_u64(), Some(s.answered));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn detections_come_back_as_fixes() {
    let mut config = LoadConfig::new(3, 10.0, 2.0);
    config.warmup_s = 0.5;
    let s = loadgen::run(&config).await.unwrap();
    assert_eq!((s.wearables, s.connected), (3, 3), "{s:?}");
    assert_eq!(s.mode, Some(Mode::Detections));
    assert_eq!(s.errors, 0, "{:?}", s.error_samples);
    assert!(s.error_samples.is_empty());
    // 3 wearables at 10 Hz for 2 s: 60 sends, less any the (possibly busy)
    // test machine could not make on time.
    assert_eq!(s.sent + s.late_sends, 60, "{s:?}");
    assert!(s.answered >= s.sent / 2, "{s:?}");
    // The walk always sees markers of the map: every answer has a position.
    assert_eq!(s.no_fix, 0, "{s:?}");
    assert!(s.pairs_per_s_per_core.is_none());
    check_consistent(&s);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pairs_are_detected_by_the_server() {
    let mut config = LoadConfig::new(1, 4.0, 1.5);
    config.warmup_s = 0.5;
    config.mode = Mode::Pairs;
    let s = loadgen::run(&config).await.unwrap();
    assert_eq!(s.connected, 1, "{s:?}");
    assert_eq!(s.errors, 0, "{:?}", s.error_samples);
    assert!(s.fixes >= 1, "{s:?}");
    let per_core = s.pairs_per_s_per_core.unwrap();
    assert!((per_core - s.fixes_per_s / s.cores as f64).abs() < 1e-9);
    check_consistent(&s);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_refused_token_is_counted_as_errors_not_fixes() {
    let scene = retroloc_sim::Scene::builtin("paper").unwrap();
    let server = LocalServer::start_with("127.0.0.1:0".parse().unwrap(), &scene, |c| {
        c.max_messages_per_s = 60.0;
        c.pool_size = 1;
    })
    .await
    .unwrap();
    let mut config = LoadConfig::new(2, 10.0, 0.5);
    config.warmup_s = 0.0;
    config.target = Some(Target {
        url: server.ws_url(),
        token: "rlt_not_a_token".into(),
        building: loadgen::BUILDING.into(),
    });
    let s = loadgen::run(&config).await.unwrap();
    server.stop().await.unwrap();
    assert_eq!((s.connected, s.errors, s.sent, s.answered), (0, 2, 0, 0));
    assert!(
        s.error_samples.iter().all(|e| e.contains("401")),
        "{:?}",
        s.error_samples
    );
}

#[test]
fn bad_options_are_refused() {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    for config in [
        LoadConfig::new(0, 15.0, 1.0),
        LoadConfig::new(1, 0.0, 1.0),
        LoadConfig::new(1, 15.0, -1.0),
    ] {
        let e = rt.block_on(loadgen::run(&config)).unwrap_err();
        assert!(e.to_string().starts_with("--"), "{e}");
    }
}
