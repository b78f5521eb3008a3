# retroloc on one Docker host: PostgreSQL, NATS, two retroloc-server
# replicas and nginx in front of them on port 8700.
#
#   cp deploy/env.example deploy/.env     # then set the two secrets in it
#   docker compose -f deploy/compose.yaml up --build
#
# Compose reads deploy/.env (the project directory is the compose file's)
# for the ${...} below; the values never appear in this file.
name: retroloc

services:
  postgres:
    image: postgres:17-bookworm
    restart: unless-stopped
    environment:
      POSTGRES_USER: retroloc
      POSTGRES_DB: retroloc
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD in deploy/.env, see deploy/env.example}
    volumes:
      - postgres-data:/var/lib/postgresql/data
    healthcheck:
      # Over TCP: during its first start the image's entrypoint runs a
      # socket-only server to initialise the database, which pg_isready
      # without -h would already call ready.
      test: ["CMD", "pg_isready", "-h", "127.0.0.1", "-U", "retroloc", "-d", "retroloc"]
      interval: 5s
      timeout: 3s
      retries: 10
      start_period: 30s

  nats:
    # The alpine variant, for busybox wget in the healthcheck (the default
    # image is FROM scratch).
    image: nats:2.11-alpine
    restart: unless-stopped
    command: ["--jetstream", "--store_dir", "/data", "--http_port", "8222"]
    volumes:
      - nats-data:/data
    healthcheck:
      test: ["CMD", "wget", "-q", "-O", "/dev/null", "http://127.0.0.1:8222/healthz"]
      interval: 5s
      timeout: 3s
      retries: 10
      start_period: 10s

  server:
    image: retroloc-server:local
    build:
      context: ..
      dockerfile: deploy/Dockerfile
    # Two replicas behind the proxy; the service name resolves to both.
    deploy:
      replicas: 2
    restart: unless-stopped
    environment:
      RETROLOC_DATABASE_URL: postgres://retroloc:${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD in deploy/.env}@postgres:5432/retroloc
      RETROLOC_NATS_URL: nats://nats:4222
      RETROLOC_ADMIN_TOKEN: ${RETROLOC_ADMIN_TOKEN:?set RETROLOC_ADMIN_TOKEN in deploy/.env, see deploy/env.example}
      RETROLOC_LOG_FORMAT: json
      RUST_LOG: info
    depends_on:
      postgres:
        condition: service_healthy
      nats:
        condition: service_healthy
    # The image's HEALTHCHECK probes /livez. SIGTERM: WebSockets are closed
    # with 1001 and drained for at most 5 s.
    stop_grace_period: 15s
    read_only: true
    tmpfs:
      # The data directory (SQLite, only without RETROLOC_DATABASE_URL).
      - /var/lib/retroloc
    cap_drop: [ALL]
    security_opt:
      - no-new-privileges:true

  proxy:
    image: nginx:1.28-alpine
    restart: unless-stopped
    ports:
      - "8700:80"
    volumes:
      - ./nginx.conf:/etc/nginx/nginx.conf:ro
    depends_on:
      server:
        condition: service_healthy

volumes:
  postgres-data:
  nats-data:
