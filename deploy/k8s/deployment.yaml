# retroloc-server replicas. They share PostgreSQL (RETROLOC_DATABASE_URL,
# in the Secret) and NATS (RETROLOC_NATS_URL, in the ConfigMap); neither is
# deployed here.
#
# No spec.replicas: the HorizontalPodAutoscaler (hpa.yaml) owns the count
# (at least 2). A replicas field here would reset it on every apply.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: retroloc-server
  labels:
    app.kubernetes.io/name: retroloc-server
    app.kubernetes.io/part-of: retroloc
spec:
  revisionHistoryLimit: 5
  selector:
    matchLabels:
      app.kubernetes.io/name: retroloc-server
  strategy:
    type: RollingUpdate
    rollingUpdate:
      # A new replica is ready before an old one stops.
      maxSurge: 1
      maxUnavailable: 0
  template:
    metadata:
      labels:
        app.kubernetes.io/name: retroloc-server
        app.kubernetes.io/part-of: retroloc
    spec:
      # preStop (5 s, while the Service stops routing here) + the server's
      # drain (at most 5 s after SIGTERM) + margin.
      terminationGracePeriodSeconds: 20
      automountServiceAccountToken: false
      # No link variables (..._SERVICE_HOST, ..._PORT=tcp://...) of the
      # namespace's Services: the environment is the ConfigMap's and the
      # Secret's only.
      enableServiceLinks: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 65532
        runAsGroup: 65532
        fsGroup: 65532
        seccompProfile:
          type: RuntimeDefault
      topologySpreadConstraints:
        - maxSkew: 1
          topologyKey: kubernetes.io/hostname
          whenUnsatisfiable: ScheduleAnyway
          labelSelector:
            matchLabels:
              app.kubernetes.io/name: retroloc-server
      containers:
        - name: server
          # REPLACE with the image built from deploy/Dockerfile and pushed
          # to your registry.
          image: registry.example.com/retroloc-server:0.1.0
          imagePullPolicy: IfNotPresent
          ports:
            - name: http
              containerPort: 8700
              protocol: TCP
          envFrom:
            - configMapRef:
                name: retroloc-server
            - secretRef:
                name: retroloc-server
          resources:
            requests:
              cpu: 500m
              memory: 256Mi
            limits:
              cpu: "2"
              memory: 1Gi
          # Up within 60 s of starting (migrations, store and NATS connection).
          startupProbe:
            httpGet:
              path: /livez
              port: http
            periodSeconds: 2
            timeoutSeconds: 2
            failureThreshold: 30
          livenessProbe:
            httpGet:
              path: /livez
              port: http
            periodSeconds: 10
            timeoutSeconds: 2
            failureThreshold: 3
          # 503 while the store or NATS is unavailable or once the shutdown
          # began: the Service stops sending new connections here.
          readinessProbe:
            httpGet:
              path: /readyz
              port: http
            periodSeconds: 5
            timeoutSeconds: 2
            failureThreshold: 2
          lifecycle:
            # Keep serving while the endpoint's removal reaches every node's
            # proxy, then SIGTERM (the image has no shell: the kubelet sleeps).
            preStop:
              sleep:
                seconds: 5
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            runAsNonRoot: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            # The data directory: the SQLite store, used only without
            # RETROLOC_DATABASE_URL; scratch space here.
            - name: data
              mountPath: /var/lib/retroloc
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: data
          emptyDir:
            sizeLimit: 1Gi
        - name: tmp
          emptyDir:
            sizeLimit: 64Mi
