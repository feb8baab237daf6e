# Brings the database schema to the latest revision: run it before (or with) each rollout. `vlp serve`
# refuses an unmigrated database, so API pods exit and are restarted until this Job has completed.
# `vlp db upgrade` takes a PostgreSQL advisory lock: an overlapping second run waits, then finds nothing to do.
# A Job's pod template is immutable: delete the finished Job (or wait for ttlSecondsAfterFinished) before
# applying a new image, e.g. `kubectl delete job vlp-migrate --ignore-not-found && kubectl apply -k deploy/k8s`.
apiVersion: batch/v1
kind: Job
metadata:
  name: vlp-migrate
  labels:
    app.kubernetes.io/name: vlp-service
    app.kubernetes.io/component: migrate
spec:
  backoffLimit: 3
  activeDeadlineSeconds: 900
  ttlSecondsAfterFinished: 600
  template:
    metadata:
      labels:
        app.kubernetes.io/name: vlp-service
        app.kubernetes.io/component: migrate
    spec:
      restartPolicy: Never
      automountServiceAccountToken: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: migrate
          # the image to deploy: replace it here and in deployment.yaml (or with `images:` in kustomization.yaml)
          image: ghcr.io/vlp-service/vlp-service:0.1.0
          imagePullPolicy: IfNotPresent
          command: ["vlp", "db", "upgrade"]
          envFrom:
            - configMapRef:
                name: vlp-config
            - secretRef:
                name: vlp-secrets
          resources:
            requests:
              cpu: 250m
              memory: 256Mi
            limits:
              cpu: "1"
              memory: 512Mi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            runAsNonRoot: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: tmp
          emptyDir:
            sizeLimit: 64Mi
