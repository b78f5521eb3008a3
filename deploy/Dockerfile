# syntax=docker/dockerfile:1
#
# The retroloc-server image. Build from the repository root (the context is
# the whole workspace; deploy/Dockerfile.dockerignore keeps target/, fuzz/
# and .git out of it):
#
#   docker build -f deploy/Dockerfile -t retroloc-server .
#
# Builder: Debian bookworm with the Rust toolchain the workspace is built
# with (rust-version 1.85 is the floor; CI uses 1.95).
FROM rust:1.95-bookworm AS builder
WORKDIR /src

# Only what `cargo build -p retroloc-server` reads: the workspace manifest,
# the lock file and every member (cargo loads all members of a workspace,
# even those it does not build). deploy/check.sh fails if a member of
# Cargo.toml is missing here.
COPY Cargo.toml Cargo.lock ./
COPY core core
COPY proto proto
COPY sim sim
COPY server server
COPY client client
COPY tools tools
COPY tests tests
COPY deploy/healthcheck.rs deploy/healthcheck.rs

# The registry and target caches persist between builds on the same
# builder; the binaries are copied out of the cached target directory in
# the same step (a cache mount is not part of the image).
RUN --mount=type=cache,target=/usr/local/cargo/registry,sharing=locked \
    --mount=type=cache,target=/src/target,sharing=locked \
    cargo build --release --locked -p retroloc-server \
    && install -D -m 0755 target/release/retroloc-server /out/retroloc-server \
    && rustc --edition 2024 -C opt-level=s -C strip=symbols \
        -o /out/retroloc-healthcheck deploy/healthcheck.rs \
    && install -d -m 0750 /out/state/retroloc

# Runtime: glibc, libgcc, libssl and CA certificates of Debian 12 (bookworm,
# the builder's glibc) and nothing else: no shell, no package manager.
FROM gcr.io/distroless/cc-debian12:nonroot

# The distroless "nonroot" user, numeric so that Kubernetes' runAsNonRoot
# can check it.
USER 65532:65532

COPY --from=builder /out/retroloc-server /out/retroloc-healthcheck /usr/local/bin/
# The SQLite store's directory (used only without RETROLOC_DATABASE_URL),
# owned by the runtime user (copied as an item of /out/state/ so that
# --chown reaches the directory itself); mount a volume here to keep it.
COPY --from=builder --chown=65532:65532 /out/state/ /var/lib/

ENV RETROLOC_LISTEN=0.0.0.0:8700 \
    RETROLOC_DATA_DIR=/var/lib/retroloc \
    RETROLOC_LOG_FORMAT=json

EXPOSE 8700

# The process is up (liveness): /livez on the RETROLOC_LISTEN port. Readiness
# (/readyz) is for load balancers and Kubernetes, not for restarting.
HEALTHCHECK --interval=10s --timeout=5s --start-period=20s --retries=3 \
    CMD ["/usr/local/bin/retroloc-healthcheck", "/livez"]

# SIGTERM starts the server's graceful shutdown (WebSockets closed with
# 1001, at most 5 s of draining); give it a stop timeout of ~15 s.
STOPSIGNAL SIGTERM
ENTRYPOINT ["/usr/local/bin/retroloc-server"]
