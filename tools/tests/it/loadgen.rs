//! The load generator's library against an in-process server: a few
//! wearables for a short while. Checks that fixes come back and that the
//! summary adds up; never timings (speed is measured with the generator
//! itself and criterion, see docs/PERFORMANCE.md).

use retroloc_tools::demo::LocalServer;
use retroloc_tools::loadgen::{
    self, FeedPair, LoadConfig, Mode, PairEncoding, ServerSummary, Summary, Target,
};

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
    // The servers' shares add up to the whole.
    assert_eq!(s.per_server.len(), s.urls.len());
    assert_eq!(s.urls.first(), Some(&s.url));
    let sum = |f: fn(&ServerSummary) -> u64| s.per_server.iter().map(f).sum::<u64>();
    assert_eq!(sum(|v| v.answered), s.answered, "{s:?}");
    assert_eq!(sum(|v| v.sent), s.sent, "{s:?}");
    assert_eq!(
        s.per_server.iter().map(|v| v.wearables).sum::<usize>(),
        s.wearables
    );
    for p in &s.feed_pairs {
        assert_eq!(p.seen + p.missing, p.answered, "{p:?}");
        assert_eq!(p.same_server, p.made_on == p.seen_on);
        assert_eq!(p.latency.is_some(), p.seen > 0, "{p:?}");
        if let Some(l) = &p.latency {
            assert!(l.p50_ms <= l.p99_ms && l.p99_ms <= l.max_ms, "{p:?}");
        }
    }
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
async fn thin_and_png_pairs_are_detected_by_the_server() {
    for (encoding, most_bytes) in [(PairEncoding::Thin, 200_000), (PairEncoding::Png, 500_000)] {
        let mut config = LoadConfig::new(1, 4.0, 1.5);
        config.warmup_s = 0.5;
        config.mode = Mode::Pairs;
        config.pair_encoding = encoding;
        let s = loadgen::run(&config).await.unwrap();
        assert_eq!(s.errors, 0, "{encoding:?}: {:?}", s.error_samples);
        assert!(s.fixes >= 1, "{encoding:?}: {s:?}");
        let (e, bytes) = s.pair.unwrap();
        assert_eq!(e, encoding);
        assert!(
            bytes > 10_000 && bytes < most_bytes,
            "{encoding:?}: {bytes} bytes"
        );
        check_consistent(&s);
    }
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
    config.targets = vec![Target::new(
        &server.ws_url(),
        "rlt_not_a_token",
        loadgen::BUILDING,
    )];
    let s = loadgen::run(&config).await.unwrap();
    server.stop().await.unwrap();
    assert_eq!((s.connected, s.errors, s.sent, s.answered), (0, 2, 0, 0));
    assert!(
        s.error_samples.iter().all(|e| e.contains("401")),
        "{:?}",
        s.error_samples
    );
}

/// A load on `servers`, with a feed subscriber on each.
async fn subscribed(wearables: usize, servers: &[&LocalServer]) -> Summary {
    let mut config = LoadConfig::new(wearables, 10.0, 1.0);
    config.warmup_s = 0.3;
    config.subscribe = true;
    config.targets = servers
        .iter()
        .map(|s| {
            let mut t = Target::new(&s.ws_url(), &s.submit_token, &s.building);
            t.read_token = Some(s.read_token.clone());
            t
        })
        .collect();
    loadgen::run(&config).await.unwrap()
}

async fn local() -> LocalServer {
    let scene = retroloc_sim::Scene::builtin("paper").unwrap();
    LocalServer::start_with("127.0.0.1:0".parse().unwrap(), &scene, |c| {
        c.pool_size = 1;
    })
    .await
    .unwrap()
}

#[track_caller]
fn pair(s: &Summary, made_on: usize, seen_on: usize) -> &FeedPair {
    s.feed_pairs
        .iter()
        .find(|p| (p.made_on, p.seen_on) == (made_on, seen_on))
        .unwrap_or_else(|| panic!("no pair ({made_on}, {seen_on}): {s:?}"))
}

/// One server: its own feed shows every fix its wearables were answered.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_in_process_servers_feed_shows_every_fix() {
    let mut config = LoadConfig::new(3, 10.0, 1.0);
    config.warmup_s = 0.3;
    config.subscribe = true;
    let s = loadgen::run(&config).await.unwrap();
    assert_eq!(s.errors, 0, "{:?}", s.error_samples);
    assert_eq!(s.feed_subscribers.len(), 1);
    let f = &s.feed_subscribers[0];
    assert!(f.connected && f.error.is_none() && f.skipped == 0, "{f:?}");
    assert!(f.fixes >= s.answered, "{s:?}");
    assert_eq!(s.feed_pairs.len(), 1);
    let own = pair(&s, 0, 0);
    assert!(own.same_server);
    assert_eq!((own.answered, own.missing), (s.answered, 0), "{own:?}");
    assert!(own.answered > 0);
    check_consistent(&s);
    let text = s.to_text();
    assert!(text.contains("on the feed of server 0 (its own)"), "{text}");
}

/// Two servers that do not share their fixes: each feed shows its own
/// server's fixes and misses every one of the other's.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn servers_that_do_not_share_fixes_miss_each_others() {
    let (a, b) = (local().await, local().await);
    let s = subscribed(4, &[&a, &b]).await;
    a.stop().await.unwrap();
    b.stop().await.unwrap();
    assert_eq!(s.errors, 0, "{:?}", s.error_samples);
    assert_eq!(s.urls.len(), 2);
    assert_eq!(s.per_server[0].wearables, 2);
    assert_eq!(s.feed_pairs.len(), 4);
    for x in 0..2 {
        let answered = s.per_server[x].answered;
        assert!(answered > 0, "{s:?}");
        let own = pair(&s, x, x);
        assert_eq!((own.answered, own.missing), (answered, 0), "{own:?}");
        let other = pair(&s, x, 1 - x);
        assert!(!other.same_server);
        assert_eq!((other.answered, other.seen), (answered, 0), "{other:?}");
    }
    check_consistent(&s);
}

/// One server given twice stands for two replicas that share every fix:
/// each feed shows the fixes made on the other.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn replicas_that_share_fixes_show_each_others() {
    let a = local().await;
    let s = subscribed(4, &[&a, &a]).await;
    a.stop().await.unwrap();
    assert_eq!(s.errors, 0, "{:?}", s.error_samples);
    for (x, y) in [(0, 1), (1, 0)] {
        let p = pair(&s, x, y);
        assert!(!p.same_server && p.answered > 0, "{p:?}");
        assert_eq!(p.missing, 0, "{p:?}");
    }
    check_consistent(&s);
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
