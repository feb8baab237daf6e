# The VLP API: stateless replicas (PostgreSQL and Redis hold the shared state), each `vlp serve --workers 2`.
# The HPA (hpa.yaml) owns the replica count once running; `replicas` here is the starting point.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: vlp-api
  labels:
    app.kubernetes.io/name: vlp-service
    app.kubernetes.io/component: api
spec:
  replicas: 2
  revisionHistoryLimit: 5
  selector:
    matchLabels:
      app.kubernetes.io/name: vlp-service
      app.kubernetes.io/component: api
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxUnavailable: 0
      maxSurge: 1
  template:
    metadata:
      labels:
        app.kubernetes.io/name: vlp-service
        app.kubernetes.io/component: api
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "8000"
        prometheus.io/path: /metrics
    spec:
      # preStop sleep (5 s) + uvicorn's graceful shutdown of in-flight requests fit in this
      terminationGracePeriodSeconds: 30
      automountServiceAccountToken: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: api
          # the image to deploy: replace it here and in migrate-job.yaml (or with `images:` in kustomization.yaml)
          image: ghcr.io/vlp-service/vlp-service:0.1.0
          imagePullPolicy: IfNotPresent
          command: ["vlp", "serve", "--workers", "2"]
          ports:
            - name: http
              containerPort: 8000
              protocol: TCP
          envFrom:
            - configMapRef:
                name: vlp-config
            - secretRef:
                name: vlp-secrets
          # up to 60 s to start (imports, first database connection) before liveness takes over
          startupProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 2
            timeoutSeconds: 2
            failureThreshold: 30
          livenessProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 10
            timeoutSeconds: 2
            failureThreshold: 3
          # /readyz answers within VLP_READYZ_TIMEOUT_S (1.5 s by default): 503 while the database is away
          readinessProbe:
            httpGet:
              path: /readyz
              port: http
            periodSeconds: 5
            timeoutSeconds: 3
            failureThreshold: 2
          lifecycle:
            # keep serving while the endpoints controller takes the pod out of the Service
            preStop:
              exec:
                command: ["sleep", "5"]
          resources:
            requests:
              cpu: "1"
              memory: 512Mi
            limits:
              cpu: "2"
              memory: 1Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            runAsNonRoot: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            # the only writable path: spooled multipart uploads (up to 64 MiB each), the metrics files of
            # prometheus-client's multiprocess mode (`vlp serve --workers N` makes a directory in $TMPDIR)
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: tmp
          emptyDir:
            sizeLimit: 1Gi
