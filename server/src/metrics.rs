//! Prometheus metrics, hand-rolled: a few atomic counters and gauges and
//! one latency histogram, rendered in the text exposition format.

use std::collections::BTreeMap;
use std::fmt::Write;
use std::sync::atomic::{AtomicI64, AtomicU64, Ordering};
use std::sync::{Mutex, OnceLock};
use std::time::Duration;

/// Upper bounds of the solve latency histogram, seconds.
const BUCKETS_S: [f64; 12] = [
    0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0,
];

/// The server's metrics.
#[derive(Debug, Default)]
pub struct Metrics {
    fixes: AtomicU64,
    no_fixes: AtomicU64,
    observations: AtomicU64,
    dropped: AtomicU64,
    sessions: AtomicI64,
    subscribers: AtomicI64,
    feed_skipped: AtomicU64,
    map_pushes: AtomicU64,
    bus_dropped: AtomicU64,
    bus_received: AtomicU64,
    webhook_delivered: AtomicU64,
    webhook_attempts_failed: AtomicU64,
    webhook_queue_full: AtomicU64,
    webhook_gave_up: AtomicU64,
    mqtt_published: AtomicU64,
    mqtt_dropped: AtomicU64,
    mqtt_connected: AtomicI64,
    markers_moved: AtomicI64,
    markers_missing: AtomicI64,
    buckets: [AtomicU64; BUCKETS_S.len()],
    solve_count: AtomicU64,
    solve_sum_us: AtomicU64,
    errors: Mutex<BTreeMap<&'static str, u64>>,
}

/// The process-wide metrics.
pub fn global() -> &'static Metrics {
    static METRICS: OnceLock<Metrics> = OnceLock::new();
    METRICS.get_or_init(Metrics::default)
}

impl Metrics {
    /// Counts an error answer or a closed connection by kind.
    pub fn error(&self, kind: &'static str) {
        if let Ok(mut m) = self.errors.lock() {
            *m.entry(kind).or_insert(0) += 1;
        }
    }

