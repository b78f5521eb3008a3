# From 2 to 8 replicas on CPU (detection and pose solving are the CPU
# work). Scaling down closes the removed replicas' WebSockets (1001; the
# clients reconnect), so it goes one replica at a time, slowly.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: retroloc-server
  labels:
    app.kubernetes.io/name: retroloc-server
    app.kubernetes.io/part-of: retroloc
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: retroloc-server
  minReplicas: 2
  maxReplicas: 8
  metrics:
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 70
  behavior:
    scaleDown:
      stabilizationWindowSeconds: 300
      policies:
        - type: Pods
          value: 1
          periodSeconds: 120
