//! The web map in a real browser: three servers (the demo's building with
//! three walking wearers behind a proxy that can drop connections, the
//! two-floor building with wearers on both floors, and the demo's building
//! with 1,000 wearers), and `tests/browser/map.test.mjs` driving Debian's
//! Chromium against them with playwright-core.
//!
//! Skipped with a visible line where node, Chromium or
//! `tests/browser/node_modules` are absent; a failure instead with
//! `RETROLOC_REQUIRE_BROWSER=1` (set by `.ci/run` once it installed them).
//! The screenshots and figures land in `target/web-map/`.

// Test helpers outside #[test] functions unwrap too.
#![allow(clippy::unwrap_used)]

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use retroloc_sim::Scene;
use retroloc_sim::trajectory::Trajectory;
use retroloc_tools::demo::LocalServer;
use retroloc_tools::loadgen::walk_detections;
use serde_json::Value;
use serde_json::value::RawValue;
use tokio::io::{AsyncBufReadExt, AsyncWriteExt, BufReader};
use tokio::net::{TcpListener, TcpStream};
use tokio::task::JoinHandle;

/// Wearers of the load building.
const LOAD_USERS: usize = 1000;
/// Fixes a second of each of them.
const LOAD_RATE_HZ: f64 = 4.0;

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// What the browser test needs, or why it cannot run.
fn browser() -> Result<(PathBuf, PathBuf), String> {
    let chromium = std::env::var_os("RETROLOC_CHROMIUM")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("/usr/bin/chromium"));
    if !chromium.is_file() {
        return Err(format!(
            "{} not found (apt-get install chromium)",
            chromium.display()
        ));
    }
    let ok = std::process::Command::new("node")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    if !ok {
        return Err("node not found".into());
    }
    let dir = workspace().join("tests/browser");
    if !dir.join("node_modules/playwright-core").is_dir() {
        return Err("tests/browser/node_modules missing (cd tests/browser && npm ci)".into());
    }
    Ok((chromium, dir))
}

fn now_ms() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}

/// Wearers posting their walks' detections as their fixes, until dropped.
struct Walkers {
    frozen: Arc<AtomicBool>,
    /// Fixes made so far.
    fixes: Arc<AtomicU64>,
    tasks: Vec<JoinHandle<()>>,
}

impl Drop for Walkers {
    fn drop(&mut self) {
        for t in &self.tasks {
            t.abort();
        }
    }
}

/// `users` wearers of `server`, each on its own phase of `frames` (a walk
/// ping-ponged), `rate_hz` fixes a second each.
fn walk(
    server: &Arc<LocalServer>,
    users: Vec<(String, Arc<Vec<Box<RawValue>>>)>,
    rate_hz: f64,
) -> Walkers {
    let frozen = Arc::new(AtomicBool::new(false));
    let fixes = Arc::new(AtomicU64::new(0));
    let n = users.len();
    let tasks = users
        .into_iter()
        .enumerate()
        .map(|(i, (user, frames))| {
            let server = Arc::clone(server);
            let frozen = Arc::clone(&frozen);
            let fixes = Arc::clone(&fixes);
            tokio::spawn(async move {
                let period = Duration::from_secs_f64(1.0 / rate_hz);
                tokio::time::sleep(period.mul_f64(i as f64 / n as f64)).await;
                let mut tick = tokio::time::interval(period);
                let len = frames.len();
                let mut step = i * len / n.max(1);
                loop {
                    tick.tick().await;
                    if frozen.load(Ordering::Relaxed) {
                        continue;
                    }
                    let k = step % (2 * len - 1).max(1);
                    let index = if k < len { k } else { 2 * len - 2 - k };
                    step += 1;
                    match server.locate_as(&user, &frames[index], now_ms()).await {
                        Ok(()) => {
                            fixes.fetch_add(1, Ordering::Relaxed);
                        }
                        Err(e) => eprintln!("{user}: {e}"),
                    }
                }
            })
        })
        .collect();
    Walkers {
        frozen,
        fixes,
        tasks,
    }
}

/// A TCP proxy to `upstream` that can drop every connection it carries.
struct Proxy {
    addr: SocketAddr,
    open: Arc<std::sync::Mutex<Vec<JoinHandle<()>>>>,
    task: JoinHandle<()>,
}

impl Proxy {
    async fn start(upstream: SocketAddr) -> Proxy {
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let open: Arc<std::sync::Mutex<Vec<JoinHandle<()>>>> = Arc::default();
        let conns = Arc::clone(&open);
        let task = tokio::spawn(async move {
            while let Ok((mut inbound, _)) = listener.accept().await {
                let conn = tokio::spawn(async move {
                    if let Ok(mut outbound) = TcpStream::connect(upstream).await {
                        let _ = tokio::io::copy_bidirectional(&mut inbound, &mut outbound).await;
                    }
                });
                conns.lock().unwrap().push(conn);
            }
        });
        Proxy { addr, open, task }
    }