    /// Counts an answered observation: with a fix or without.
    pub fn answer(&self, fix: bool) {
        if fix {
            self.fixes.fetch_add(1, Ordering::Relaxed);
        } else {
            self.no_fixes.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Counts a received observation.
    pub fn observation(&self) {
        self.observations.fetch_add(1, Ordering::Relaxed);
    }

    /// Counts an observation replaced by a newer one before it was solved.
    pub fn dropped(&self) {
        self.dropped.fetch_add(1, Ordering::Relaxed);
    }

    /// Counts a map push.
    pub fn map_push(&self) {
        self.map_pushes.fetch_add(1, Ordering::Relaxed);
    }

    /// Counts a message for the other replicas that NATS did not take.
    pub fn bus_dropped(&self) {
        self.bus_dropped.fetch_add(1, Ordering::Relaxed);
    }

    /// Counts a fix received from another replica.
    pub fn bus_received(&self) {
        self.bus_received.fetch_add(1, Ordering::Relaxed);
    }

    /// Counts an MQTT message handed to the client (`true`) or dropped
    /// because its queue was full (`false`).
    pub fn mqtt_message(&self, queued: bool) {
        if queued {
            self.mqtt_published.fetch_add(1, Ordering::Relaxed);
        } else {
            self.mqtt_dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// A marker's map health went from `before` to `now`.
    pub fn marker_status(
        &self,
        before: retroloc_proto::wire::MarkerStatus,
        now: retroloc_proto::wire::MarkerStatus,
    ) {
        use retroloc_proto::wire::MarkerStatus;
        for (status, delta) in [(before, -1), (now, 1)] {
            match status {
                MarkerStatus::Moved => self.markers_moved.fetch_add(delta, Ordering::Relaxed),
                MarkerStatus::Missing => self.markers_missing.fetch_add(delta, Ordering::Relaxed),
                MarkerStatus::Ok => 0,
            };
        }
    }

    /// Whether the MQTT broker is connected.
    pub fn mqtt_connected(&self, connected: bool) {
        self.mqtt_connected
            .store(i64::from(connected), Ordering::Relaxed);
    }

    /// Counts an event a webhook's endpoint took (answered 2xx).
    pub fn webhook_delivered(&self) {
        self.webhook_delivered.fetch_add(1, Ordering::Relaxed);
    }

    /// Counts a failed attempt to deliver to a webhook.
    pub fn webhook_attempt_failed(&self) {
        self.webhook_attempts_failed.fetch_add(1, Ordering::Relaxed);
    }

    /// Counts an event dropped because its webhook's queue was full.
    pub fn webhook_queue_full(&self) {
        self.webhook_queue_full.fetch_add(1, Ordering::Relaxed);
    }

    /// Counts an event dropped after its webhook's every attempt failed.
    pub fn webhook_gave_up(&self) {
        self.webhook_gave_up.fetch_add(1, Ordering::Relaxed);
    }

    /// Counts fixes a lagging feed subscriber skipped.
    pub fn feed_skipped(&self, n: u64) {
        self.feed_skipped.fetch_add(n, Ordering::Relaxed);
    }

    /// A session opened (+1) or closed (-1).
    pub fn sessions(&self, delta: i64) {
        self.sessions.fetch_add(delta, Ordering::Relaxed);
    }

    /// A feed subscriber joined (+1) or left (-1).
    pub fn subscribers(&self, delta: i64) {
        self.subscribers.fetch_add(delta, Ordering::Relaxed);
    }

    /// Records the duration of one solve (detection included in frame mode).
    pub fn solve_latency(&self, d: Duration) {
        let s = d.as_secs_f64();
        for (b, bound) in self.buckets.iter().zip(BUCKETS_S) {
            if s <= bound {
                b.fetch_add(1, Ordering::Relaxed);
            }
        }
        self.solve_count.fetch_add(1, Ordering::Relaxed);
        self.solve_sum_us
            .fetch_add(d.as_micros() as u64, Ordering::Relaxed);
    }

    /// The metrics in Prometheus text format.
    pub fn render(&self) -> String {
        let mut out = String::new();
        let r = |a: &AtomicU64| a.load(Ordering::Relaxed);
        let _ = writeln!(
            out,
            "# HELP retroloc_fixes_total Observations answered, by result."
        );
        let _ = writeln!(out, "# TYPE retroloc_fixes_total counter");
        let _ = writeln!(
            out,
            "retroloc_fixes_total{{result=\"fix\"}} {}",
            r(&self.fixes)
        );
        let _ = writeln!(
            out,
            "retroloc_fixes_total{{result=\"no_fix\"}} {}",
            r(&self.no_fixes)
        );
        counter(
            &mut out,
            "retroloc_observations_total",
            "Observations received.",
            r(&self.observations),
        );
        counter(
            &mut out,
            "retroloc_observations_dropped_total",
            "Observations replaced by a newer one before they were solved.",
            r(&self.dropped),
        );
        counter(
            &mut out,
            "retroloc_feed_skipped_total",
            "Fixes skipped by lagging feed subscribers.",
            r(&self.feed_skipped),
        );
        counter(
            &mut out,
            "retroloc_map_pushes_total",
            "Map versions pushed.",
            r(&self.map_pushes),
        );
        counter(
            &mut out,
            "retroloc_bus_dropped_total",
            "Messages for the other replicas dropped while NATS was away.",
            r(&self.bus_dropped),
        );
        counter(
            &mut out,
            "retroloc_bus_fixes_received_total",
            "Fixes received from the other replicas.",
            r(&self.bus_received),
        );
        let _ = writeln!(
            out,
            "# HELP retroloc_webhook_deliveries_total Events handed to webhooks, by outcome."
        );
        let _ = writeln!(out, "# TYPE retroloc_webhook_deliveries_total counter");
        for (outcome, v) in [
            ("delivered", &self.webhook_delivered),
            ("dropped_queue_full", &self.webhook_queue_full),
            ("dropped_after_retries", &self.webhook_gave_up),
        ] {
            let _ = writeln!(
                out,
                "retroloc_webhook_deliveries_total{{outcome=\"{outcome}\"}} {}",
                r(v)
            );
        }
        counter(
            &mut out,
            "retroloc_webhook_attempts_failed_total",
            "Webhook delivery attempts that failed (error status, timeout, no connection).",
            r(&self.webhook_attempts_failed),
        );
        let _ = writeln!(
            out,
            "# HELP retroloc_mqtt_messages_total MQTT messages, queued for the broker or dropped (queue full)."
        );
        let _ = writeln!(out, "# TYPE retroloc_mqtt_messages_total counter");
        for (result, v) in [
            ("queued", &self.mqtt_published),
            ("dropped", &self.mqtt_dropped),
        ] {
            let _ = writeln!(
                out,
                "retroloc_mqtt_messages_total{{result=\"{result}\"}} {}",
                r(v)
            );
        }
        let _ = writeln!(
            out,
            "# HELP retroloc_markers_flagged Markers of the buildings' current maps that the map health flags, by status.\n# TYPE retroloc_markers_flagged gauge"
        );
        for (status, v) in [
            ("moved", &self.markers_moved),
            ("missing", &self.markers_missing),
        ] {
            let _ = writeln!(
                out,
                "retroloc_markers_flagged{{status=\"{status}\"}} {}",
                v.load(Ordering::Relaxed)
            );
        }
        gauge(
            &mut out,
            "retroloc_mqtt_connected",
            "1 while the MQTT broker is connected (0 without one, or while it is away).",
            self.mqtt_connected.load(Ordering::Relaxed),
        );
        gauge(
            &mut out,
            "retroloc_sessions",
            "Open wearable sessions.",
            self.sessions.load(Ordering::Relaxed),
        );
        gauge(
            &mut out,
            "retroloc_feed_subscribers",
            "Open live-feed subscriptions.",
            self.subscribers.load(Ordering::Relaxed),
        );
        let _ = writeln!(
            out,
            "# HELP retroloc_solve_seconds Time to answer one observation (detection and pose)."
        );
        let _ = writeln!(out, "# TYPE retroloc_solve_seconds histogram");
        for (b, bound) in self.buckets.iter().zip(BUCKETS_S) {
            let _ = writeln!(
                out,
                "retroloc_solve_seconds_bucket{{le=\"{bound}\"}} {}",
                r(b)
            );
        }
        let count = r(&self.solve_count);
        let _ = writeln!(out, "retroloc_solve_seconds_bucket{{le=\"+Inf\"}} {count}");
        let _ = writeln!(
            out,
            "retroloc_solve_seconds_sum {}",
            r(&self.solve_sum_us) as f64 / 1e6
        );
        let _ = writeln!(out, "retroloc_solve_seconds_count {count}");
        let _ = writeln!(
            out,
            "# HELP retroloc_errors_total Error answers and closed connections, by kind."
        );
        let _ = writeln!(out, "# TYPE retroloc_errors_total counter");
        if let Ok(m) = self.errors.lock() {
            for (kind, n) in m.iter() {
                let _ = writeln!(out, "retroloc_errors_total{{kind=\"{kind}\"}} {n}");
            }
        }
        out
    }
}

fn counter(out: &mut String, name: &str, help: &str, v: u64) {
    let _ = writeln!(
        out,
        "# HELP {name} {help}\n# TYPE {name} counter\n{name} {v}"
    );
}

fn gauge(out: &mut String, name: &str, help: &str, v: i64) {
    let _ = writeln!(out, "# HELP {name} {help}\n# TYPE {name} gauge\n{name} {v}");
}
