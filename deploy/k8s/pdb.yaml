# Node drains and upgrades take one replica at a time; its sessions and
# feeds reconnect to the others.
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: retroloc-server
  labels:
    app.kubernetes.io/name: retroloc-server
    app.kubernetes.io/part-of: retroloc
spec:
  maxUnavailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: retroloc-server
