//! Server configuration: flags and environment variables (clap), with a
//! local default for every setting so that the server starts without any.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use retroloc_core::pose::SolverConfig;

/// Command-line flags and environment of `retroloc-server`.
#[derive(Debug, Clone, clap::Parser)]
#[command(
    name = "retroloc-server",
    version,
    about = "The retroloc localization service: building maps, wearable sessions, positions over HTTP and WebSocket.",
    after_help = "Every flag can also be set by its environment variable. Without an admin token \
the admin API is disabled (a warning is logged).\n\nExample:\n  RETROLOC_ADMIN_TOKEN=secret retroloc-server --listen 0.0.0.0:8700 --data-dir /var/lib/retroloc"
)]
pub struct Config {
    /// Address to listen on.
    #[arg(long, env = "RETROLOC_LISTEN", default_value = "127.0.0.1:8700")]
    pub listen: SocketAddr,
    /// Directory of the SQLite store (created if missing); unused when
    /// `--database-url` names a PostgreSQL database.
    #[arg(long, env = "RETROLOC_DATA_DIR", default_value = "./retroloc-data")]
    pub data_dir: PathBuf,
    /// PostgreSQL database shared by every replica
    /// (`postgres://user:password@host:5432/retroloc`); without it the
    /// server keeps its store in SQLite in `--data-dir`.
    #[arg(long, env = "RETROLOC_DATABASE_URL", hide_env_values = true)]
    pub database_url: Option<String>,
    /// NATS server that connects the replicas (`nats://host:4222`): fixes,
    /// map pushes, deletions and revocations reach every replica through
    /// it. Without it the server is a single replica.
    #[arg(long, env = "RETROLOC_NATS_URL")]
    pub nats_url: Option<String>,
    /// The admin token (manages buildings, maps and tokens).
    #[arg(long, env = "RETROLOC_ADMIN_TOKEN", hide_env_values = true)]
    pub admin_token: Option<String>,
    /// Threads for CPU work (detection, pose); 0 = one per core.
    #[arg(long, env = "RETROLOC_POOL_SIZE", default_value_t = 0)]
    pub pool_size: usize,
    /// Largest HTTP request body, bytes.
    #[arg(long, env = "RETROLOC_MAX_BODY_BYTES", default_value_t = 8 << 20)]
    pub max_body_bytes: usize,
    /// Largest floor-plan image (`PUT …/floors/{floor}/plan`), bytes; this
    /// route takes bodies up to it whatever `--max-body-bytes` is.
    #[arg(long, env = "RETROLOC_MAX_PLAN_BYTES", default_value_t = 8 << 20)]
    pub max_plan_bytes: usize,
    /// Largest WebSocket message, bytes.
    #[arg(long, env = "RETROLOC_MAX_MESSAGE_BYTES", default_value_t = 4 << 20)]
    pub max_message_bytes: usize,
    /// HTTP request timeout, milliseconds.
    #[arg(long, env = "RETROLOC_REQUEST_TIMEOUT_MS", default_value_t = 10_000)]
    pub request_timeout_ms: u64,
    /// How long a new session may take to send its hello, milliseconds
    /// (pings do not extend it).
    #[arg(long, env = "RETROLOC_HELLO_TIMEOUT_MS", default_value_t = 10_000)]
    pub hello_timeout_ms: u64,
    /// Messages per second a WebSocket connection may send (burst: twice
    /// as many); beyond it the connection is closed.
    #[arg(long, env = "RETROLOC_MAX_MESSAGES_PER_S", default_value_t = 60.0)]
    pub max_messages_per_s: f64,
    /// Widest or tallest frame a camera may declare, pixels (hello, locate,
    /// the building's camera); frames are refused before they are decoded.
    #[arg(long, env = "RETROLOC_MAX_FRAME_SIDE", default_value_t = 4096)]
    pub max_frame_side: u32,
    /// Most pixels a camera's frame may have (width times height).
    #[arg(long, env = "RETROLOC_MAX_FRAME_PIXELS", default_value_t = 4 << 20)]
    pub max_frame_pixels: u64,
    /// WebSocket sessions, feeds and SSE streams open at once on one
    /// building token (connections still waiting for their hello count).
    #[arg(
        long,
        env = "RETROLOC_MAX_CONNECTIONS_PER_TOKEN",
        default_value_t = 256
    )]
    pub max_connections_per_token: usize,
    /// HTTP requests per second one building token may make (bursts of
    /// twice as many); beyond it, 429 with `Retry-After`. 0: no limit.
    #[arg(long, env = "RETROLOC_MAX_REQUESTS_PER_S", default_value_t = 100.0)]
    pub max_requests_per_s: f64,
    /// Users whose current fix a building keeps; past it the oldest fixes
    /// are forgotten first.
    #[arg(
        long,
        env = "RETROLOC_MAX_USERS_PER_BUILDING",
        default_value_t = 10_000
    )]
    pub max_users_per_building: usize,
    /// Seconds a user's current fix is kept after it was made.
    #[arg(long, env = "RETROLOC_USER_TTL_S", default_value_t = 3600)]
    pub user_ttl_s: u64,
    /// How far the maps' marker positions may be off (the survey's one
    /// sigma per axis), millimetres; fixes' covariance and accuracy radius
    /// include it (0: the maps are taken as exact).
    #[arg(long, env = "RETROLOC_PLACEMENT_SIGMA_MM", default_value_t = 0.0)]
    pub placement_sigma_mm: f64,
    /// How far the camera files' focal lengths may be off (one sigma),
    /// percent; fixes' covariance and accuracy radius include it (0: the
    /// calibrations are taken as exact).
    #[arg(long, env = "RETROLOC_FOCAL_SIGMA_PCT", default_value_t = 0.0)]
    pub focal_sigma_pct: f64,
    /// An MQTT broker to publish fixes and events to (`mqtt://host:1883`;
    /// docs/PROTOCOL.md, MQTT).
    #[arg(long, env = "RETROLOC_MQTT_URL")]
    pub mqtt_url: Option<String>,
    /// The first level of the MQTT topics.
    #[arg(long, env = "RETROLOC_MQTT_PREFIX", default_value = "retroloc")]
    pub mqtt_prefix: String,
    /// Also publish Home Assistant's MQTT discovery messages (a
    /// `device_tracker` per user).
    #[arg(long, env = "RETROLOC_MQTT_DISCOVERY")]
    pub mqtt_discovery: bool,
    /// Zone events: a fix this far inside (outside) a zone's edge enters
    /// (leaves) it at once, metres (docs/PROTOCOL.md, Zone and floor events).
    #[arg(long, env = "RETROLOC_ZONE_MARGIN_M", default_value_t = 0.10)]
    pub zone_margin_m: f64,
    /// Zone events: this many fixes in a row inside (outside) a zone enter
    /// (leave) it whatever their distance to the edge.
    #[arg(long, env = "RETROLOC_ZONE_FIXES", default_value_t = 5)]
    pub zone_fixes: u32,
    /// Webhooks: events each webhook's queue holds; past it new events
    /// are dropped and counted (docs/PROTOCOL.md, Webhooks).
    #[arg(long, env = "RETROLOC_WEBHOOK_QUEUE", default_value_t = 1024)]
    pub webhook_queue: usize,
}

