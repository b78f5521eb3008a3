# Optional: an Ingress for the ingress-nginx controller (other controllers
# need their own equivalents of these annotations). Not applied with the
# directory above it: set the host and the TLS secret, then
#   kubectl apply -f deploy/k8s/optional/ingress.yaml
#
# ingress-nginx passes WebSocket upgrades by itself; the annotations keep
# idle WebSockets and SSE streams open for an hour (the default is 60 s),
# send SSE events as they come, and let through bodies up to the server's
# own 8 MiB limit.
apiVersion: networking.k8s.io/v1
kind: Ingress
metadata:
  name: retroloc-server
  labels:
    app.kubernetes.io/name: retroloc-server
    app.kubernetes.io/part-of: retroloc
  annotations:
    nginx.ingress.kubernetes.io/proxy-read-timeout: "3600"
    nginx.ingress.kubernetes.io/proxy-send-timeout: "3600"
    nginx.ingress.kubernetes.io/proxy-buffering: "off"
    nginx.ingress.kubernetes.io/proxy-body-size: 8m
spec:
  ingressClassName: nginx
  tls:
    - hosts:
        - retroloc.example.com  # REPLACE
      secretName: retroloc-tls  # REPLACE
  rules:
    - host: retroloc.example.com  # REPLACE
      http:
        paths:
          - path: /
            pathType: Prefix
            backend:
              service:
                name: retroloc-server
                port:
                  name: http
