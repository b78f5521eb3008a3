//! The whole loop: simulated camera → LED sync (calibrated) → pairing →
//! a real server on a loopback port → fixes, checked against the
//! simulator's ground truth, in both modes (detections sent by the
//! wearable, frame pairs detected by the server).

use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use retroloc_client::capture::LedTiming;
use retroloc_client::stream::{SendMode, SessionConfig};
use retroloc_proto::CameraFile;
use retroloc_sim::Scene;
use retroloc_tools::demo::LocalServer;
use retroloc_tools::sim_rig::{Pacing, RigTiming, render_walk};
use retroloc_tools::sim_wearable::{Accuracy, SimRunResult, SimWearable};

async fn stream(mode: SendMode) -> (SimRunResult, Accuracy) {
    let scene = Arc::new(Scene::builtin("paper").expect("paper"));
    let server = LocalServer::start("127.0.0.1:0".parse().expect("addr"), &scene)
        .await
        .expect("server");
    let render_scene = Arc::clone(&scene);
    let poses = tokio::task::spawn_blocking(move || render_walk(&render_scene, 12, 3, |_| {}))
        .await
        .expect("render task")
        .expect("render");
    let wearable = SimWearable {
        scene: Arc::clone(&scene),
        poses: Arc::new(poses),
        timing: RigTiming::default(),
        // As fast as the host goes, deterministic timing.
        pacing: Pacing::Virtual,
        seed: 11,
        mode,
    };
    let session = SessionConfig {
        servers: vec![server.http_url()],
        token: server.submit_token.clone(),
        building: server.building.clone(),
        user: "e2e".into(),
        camera: Some(CameraFile::from_model(&scene.camera)),
        record: false,
    };
    let result = wearable
        .run(
            &session,
            Arc::new(AtomicBool::new(false)),
            Some(Duration::from_secs(3)),
            |_| {},
            |_| {},
        )
        .await
        .expect("run");
    server.stop().await.expect("stop");
    let acc = Accuracy::of(&result.fixes);
    (result, acc)
}

fn check(result: &SimRunResult, acc: &Accuracy) {
    // The default rig's LED switches between exposures: every frame usable.
    assert_eq!(result.calibration.timing, LedTiming::FAST, "{result:?}");
    let s = &result.capture.stats;
    assert_eq!(s.mislabeled, 0, "{s:?}");
    assert!(s.pairs >= 10, "{s:?}");
    // Every frame after the first two completes a pair.
    assert!(s.pairs + 2 >= s.frames, "{s:?}");
    assert!(acc.fixes >= 10, "{acc:?}");
    assert_eq!(
        acc.located, acc.fixes,
        "every pair of the paper walk shows markers: {acc:?}"
    );
    assert_eq!(acc.right_floor, 1.0);
    assert!(acc.position_mean_m < 0.001, "{acc:?}");
    assert!(acc.position_max_m < 0.005, "{acc:?}");
    assert!(acc.rotation_max_deg < 0.1, "{acc:?}");
    // Every fix answers an observation of this session.
    assert!(result.session.fixes <= result.session.sent);
    assert_eq!(result.session.connections, 1);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn wearable_sending_detections_is_located() {
    let (result, acc) = stream(SendMode::Detections).await;
    check(&result, &acc);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn wearable_sending_png_frame_pairs_is_located() {
    let (result, acc) = stream(SendMode::PngPairs).await;
    check(&result, &acc);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn wearable_sending_thin_frame_pairs_is_located() {
    let (result, acc) = stream(SendMode::Pairs).await;
    check(&result, &acc);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn wearable_sending_compact_frame_pairs_is_located() {
    let (result, acc) = stream(SendMode::CompactPairs).await;
    check(&result, &acc);
}
