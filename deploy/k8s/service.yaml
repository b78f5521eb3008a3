apiVersion: v1
kind: Service
metadata:
  name: retroloc-server
  labels:
    app.kubernetes.io/name: retroloc-server
    app.kubernetes.io/part-of: retroloc
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: retroloc-server
  ports:
    - name: http
      port: 8700
      targetPort: http
      protocol: TCP
