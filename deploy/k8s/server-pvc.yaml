# The server's SQLite database and its -wal/-shm files. Use a storage class
# backed by a local or block disk (ReadWriteOnce): SQLite's WAL does not work
# on network filesystems such as NFS, so no ReadWriteMany/NFS classes.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: flyby-data
  namespace: flyby
  labels:
    app.kubernetes.io/part-of: flyby
    app.kubernetes.io/component: server
spec:
  accessModes:
    - ReadWriteOnce
  resources:
    requests:
      storage: 10Gi
