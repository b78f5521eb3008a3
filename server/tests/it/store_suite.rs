//! One suite of store tests run over both backends: the embedded SQLite
//! store and a private PostgreSQL server (skipped with a visible line when
//! PostgreSQL is not installed, see [`crate::services`]).

use std::collections::BTreeSet;
use std::sync::Arc;

use retroloc_proto::wire::Role;
use retroloc_server::store::{
    EventKind, MapStore, PlanInfo, PlanMediaType, PostgresStore, RecordingAppend, RecordingInfo,
    SqliteStore, StoreError, StoredPlan, TokenRecord, WebhookRecord, now_ms,
};

use crate::services::Postgres;

/// What keeps a backend alive while a test uses it.
pub enum Guard {
    /// The SQLite file's directory.
    Sqlite(#[allow(dead_code)] tempfile::TempDir),
    /// The PostgreSQL server.
    Postgres(#[allow(dead_code)] Postgres),
}

pub async fn sqlite(_test: &str) -> Option<(Arc<dyn MapStore>, Guard)> {
    let dir = tempfile::tempdir().unwrap();
    let store = SqliteStore::open(dir.path()).unwrap();
    Some((Arc::new(store), Guard::Sqlite(dir)))
}

pub async fn postgres(test: &str) -> Option<(Arc<dyn MapStore>, Guard)> {
    let pg = Postgres::start(test)?;
    let store = PostgresStore::connect(&pg.url()).await.unwrap();
    Some((Arc::new(store), Guard::Postgres(pg)))
}

fn token(id: &str, building: &str, role: Role) -> TokenRecord {
    TokenRecord {
        id: id.into(),
        hash: format!("hash-of-{id}"),
        building: building.into(),
        role,
        label: format!("label {id}"),
        created_ms: now_ms(),
    }
}

pub async fn versions_are_numbered_and_kept(s: Arc<dyn MapStore>) {
    s.create_building("b1".into(), "B one".into())
        .await
        .unwrap();
    assert!(matches!(
        s.create_building("b1".into(), "again".into()).await,
        Err(StoreError::Conflict(_))
    ));
    assert_eq!(s.building("b1".into()).await.unwrap().map_version, None);
    assert!(s.latest_map("b1".into()).await.unwrap().is_none());
    let v1 = s.push_map("b1".into(), "{\"a\":1}".into()).await.unwrap();
    let v2 = s.push_map("b1".into(), "{\"a\":2}".into()).await.unwrap();
    assert_eq!((v1.version, v2.version), (1, 2));
    assert_eq!(v2.size_bytes, 7);
    assert_eq!(
        s.map_version("b1".into(), 1).await.unwrap().body,
        "{\"a\":1}"
    );
    let latest = s.latest_map("b1".into()).await.unwrap().unwrap();
    assert_eq!(
        (latest.info.version, latest.body.as_str()),
        (2, "{\"a\":2}")
    );
    let listed = s.map_versions("b1".into()).await.unwrap();
    assert_eq!(listed.iter().map(|v| v.version).collect::<Vec<_>>(), [1, 2]);
    assert_eq!(listed[1].size_bytes, 7);
    assert_eq!(s.building("b1".into()).await.unwrap().map_version, Some(2));
    assert!(matches!(
        s.map_version("b1".into(), 3).await,
        Err(StoreError::NotFound(_))
    ));
    assert!(matches!(
        s.push_map("nope".into(), "{}".into()).await,
        Err(StoreError::NotFound(_))
    ));
    assert!(matches!(
        s.latest_map("nope".into()).await,
        Err(StoreError::NotFound(_))
    ));
}

/// Eight writers push ten versions each to one building at once: the
/// versions are 1..=80, each given once, each holding what its push sent.
pub async fn concurrent_pushes_are_numbered_once(s: Arc<dyn MapStore>) {
    s.create_building("b".into(), "B".into()).await.unwrap();
    let mut tasks = Vec::new();
    for writer in 0..8 {
        let s = Arc::clone(&s);
        tasks.push(tokio::spawn(async move {
            let mut got = Vec::new();
            for i in 0..10 {
                let body = format!("{{\"writer\":{writer},\"push\":{i}}}");
                let v = s.push_map("b".into(), body.clone()).await.unwrap();
                got.push((v.version, body));
            }
            got
        }));
    }
    let mut acknowledged = Vec::new();
    for t in tasks {
        acknowledged.extend(t.await.unwrap());
    }
    let versions: BTreeSet<u64> = acknowledged.iter().map(|(v, _)| *v).collect();
    assert_eq!(versions.len(), 80, "a version was given twice");
    assert_eq!(versions, (1..=80).collect::<BTreeSet<u64>>());
    for (v, body) in &acknowledged {
        assert_eq!(&s.map_version("b".into(), *v).await.unwrap().body, body);
    }
    let listed = s.map_versions("b".into()).await.unwrap();
    assert_eq!(
        listed.iter().map(|m| m.version).collect::<Vec<_>>(),
        (1..=80).collect::<Vec<u64>>()
    );
}

pub async fn tokens_are_kept_listed_and_revoked(s: Arc<dyn MapStore>) {
    s.create_building("b".into(), "B".into()).await.unwrap();
    assert!(matches!(
        s.create_token(token("t0", "nope", Role::Read)).await,
        Err(StoreError::NotFound(_))
    ));
    s.create_token(token("t1", "b", Role::Submit))
        .await
        .unwrap();
    s.create_token(token("t2", "b", Role::Read)).await.unwrap();
    assert!(matches!(
        s.create_token(token("t1", "b", Role::Read)).await,
        Err(StoreError::Conflict(_))
    ));
    let t1 = s.token_by_hash("hash-of-t1".into()).await.unwrap().unwrap();
    assert_eq!(
        (t1.id.as_str(), t1.role, t1.building.as_str()),
        ("t1", Role::Submit, "b")
    );
    assert_eq!(t1.label, "label t1");
    assert!(s.token_by_hash("unknown".into()).await.unwrap().is_none());
    let mut ids: Vec<String> = s
        .tokens("b".into())
        .await
        .unwrap()
        .into_iter()
        .map(|t| t.id)
        .collect();
    ids.sort();
    assert_eq!(ids, ["t1", "t2"]);
    s.delete_token("b".into(), "t1".into()).await.unwrap();
    assert!(matches!(
        s.delete_token("b".into(), "t1".into()).await,
        Err(StoreError::NotFound(_))
    ));
    assert!(
        s.token_by_hash("hash-of-t1".into())
            .await
            .unwrap()
            .is_none()
    );
    let existing = s
        .existing_tokens(vec!["t1".into(), "t2".into(), "t9".into()])
        .await
        .unwrap();
    assert_eq!(existing, ["t2"]);
}

pub async fn deleting_a_building_deletes_its_maps_and_tokens(s: Arc<dyn MapStore>) {
    s.create_building("a".into(), "A".into()).await.unwrap();
    s.create_building("b".into(), "B".into()).await.unwrap();
    s.push_map("a".into(), "{}".into()).await.unwrap();
    s.create_token(token("ta", "a", Role::Read)).await.unwrap();
    s.delete_building("a".into()).await.unwrap();
    assert!(matches!(
        s.delete_building("a".into()).await,
        Err(StoreError::NotFound(_))
    ));
    assert!(
        s.token_by_hash("hash-of-ta".into())
            .await
            .unwrap()
            .is_none()
    );
    let ids: Vec<String> = s
        .list_buildings()
        .await
        .unwrap()
        .into_iter()
        .map(|b| b.id)
        .collect();
    assert_eq!(ids, ["b"]);
    // A building made again with the same ID starts from version 1.
    s.create_building("a".into(), "A again".into())
        .await
        .unwrap();
    assert_eq!(
        s.push_map("a".into(), "{}".into()).await.unwrap().version,
        1
    );
}

pub async fn camera_is_set_and_cleared(s: Arc<dyn MapStore>) {
    s.create_building("b".into(), "B".into()).await.unwrap();
    assert_eq!(s.building("b".into()).await.unwrap().camera_json, None);
    s.set_camera("b".into(), Some("{\"cam\":1}".into()))
        .await
        .unwrap();
    assert_eq!(
        s.building("b".into()).await.unwrap().camera_json.as_deref(),
        Some("{\"cam\":1}")
    );
    s.set_camera("b".into(), None).await.unwrap();
    assert_eq!(s.building("b".into()).await.unwrap().camera_json, None);
    assert!(matches!(
        s.set_camera("nope".into(), None).await,
        Err(StoreError::NotFound(_))
    ));
    s.ping().await.unwrap();
}

fn plan(building: &str, floor: &str, body: &[u8], m_per_px: f64) -> StoredPlan {
    StoredPlan {
        info: PlanInfo {
            building: building.into(),
            floor: floor.into(),
            media_type: PlanMediaType::Png,
            width_px: 640.0,
            height_px: 480.5,
            m_per_px,
            x_m: -1.25,
            y_m: 30.0,
            rotation_deg: 12.5,
            size_bytes: body.len() as u64,
            sha256: format!("sha-of-{floor}"),
            created_ms: 1_765_630_000_000,
        },
        body: body.to_vec(),
    }
}

pub async fn plans_are_put_replaced_listed_read_and_deleted(s: Arc<dyn MapStore>) {
    s.create_building("b".into(), "B".into()).await.unwrap();
    assert!(s.plans("b".into()).await.unwrap().is_empty());
    // Every byte value survives, and a large image too.
    let image: Vec<u8> = (0..=255u8).cycle().take(3 << 20).collect();
    let first = plan("b", "1F", &image, 0.01);
    assert!(!s.put_plan(first.clone()).await.unwrap(), "a new plan");
    assert_eq!(s.plan("b".into(), "1F".into()).await.unwrap(), first);
    let mut svg = plan("b", "2F", b"<svg/>", 0.02);
    svg.info.media_type = PlanMediaType::Svg;
    assert!(!s.put_plan(svg.clone()).await.unwrap());
    // Replacing keeps one plan per floor, the newer.
    let second = plan("b", "1F", b"newer", 0.05);
    assert!(s.put_plan(second.clone()).await.unwrap(), "a replacement");
    assert_eq!(s.plan("b".into(), "1F".into()).await.unwrap(), second);
    let listed = s.plans("b".into()).await.unwrap();
    assert_eq!(listed, [second.info.clone(), svg.info.clone()]);
    assert_eq!(listed[0].size_bytes, 5);
    let missing = s.plan("b".into(), "3F".into()).await.unwrap_err();
    assert!(
        matches!(&missing, StoreError::NotFound(m) if m.contains("no plan for floor \"3F\"")),
        "{missing}"
    );
    s.delete_plan("b".into(), "1F".into()).await.unwrap();
    assert!(matches!(
        s.delete_plan("b".into(), "1F".into()).await,
        Err(StoreError::NotFound(_))
    ));
    assert_eq!(s.plans("b".into()).await.unwrap(), [svg.info]);
    for err in [
        s.put_plan(plan("nope", "1F", b"x", 0.01))
            .await
            .unwrap_err(),
        s.plans("nope".into()).await.unwrap_err(),
        s.plan("nope".into(), "1F".into()).await.unwrap_err(),
        s.delete_plan("nope".into(), "1F".into()).await.unwrap_err(),
    ] {
        assert!(
            matches!(&err, StoreError::NotFound(m) if m.contains("no building \"nope\"")),
            "{err}"
        );
    }
}

pub async fn plans_are_deleted_with_their_building(s: Arc<dyn MapStore>) {
    s.create_building("a".into(), "A".into()).await.unwrap();
    s.create_building("b".into(), "B".into()).await.unwrap();
    s.put_plan(plan("a", "1F", b"a's", 0.01)).await.unwrap();
    s.put_plan(plan("b", "1F", b"b's", 0.01)).await.unwrap();
    s.delete_building("a".into()).await.unwrap();
    s.create_building("a".into(), "A again".into())
        .await
        .unwrap();
    assert!(s.plans("a".into()).await.unwrap().is_empty());
    assert!(matches!(
        s.plan("a".into(), "1F".into()).await,
        Err(StoreError::NotFound(_))
    ));
    assert_eq!(s.plan("b".into(), "1F".into()).await.unwrap().body, b"b's");
}

fn hook(id: &str, building: &str, created_ms: u64, events: &[EventKind]) -> WebhookRecord {
    WebhookRecord {
        id: id.into(),
        building: building.into(),
        url: format!("https://hooks.example.com/{id}"),
        events: events.to_vec(),
        secret: format!("whs_secret_of_{id}"),
        created_ms,
    }
}

pub async fn webhooks_are_kept_listed_and_deleted(s: Arc<dyn MapStore>) {
    s.create_building("a".into(), "A".into()).await.unwrap();
    s.create_building("b".into(), "B".into()).await.unwrap();
    assert!(s.webhooks("a".into()).await.unwrap().is_empty());
    let h1 = hook(
        "whk_1",
        "a",
        10,
        &[EventKind::ZoneEnter, EventKind::FloorChange],
    );
    let h2 = hook("whk_2", "a", 20, &[EventKind::ZoneExit]);
    let h3 = hook("whk_3", "b", 5, &EventKind::ALL);
    for h in [&h2, &h1, &h3] {
        s.create_webhook(h.clone()).await.unwrap();
    }
    assert!(matches!(
        s.create_webhook(h1.clone()).await,
        Err(StoreError::Conflict(_))
    ));
    assert!(matches!(
        s.create_webhook(hook("whk_9", "nowhere", 1, &EventKind::ALL))
            .await,
        Err(StoreError::NotFound(_))
    ));
    // Oldest first, with secrets and event kinds as stored.
    assert_eq!(
        s.webhooks("a".into()).await.unwrap(),
        vec![h1.clone(), h2.clone()]
    );
    assert_eq!(s.webhooks("b".into()).await.unwrap(), vec![h3.clone()]);
    assert!(matches!(
        s.webhooks("nowhere".into()).await,
        Err(StoreError::NotFound(_))
    ));
    // Another building's hook is not this one's.
    let err = s
        .delete_webhook("a".into(), "whk_3".into())
        .await
        .unwrap_err();
    assert!(err.to_string().contains("whk_3"), "{err}");
    s.delete_webhook("a".into(), "whk_1".into()).await.unwrap();
    assert_eq!(s.webhooks("a".into()).await.unwrap(), vec![h2]);
    assert!(matches!(
        s.delete_webhook("a".into(), "whk_1".into()).await,
        Err(StoreError::NotFound(_))
    ));
}

pub async fn webhooks_are_deleted_with_their_building(s: Arc<dyn MapStore>) {
    s.create_building("a".into(), "A".into()).await.unwrap();
    s.create_building("b".into(), "B".into()).await.unwrap();
    s.create_webhook(hook("whk_a", "a", 1, &EventKind::ALL))
        .await
        .unwrap();
    s.create_webhook(hook("whk_b", "b", 1, &EventKind::ALL))
        .await
        .unwrap();
    s.delete_building("a".into()).await.unwrap();
    s.create_building("a".into(), "A again".into())
        .await
        .unwrap();
    assert!(s.webhooks("a".into()).await.unwrap().is_empty());
    // The ID is free again.
    s.create_webhook(hook("whk_a", "a", 2, &EventKind::ALL))
        .await
        .unwrap();
    assert_eq!(s.webhooks("b".into()).await.unwrap().len(), 1);
}

fn recording(id: &str, building: &str, started_ms: u64) -> RecordingInfo {
    RecordingInfo {
        id: id.into(),
        building: building.into(),
        user: "surveyor".into(),
        session: format!("s_{id}"),
        started_ms,
        updated_ms: started_ms,
        ended: false,
        truncated: false,
        observations: 0,
        bytes: 0,
    }
}

fn lines(from: u64, n: u64) -> RecordingAppend {
    RecordingAppend {
        lines: (from..from + n)
            .map(|i| format!("{{\"frame\": \"{i:06}\", \"detections\": []}}\n"))
            .collect(),
        observations: n,
        updated_ms: 1000 + from,
        ended: false,
        truncated: false,
    }
}

pub async fn recordings_keep_their_lines_in_order(s: Arc<dyn MapStore>) {
    s.create_building("a".into(), "A".into()).await.unwrap();
    s.create_building("b".into(), "B".into()).await.unwrap();
    s.create_recording(recording("rec_2", "a", 20))
        .await
        .unwrap();
    s.create_recording(recording("rec_1", "a", 10))
        .await
        .unwrap();
    s.create_recording(recording("rec_3", "b", 5))
        .await
        .unwrap();
    assert!(matches!(
        s.create_recording(recording("rec_1", "a", 10)).await,
        Err(StoreError::Conflict(_))
    ));
    assert!(matches!(
        s.create_recording(recording("rec_9", "nowhere", 1)).await,
        Err(StoreError::NotFound(_))
    ));
    // Chunks go in in order; the counters add up; the flags stay set.
    let mut want = String::new();
    for (from, n) in [(1, 3), (4, 1), (5, 40)] {
        let add = lines(from, n);
        want.push_str(&add.lines);
        s.append_recording("a".into(), "rec_1".into(), add)
            .await
            .unwrap();
    }
    let flags = RecordingAppend {
        truncated: true,
        updated_ms: 2000,
        ..RecordingAppend::default()
    };
    s.append_recording("a".into(), "rec_1".into(), flags)
        .await
        .unwrap();
    let last = RecordingAppend {
        ended: true,
        ..lines(45, 2)
    };
    want.push_str(&last.lines);
    s.append_recording("a".into(), "rec_1".into(), last)
        .await
        .unwrap();
    let (info, text) = s.recording("a".into(), "rec_1".into()).await.unwrap();
    assert_eq!(text, want);
    assert_eq!(
        (info.observations, info.bytes, info.ended, info.truncated),
        (46, want.len() as u64, true, true)
    );
    assert_eq!(info.updated_ms, 1045);
    // Another building's recording is not this one's.
    assert!(matches!(
        s.recording("a".into(), "rec_3".into()).await,
        Err(StoreError::NotFound(_))
    ));
    assert!(matches!(
        s.append_recording("a".into(), "rec_3".into(), lines(1, 1))
            .await,
        Err(StoreError::NotFound(_))
    ));
    // Oldest first.
    let listed: Vec<String> = s
        .recordings("a".into())
        .await
        .unwrap()
        .into_iter()
        .map(|r| r.id)
        .collect();
    assert_eq!(listed, ["rec_1", "rec_2"]);
    s.delete_recording("a".into(), "rec_1".into())
        .await
        .unwrap();
    assert!(matches!(
        s.recording("a".into(), "rec_1".into()).await,
        Err(StoreError::NotFound(_))
    ));
    assert!(matches!(
        s.delete_recording("a".into(), "rec_1".into()).await,
        Err(StoreError::NotFound(_))
    ));
    // Deleted with its building, lines and all.
    s.append_recording("b".into(), "rec_3".into(), lines(1, 5))
        .await
        .unwrap();
    s.delete_building("b".into()).await.unwrap();
    s.create_building("b".into(), "B again".into())
        .await
        .unwrap();
    assert!(s.recordings("b".into()).await.unwrap().is_empty());
    s.create_recording(recording("rec_3", "b", 6))
        .await
        .unwrap();
    let (info, text) = s.recording("b".into(), "rec_3".into()).await.unwrap();
    assert_eq!((info.observations, text.as_str()), (0, ""));
}

/// The suite's tests for one backend.
macro_rules! store_suite {
    ($backend:ident: $($test:ident),* $(,)?) => {
        mod $backend {
            $(
                #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
                async fn $test() {
                    let name = concat!(stringify!($backend), "::", stringify!($test));
                    let Some((store, _guard)) = super::$backend(name).await else {
                        return;
                    };
                    super::$test(store).await;
                }
            )*
        }
    };
}

macro_rules! both_backends {
    ($($test:ident),* $(,)?) => {
        store_suite!(sqlite: $($test),*);
        store_suite!(postgres: $($test),*);
    };
}

both_backends!(
    versions_are_numbered_and_kept,
    concurrent_pushes_are_numbered_once,
    tokens_are_kept_listed_and_revoked,
    deleting_a_building_deletes_its_maps_and_tokens,
    camera_is_set_and_cleared,
    plans_are_put_replaced_listed_read_and_deleted,
    plans_are_deleted_with_their_building,
    webhooks_are_kept_listed_and_deleted,
    webhooks_are_deleted_with_their_building,
    recordings_keep_their_lines_in_order,
);

#[tokio::test]
async fn a_bad_database_url_is_refused_with_its_fault() {
    for (url, fault) in [
        ("postgres://u@h:notaport/db", "not a PostgreSQL URL"),
        (
            "postgres://u@127.0.0.1:1/db?sslmode=require",
            "sslmode=require",
        ),
    ] {
        let err = PostgresStore::connect(url).await.unwrap_err();
        assert!(err.to_string().contains(fault), "{url}: {err}");
    }
    // Nothing listens on port 1: unavailable (retried at start), not a
    // configuration fault.
    let err = PostgresStore::connect("postgres://u@127.0.0.1:1/db")
        .await
        .unwrap_err();
    assert!(matches!(err, StoreError::Unavailable(_)), "{err}");
}
