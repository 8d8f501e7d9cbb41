apiVersion: v1
kind: Namespace
metadata:
  name: flyby
  labels:
    app.kubernetes.io/part-of: flyby