impl Config {
    /// The defaults, as if started with no flags and no environment (the
    /// data directory still has to be chosen by the caller for tests).
    pub fn local(data_dir: PathBuf) -> Self {
        Config {
            listen: SocketAddr::from(([127, 0, 0, 1], 8700)),
            data_dir,
            database_url: None,
            nats_url: None,
            admin_token: None,
            pool_size: 0,
            max_body_bytes: 8 << 20,
            max_plan_bytes: 8 << 20,
            max_message_bytes: 4 << 20,
            request_timeout_ms: 10_000,
            max_messages_per_s: 60.0,
            hello_timeout_ms: 10_000,
            max_frame_side: 4096,
            max_frame_pixels: 4 << 20,
            max_connections_per_token: 256,
            max_requests_per_s: 100.0,
            max_users_per_building: 10_000,
            user_ttl_s: 3600,
            placement_sigma_mm: 0.0,
            focal_sigma_pct: 0.0,
            mqtt_url: None,
            mqtt_prefix: "retroloc".into(),
            mqtt_discovery: false,
            zone_margin_m: 0.10,
            zone_fixes: 5,
            webhook_queue: 1024,
        }
    }

    /// What to publish to MQTT, if a broker is configured.
    pub fn mqtt(&self) -> Option<crate::mqtt::MqttSettings> {
        self.mqtt_url.as_ref().map(|url| crate::mqtt::MqttSettings {
            url: url.clone(),
            prefix: self.mqtt_prefix.clone(),
            discovery: self.mqtt_discovery,
        })
    }

