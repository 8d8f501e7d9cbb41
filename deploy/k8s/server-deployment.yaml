# The FlyBy server: HTTP API and the only writer of the SQLite database.
# Exactly one replica, replaced with Recreate (the old pod stops and releases
# the volume before the new one starts). Never scale this Deployment.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: flyby-server
  namespace: flyby
  labels:
    app.kubernetes.io/name: flyby
    app.kubernetes.io/component: server
spec:
  replicas: 1
  strategy:
    type: Recreate
  selector:
    matchLabels:
      app.kubernetes.io/name: flyby
      app.kubernetes.io/component: server
  template:
    metadata:
      labels:
        app.kubernetes.io/name: flyby
        app.kubernetes.io/component: server
    spec:
      # SIGTERM is the graceful shutdown; in-flight requests get this long.
      terminationGracePeriodSeconds: 60
      automountServiceAccountToken: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: server
          # Built with `docker build -f deploy/Dockerfile -t flyby:latest .`
          # at the repository root; kustomization.yaml sets the registry/tag.
          image: flyby:latest
          imagePullPolicy: IfNotPresent
          args:
            - serve
            - --listen
            - 0.0.0.0:8080
            - --db
            - /var/lib/flyby/flyby.db
            - --log-format
            - json
          env:
            - name: FLYBY_LOG
              value: info
            # Tokens from the mounted Secret's files, not the environment (which
            # `kubectl describe` and crash dumps show); a rotated Secret is read at
            # the next start.
            - name: FLYBY_USER_TOKEN_FILE
              value: /etc/flyby/tokens/user-tokens
            - name: FLYBY_WORKER_TOKEN_FILE
              value: /etc/flyby/tokens/worker-tokens
          ports:
            - name: http
              containerPort: 8080
              protocol: TCP
          # /readyz: not shutting down, the orchestrator came round lately and its last write
          # succeeded (read from memory). /livez: the process answers; it touches no database,
          # so a slow disk never gets the pod killed.
          startupProbe:
            httpGet:
              path: /readyz
              port: http
            periodSeconds: 5
            failureThreshold: 60
          readinessProbe:
            httpGet:
              path: /readyz
              port: http
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 3
          livenessProbe:
            httpGet:
              path: /livez
              port: http
            periodSeconds: 20
            timeoutSeconds: 5
            failureThreshold: 6
          resources:
            requests:
              cpu: 250m
              memory: 256Mi
            limits:
              cpu: "2"
              memory: 1Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop:
                - ALL
          volumeMounts:
            # A directory, not the file: the -wal and -shm files live beside
            # flyby.db.
            - name: data
              mountPath: /var/lib/flyby
            - name: tmp
              mountPath: /tmp
            - name: tokens
              mountPath: /etc/flyby/tokens
              readOnly: true
      volumes:
        - name: data
          persistentVolumeClaim:
            claimName: flyby-data
        - name: tmp
          emptyDir: {}
        - name: tokens
          secret:
            secretName: flyby-tokens
            defaultMode: 0400
