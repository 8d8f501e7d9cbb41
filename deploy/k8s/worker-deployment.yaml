# FlyBy workers: each pod claims jobs from the server over HTTP and trains
# them on one GPU node share. Scale with `kubectl -n flyby scale
# deploy/flyby-worker --replicas=N` (one GPU each). They never touch the
# database, so any number may run and rolling updates are fine.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: flyby-worker
  namespace: flyby
  labels:
    app.kubernetes.io/name: flyby
    app.kubernetes.io/component: worker
spec:
  replicas: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: flyby
      app.kubernetes.io/component: worker
  template:
    metadata:
      labels:
        app.kubernetes.io/name: flyby
        app.kubernetes.io/component: worker
    spec:
      # On SIGTERM a worker stops claiming and finishes its job within
      # --grace-s (120 s) or hands the lease back; the pod gets longer than
      # that before the kubelet sends SIGKILL.
      terminationGracePeriodSeconds: 180
      automountServiceAccountToken: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      # GPU nodes are commonly tainted; drop this if yours are not.
      tolerations:
        - key: nvidia.com/gpu
          operator: Exists
          effect: NoSchedule
      containers:
        - name: worker
          image: flyby:latest
          imagePullPolicy: IfNotPresent
          args:
            - worker
            - --name
            - $(POD_NAME)
            - --backend
            - auto
            - --concurrency
            - "1"
            - --grace-s
            - "120"
          env:
            - name: POD_NAME
              valueFrom:
                fieldRef:
                  fieldPath: metadata.name
            - name: FLYBY_SERVER
              value: http://flyby-server:8080
            # The token from the mounted Secret's file, not the environment.
            - name: FLYBY_WORKER_TOKEN_FILE
              value: /etc/flyby/tokens/worker-tokens
            - name: FLYBY_LOG
              value: info
            - name: FLYBY_LOG_FORMAT
              value: json
            # The NVIDIA device plugin mounts the Vulkan ICD of the GPU backend only
            # with the graphics capability.
            - name: NVIDIA_DRIVER_CAPABILITIES
              value: compute,utility,graphics
          resources:
            requests:
              cpu: "2"
              memory: 2Gi
            limits:
              memory: 8Gi
              nvidia.com/gpu: 1
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop:
                - ALL
          volumeMounts:
            - name: tmp
              mountPath: /tmp
            - name: tokens
              mountPath: /etc/flyby/tokens
              readOnly: true
      volumes:
        - name: tmp
          emptyDir: {}
        # Only the worker key of the Secret.
        - name: tokens
          secret:
            secretName: flyby-tokens
            defaultMode: 0400
            items:
              - key: worker-tokens
                path: worker-tokens
