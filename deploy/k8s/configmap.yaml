# The settings of retroloc-server that are not secret (every one:
# retroloc-server --help). The image already sets RETROLOC_LISTEN to
# 0.0.0.0:8700 and RETROLOC_DATA_DIR to /var/lib/retroloc.
apiVersion: v1
kind: ConfigMap
metadata:
  name: retroloc-server
  labels:
    app.kubernetes.io/name: retroloc-server
    app.kubernetes.io/part-of: retroloc
data:
  # The NATS server that connects the replicas. A URL with credentials
  # (nats://user:password@...) belongs in the Secret instead.
  RETROLOC_NATS_URL: nats://nats:4222
  RETROLOC_LOG_FORMAT: json
  RUST_LOG: info