    /// Drops every connection (as a lost Wi-Fi link would).
    fn drop_all(&self) {
        for c in self.open.lock().unwrap().drain(..) {
            c.abort();
        }
    }
}

impl Drop for Proxy {
    fn drop(&mut self) {
        self.drop_all();
        self.task.abort();
    }
}

/// The scene with its poses on `floor` only.
fn on_floor(scene: &Scene, floor: &str) -> Scene {
    let mut s = scene.clone();
    match &mut s.trajectory {
        Trajectory::Walk(w) => w.floor = floor.to_string(),
        Trajectory::Random(r) => r.areas.retain(|a| a.floor == floor),
        _ => {}
    }
    s
}

fn frames_of(scene: &Scene) -> Arc<Vec<Box<RawValue>>> {
    Arc::new(walk_detections(scene).expect("the walk sees markers"))
}

/// Pixels of `a` and `b` differ within `r` of `(x, y)`.
fn differs_near(a: &image::RgbaImage, b: &image::RgbaImage, x: f64, y: f64, r: i64) -> bool {
    let (cx, cy) = (x.round() as i64, y.round() as i64);
    (cy - r..=cy + r).any(|py| {
        (cx - r..=cx + r).any(|px| {
            if px < 0 || py < 0 || px >= a.width() as i64 || py >= a.height() as i64 {
                return false;
            }
            let (p, q) = (
                a.get_pixel(px as u32, py as u32),
                b.get_pixel(px as u32, py as u32),
            );
            (0..3).any(|c| p[c].abs_diff(q[c]) > 40)
        })
    })
}

/// The dot's blue (`#1565c0`) is at `(x, y)` in `img`.
fn dot_at(img: &image::RgbaImage, x: f64, y: f64) -> bool {
    let p = img.get_pixel(x.round() as u32, y.round() as u32);
    let want = [21u8, 101, 192];
    (0..3).all(|c| p[c].abs_diff(want[c]) <= 40)
}

#[test]
fn web_map_in_chromium() {
    let required = std::env::var("RETROLOC_REQUIRE_BROWSER").is_ok_and(|v| v == "1");
    let (chromium, dir) = match browser() {
        Ok(found) => found,
        Err(why) if required => {
            panic!("web map browser test: {why}, and RETROLOC_REQUIRE_BROWSER=1")
        }
        Err(why) => {
            eprintln!(
                "SKIPPED web_map_in_chromium: {why} (RETROLOC_REQUIRE_BROWSER=1 makes this a failure)"
            );
            return;
        }
    };
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    runtime.block_on(run(chromium, dir));
}

