# The secrets of retroloc-server. PLACEHOLDERS: replace both values before
# applying, or create the Secret yourself and leave this file out:
#
#   kubectl create secret generic retroloc-server \
#     --from-literal=RETROLOC_ADMIN_TOKEN="$(openssl rand -hex 32)" \
#     --from-literal=RETROLOC_DATABASE_URL='postgres://retroloc:PASSWORD@HOST:5432/retroloc'
#
# As committed, the admin token is empty (the admin API refuses every call)
# and the database host is under .invalid (it never resolves): applied
# unchanged, the replicas serve nothing instead of serving with a weak
# secret.
apiVersion: v1
kind: Secret
metadata:
  name: retroloc-server
  labels:
    app.kubernetes.io/name: retroloc-server
    app.kubernetes.io/part-of: retroloc
type: Opaque
stringData:
  RETROLOC_ADMIN_TOKEN: ""  # REPLACE: openssl rand -hex 32
  RETROLOC_DATABASE_URL: postgres://retroloc:REPLACE-PASSWORD@REPLACE-HOST.invalid:5432/retroloc  # REPLACE