    /// The hysteresis of zone and floor events.
    pub fn zone_hysteresis(&self) -> retroloc_core::occupancy::Hysteresis {
        retroloc_core::occupancy::Hysteresis {
            margin_m: self.zone_margin_m,
            fixes: self.zone_fixes,
            ..Default::default()
        }
    }

    /// The request timeout.
    pub fn request_timeout(&self) -> Duration {
        Duration::from_millis(self.request_timeout_ms)
    }

    /// The pose solver's settings for this server's fixes (the binary
    /// refuses a negative or non-finite sigma at start, see
    /// [`Config::validate`]; here it would count as 0).
    pub fn solver_config(&self) -> SolverConfig {
        let positive = |v: f64| if v.is_finite() && v > 0.0 { v } else { 0.0 };
        SolverConfig {
            placement_sigma_m: positive(self.placement_sigma_mm) / 1000.0,
            focal_sigma_rel: positive(self.focal_sigma_pct) / 100.0,
            ..SolverConfig::default()
        }
    }

    /// Refuses settings that make no sense, naming the flag.
    pub fn validate(&self) -> Result<(), String> {
        for (flag, value) in [
            ("--placement-sigma-mm", self.placement_sigma_mm),
            ("--focal-sigma-pct", self.focal_sigma_pct),
            ("--max-requests-per-s", self.max_requests_per_s),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(format!(
                    "{flag} must be zero or a positive number, not {value}"
                ));
            }
        }
        if let Some(settings) = self.mqtt() {
            crate::mqtt::options(&settings).map_err(|e| e.to_string())?;
        }
        if self.mqtt_prefix.is_empty()
            || self
                .mqtt_prefix
                .chars()
                .any(|c| matches!(c, '+' | '#') || c.is_control())
        {
            return Err(format!(
                "--mqtt-prefix must be a non-empty topic without wildcards, not {:?}",
                self.mqtt_prefix
            ));
        }
        if !(self.zone_margin_m.is_finite() && self.zone_margin_m >= 0.0) {
            return Err(format!(
                "--zone-margin-m must be zero or a positive number of metres, not {}",
                self.zone_margin_m
            ));
        }
        if !(self.max_messages_per_s.is_finite() && self.max_messages_per_s > 0.0) {
            return Err(format!(
                "--max-messages-per-s must be a positive number, not {}",
                self.max_messages_per_s
            ));
        }
        for (flag, value) in [
            ("--max-frame-side", u64::from(self.max_frame_side)),
            ("--max-frame-pixels", self.max_frame_pixels),
            (
                "--max-connections-per-token",
                self.max_connections_per_token as u64,
            ),
            (
                "--max-users-per-building",
                self.max_users_per_building as u64,
            ),
            ("--user-ttl-s", self.user_ttl_s),
            ("--hello-timeout-ms", self.hello_timeout_ms),
            ("--max-plan-bytes", self.max_plan_bytes as u64),
            ("--zone-fixes", u64::from(self.zone_fixes)),
            ("--webhook-queue", self.webhook_queue as u64),
        ] {
            if value == 0 {
                return Err(format!("{flag} must be at least 1"));
            }
        }
        Ok(())
    }

    /// The frame-size limits of cameras.
    pub fn frame_limits(&self) -> crate::limits::FrameLimits {
        crate::limits::FrameLimits {
            max_side: self.max_frame_side,
            max_pixels: self.max_frame_pixels,
        }
    }

    /// The pool size with 0 resolved to the number of cores.
    pub fn pool_threads(&self) -> usize {
        if self.pool_size > 0 {
            self.pool_size
        } else {
            std::thread::available_parallelism().map_or(2, |n| n.get())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn declared_errors_reach_the_solver_and_bad_ones_are_refused() {
        let mut config = Config::local(PathBuf::from("."));
        assert!(config.validate().is_ok());
        config.placement_sigma_mm = 3.0;
        config.focal_sigma_pct = 1.0;
        let solver = config.solver_config();
        assert!((solver.placement_sigma_m - 0.003).abs() < 1e-15);
        assert!((solver.focal_sigma_rel - 0.01).abs() < 1e-15);
        config.focal_sigma_pct = -1.0;
        let err = config.validate().unwrap_err();
        assert!(err.contains("--focal-sigma-pct"), "{err}");
        assert_eq!(config.solver_config().focal_sigma_rel, 0.0);
        config.focal_sigma_pct = f64::NAN;
        assert!(config.validate().is_err());
    }
}