async fn run(chromium: PathBuf, dir: PathBuf) {
    let any: SocketAddr = "127.0.0.1:0".parse().unwrap();
    let paper = Scene::builtin("paper").unwrap();
    let two_floor = Scene::builtin("two-floor").unwrap();

    let demo = Arc::new(LocalServer::start(any, &paper).await.unwrap());
    let proxy = Proxy::start(demo.addr).await;
    let paper_frames = frames_of(&paper);
    let demo_users: Vec<_> = ["alice", "bob", "carol"]
        .iter()
        .map(|u| (u.to_string(), Arc::clone(&paper_frames)))
        .collect();
    let demo_walkers = walk(&demo, demo_users, 8.0);

    let floors = Arc::new(LocalServer::start(any, &two_floor).await.unwrap());
    let floor_ids: Vec<String> = two_floor.map.floors.iter().map(|f| f.id.clone()).collect();
    let mut floor_users = Vec::new();
    for (fi, floor) in floor_ids.iter().enumerate() {
        let frames = frames_of(&on_floor(&two_floor, floor));
        for k in 0..(2 + fi) {
            floor_users.push((format!("{}-{k}", floor.to_lowercase()), Arc::clone(&frames)));
        }
    }
    let floor_names: Vec<String> = floor_users.iter().map(|(u, _)| u.clone()).collect();
    let _floor_walkers = walk(&floors, floor_users, 4.0);

    // A thousand wearers post through one token here (each has its own
    // session in the field): lift the per-token request limit.
    let load = Arc::new(
        LocalServer::start_with(any, &paper, |c| c.max_requests_per_s = 0.0)
            .await
            .unwrap(),
    );
    let load_users: Vec<_> = (0..LOAD_USERS)
        .map(|i| (format!("w{i:04}"), Arc::clone(&paper_frames)))
        .collect();
    let load_walkers = walk(&load, load_users, LOAD_RATE_HZ);
    let load_started = std::time::Instant::now();

    let out_dir = workspace().join("target/web-map");
    let cfg = serde_json::json!({
        "chromium": chromium,
        "out_dir": out_dir,
        "demo": {"url": format!("http://{}", proxy.addr), "building": demo.building,
                 "read": demo.read_token, "admin": demo.admin_token(), "users": 3},
        "floors": {"url": floors.http_url(), "building": floors.building, "read": floors.read_token,
                   "users": floor_names, "floor_ids": floor_ids},
        "load": {"url": load.http_url(), "building": load.building, "read": load.read_token,
                 "users": LOAD_USERS},
    });
    let mut child = tokio::process::Command::new("node")
        .arg("map.test.mjs")
        .current_dir(&dir)
        .env("RETROLOC_WEB", cfg.to_string())
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .kill_on_drop(true)
        .spawn()
        .expect("node starts");
    let mut stdin = child.stdin.take().unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let mut result: Option<Value> = None;
    let deadline = Duration::from_secs(300);
    let talk = async {
        while let Some(line) = lines.next_line().await.unwrap() {
            let Ok(msg) = serde_json::from_str::<Value>(&line) else {
                eprintln!("browser: {line}");
                continue;
            };
            if let Some(ask) = msg["ask"].as_str() {
                match ask {
                    "freeze" => demo_walkers.frozen.store(true, Ordering::Relaxed),
                    "thaw" => demo_walkers.frozen.store(false, Ordering::Relaxed),
                    "drop" => proxy.drop_all(),
                    "revoke" => demo.revoke_token(&demo.read_token).await.unwrap(),
                    other => panic!("the browser test asked for {other:?}"),
                }
                stdin.write_all(b"ok\n").await.unwrap();
                stdin.flush().await.unwrap();
            } else if msg.get("failed").is_some() {
                panic!("browser test failed: {}\n{msg:#}", msg["failed"]);
            } else if let Some(r) = msg.get("result") {
                result = Some(r.clone());
            }
        }
    };
    tokio::time::timeout(deadline, talk)
        .await
        .expect("the browser test ends within 300 s");
    let load_rate =
        load_walkers.fixes.load(Ordering::Relaxed) as f64 / load_started.elapsed().as_secs_f64();
    let status = child.wait().await.unwrap();
    let result = result.expect("the browser test reports its figures");
    assert!(status.success(), "node exited with {status}");

    // The dots moved, and the screenshots differ where they were.
    let shot = |name: &str| image::open(out_dir.join(name)).unwrap().to_rgba8();
    let (a, b) = (shot("move-1.png"), shot("move-2.png"));
    for before in result["move"]["before"].as_array().unwrap() {
        let user = before["user"].as_str().unwrap();
        let after = result["move"]["after"]
            .as_array()
            .unwrap()
            .iter()
            .find(|d| d["user"] == user)
            .unwrap_or_else(|| panic!("{user} drawn a second later"));
        let (x0, y0) = (before["x"].as_f64().unwrap(), before["y"].as_f64().unwrap());
        let (x1, y1) = (after["x"].as_f64().unwrap(), after["y"].as_f64().unwrap());
        assert!((x1 - x0).hypot(y1 - y0) > 1.0, "{user} moved on the page");
        assert!(
            differs_near(&a, &b, x0, y0, 6),
            "the screenshots differ where {user} was"
        );
        assert!(
            differs_near(&a, &b, x1, y1, 6),
            "the screenshots differ where {user} went"
        );
    }
    // Each dot is drawn where the map puts its user's last fix.
    let error = result["position_error_px"].as_f64().unwrap();
    assert!(
        error <= 2.0,
        "dots within 2 px of their fixes (worst {error:.3} px)"
    );
    let frozen = shot("frozen.png");
    for p in result["frozen"].as_array().unwrap() {
        let (x, y) = (p["x"].as_f64().unwrap(), p["y"].as_f64().unwrap());
        assert!(
            dot_at(&frozen, x, y),
            "a dot is painted at {}'s fix ({x:.1}, {y:.1})",
            p["user"]
        );
    }
    let fps = result["load"]["fps"].as_f64().unwrap();
    let drawn = result["load"]["drawn"].as_u64().unwrap();
    assert!(
        drawn >= LOAD_USERS as u64,
        "{drawn} of {LOAD_USERS} users drawn"
    );
    assert!(
        result["load"]["moved"].as_bool().unwrap(),
        "the 1,000 users' fixes streamed in"
    );
    assert!(fps > 30.0, "{LOAD_USERS} users at {fps:.1} frames/s");
    std::fs::write(out_dir.join("figures.json"), format!("{result:#}")).unwrap();
    eprintln!(
        "web map: dots within {error:.3} px of their fixes; {LOAD_USERS} users posting {load_rate:.0} fixes/s \
         (asked {:.0}): {fps:.1} frames/s (p95 frame {:.1} ms, {} fixes skipped by the feed); feed back {} ms after a drop; \
         plan corner {:.2} px off; floors {}; screenshots in {}",
        LOAD_USERS as f64 * LOAD_RATE_HZ,
        result["load"]["p95_frame_ms"].as_f64().unwrap_or(f64::NAN),
        result["load"]["skipped"],
        result["reconnect_ms"],
        result["plan_corner_error_px"].as_f64().unwrap_or(f64::NAN),
        result["floors"],
        out_dir.display()
    );
}
