//! What `retroloc demo` and the end-to-end tests share: a localization
//! server in-process on a loopback port with its store in a temporary
//! directory, set up through its own HTTP API with a sim scene's building.

use std::net::SocketAddr;
use std::sync::Arc;

use anyhow::{Context, Result, bail};
use axum::body::Body;
use axum::http::{Request, StatusCode, header};
use retroloc_proto::wire::{CreateBuilding, CreateToken, Role, TokenCreated};
use retroloc_proto::{CameraFile, MapFile};
use retroloc_server::store::SqliteStore;
use retroloc_server::{AppState, Config};
use retroloc_sim::Scene;
use tower::ServiceExt;

/// A running in-process server with one building set up.
pub struct LocalServer {
    /// Where it listens.
    pub addr: SocketAddr,
    /// The building's ID.
    pub building: String,
    /// A `submit` token (wearables).
    pub submit_token: String,
    /// A `read` token (services, the browser).
    pub read_token: String,
    state: AppState,
    admin: String,
    router: axum::Router,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    task: Option<tokio::task::JoinHandle<std::io::Result<()>>>,
    _data: tempfile::TempDir,
}

impl LocalServer {
    /// Starts a server on `listen` (port 0: any free one) with an SQLite
    /// store in a new temporary directory, and pushes `scene`'s building:
    /// the building, its default camera, its map, and one token of each
    /// role — all through the HTTP API, as an operator would.
    pub async fn start(listen: SocketAddr, scene: &Scene) -> Result<LocalServer> {
        Self::start_with(listen, scene, |_| {}).await
    }

    /// [`LocalServer::start`] with the server's configuration adjusted by
    /// `configure` (rate caps, pool size) before it starts.
    pub async fn start_with(
        listen: SocketAddr,
        scene: &Scene,
        configure: impl FnOnce(&mut Config),
    ) -> Result<LocalServer> {
        let data = tempfile::tempdir().context("cannot make a temporary data directory")?;
        let (admin, _) = retroloc_server::auth::new_token().map_err(|e| anyhow::anyhow!("{e}"))?;
        let mut config = Config::local(data.path().to_path_buf());
        configure(&mut config);
        config.listen = listen;
        config.admin_token = Some(admin.clone());
        let store = SqliteStore::open(data.path()).context("cannot open the store")?;
        let state = AppState::new(config, Arc::new(store));
        let listener = tokio::net::TcpListener::bind(listen)
            .await
            .with_context(|| format!("cannot listen on {listen}"))?;
        let addr = listener.local_addr()?;
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let task = tokio::spawn(retroloc_server::serve(listener, state.clone(), async {
            let _ = stopped.await;
        }));
        let building = scene.map.building.clone();
        let api = Api {
            state: state.clone(),
            admin: admin.clone(),
        };
        api.call(
            "POST",
            "/v1/buildings",
            &CreateBuilding {
                id: building.clone(),
                name: scene.map.name.clone(),
            },
        )
        .await?;
        api.call(
            "PUT",
            &format!("/v1/buildings/{building}/camera"),
            &CameraFile::from_model(&scene.camera),
        )
        .await?;
        api.call(
            "PUT",
            &format!("/v1/buildings/{building}/map"),
            &MapFile::from_map(&scene.map),
        )
        .await?;
        let token = |role: Role| {
            let api = &api;
            let building = &building;
            async move {
                let body = api
                    .call(
                        "POST",
                        &format!("/v1/buildings/{building}/tokens"),
                        &CreateToken {
                            role,
                            label: format!("demo {}", role.as_str()),
                        },
                    )
                    .await?;
                let created: TokenCreated =
                    serde_json::from_slice(&body).context("the token answer")?;
                anyhow::Ok(created.token)
            }
        };
        let submit_token = token(Role::Submit).await?;
        let read_token = token(Role::Read).await?;
        Ok(LocalServer {
            addr,
            building,
            submit_token,
            read_token,
            router: retroloc_server::app(state.clone()),
            state,
            admin,
            stop: Some(stop),
            task: Some(task),
            _data: data,
        })
    }

