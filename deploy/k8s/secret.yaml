# Bearer tokens, comma-separated lists: user tokens submit, read and cancel
# studies; worker tokens register, claim, heartbeat, complete and fail jobs.
# The values below are placeholders. Make real ones instead of applying this
# file, e.g.:
#
#   kubectl -n flyby create secret generic flyby-tokens \
#     --from-literal=user-tokens="$(openssl rand -hex 32)" \
#     --from-literal=worker-tokens="$(openssl rand -hex 32)"
#
# (add `--dry-run=client -o yaml` to get a manifest for a sealed-secret or
# SOPS workflow instead). kustomization.yaml does not list this file, so
# `kubectl apply -k` never overwrites real tokens with these placeholders.
# Mounted as files (FLYBY_*_TOKEN_FILE): the server reads both keys, workers
# only worker-tokens, which must then hold the one token they present.
apiVersion: v1
kind: Secret
metadata:
  name: flyby-tokens
  namespace: flyby
  labels:
    app.kubernetes.io/part-of: flyby
type: Opaque
stringData:
  user-tokens: "REPLACE-ME-user-token"
  worker-tokens: "REPLACE-ME-worker-token"