    /// `http://ADDR`.
    pub fn http_url(&self) -> String {
        format!("http://{}", self.addr)
    }

    /// `ws://ADDR`.
    pub fn ws_url(&self) -> String {
        format!("ws://{}", self.addr)
    }

    /// The server's state (for metrics in tests).
    pub fn state(&self) -> &AppState {
        &self.state
    }

    /// The admin token of this server.
    pub fn admin_token(&self) -> &str {
        &self.admin
    }

    /// Locates one frame's detections (a JSON array, docs/FORMATS.md §8) as
    /// `user`'s current fix, in-process (`POST …/locate` with `user`): the
    /// fix goes to the building's feed as a wearable's would.
    pub async fn locate_as(
        &self,
        user: &str,
        detections: &serde_json::value::RawValue,
        capture_ms: u64,
    ) -> Result<()> {
        let body = format!(
            r#"{{"detections":{},"capture_ms":{capture_ms},"user":{}}}"#,
            detections.get(),
            serde_json::to_string(user)?
        );
        let path = format!("/v1/buildings/{}/locate", self.building);
        let request = Request::builder()
            .method("POST")
            .uri(&path)
            .header(
                header::AUTHORIZATION,
                format!("Bearer {}", self.submit_token),
            )
            .header(header::CONTENT_TYPE, "application/json")
            .body(Body::from(body))?;
        let response = self
            .router
            .clone()
            .oneshot(request)
            .await
            .map_err(|e| anyhow::anyhow!("POST {path}: {e}"))?;
        let status = response.status();
        if !status.is_success() {
            let bytes = axum::body::to_bytes(response.into_body(), 1 << 20).await?;
            bail!("POST {path}: {status}: {}", String::from_utf8_lossy(&bytes));
        }
        Ok(())
    }

    /// Revokes the building token whose secret is `secret` (its sessions
    /// and feeds close, as `DELETE …/tokens/{id}` does).
    pub async fn revoke_token(&self, secret: &str) -> Result<()> {
        let hash = retroloc_server::auth::hash_token(secret);
        let tokens = self
            .state
            .store()
            .tokens(self.building.clone())
            .await
            .map_err(|e| anyhow::anyhow!("listing the tokens: {e}"))?;
        let Some(token) = tokens.into_iter().find(|t| t.hash == hash) else {
            bail!("no token of building {} has that secret", self.building);
        };
        let api = Api {
            state: self.state.clone(),
            admin: self.admin.clone(),
        };
        api.call(
            "DELETE",
            &format!("/v1/buildings/{}/tokens/{}", self.building, token.id),
            &(),
        )
        .await?;
        Ok(())
    }

    /// Stops the server gracefully (sessions get their close frames).
    pub async fn stop(mut self) -> Result<()> {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
        if let Some(task) = self.task.take() {
            task.await.context("server task")?.context("server")?;
        }
        Ok(())
    }
}

/// The admin side of the router, called in-process.
struct Api {
    state: AppState,
    admin: String,
}

impl Api {
    /// Calls the API with a JSON body; the answer's bytes.
    async fn call<B: serde::Serialize>(
        &self,
        method: &str,
        path: &str,
        body: &B,
    ) -> Result<axum::body::Bytes> {
        let request = Request::builder()
            .method(method)
            .uri(path)
            .header(header::AUTHORIZATION, format!("Bearer {}", self.admin))
            .header(header::CONTENT_TYPE, "application/json")
            .body(Body::from(serde_json::to_vec(body)?))?;
        let response = retroloc_server::app(self.state.clone())
            .oneshot(request)
            .await
            .map_err(|e| anyhow::anyhow!("{method} {path}: {e}"))?;
        let status = response.status();
        let bytes = axum::body::to_bytes(response.into_body(), 1 << 20).await?;
        if !(status.is_success() || status == StatusCode::NO_CONTENT) {
            bail!(
                "{method} {path}: {status}: {}",
                String::from_utf8_lossy(&bytes)
            );
        }
        Ok(bytes)
    }
}
