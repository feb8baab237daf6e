# Non-secret settings of the VLP service (every VLP_* variable of app/config.py may go here).
# Secrets (the database URL with its password, the bootstrap admin key) are in secret.yaml.
apiVersion: v1
kind: ConfigMap
metadata:
  name: vlp-config
  labels:
    app.kubernetes.io/name: vlp-service
data:
  VLP_HOST: "0.0.0.0"
  VLP_PORT: "8000"
  VLP_LOG_JSON: "true"
  VLP_LOG_LEVEL: "INFO"
  # Location updates fan out to every replica through Redis. A Redis with a password: move this to the Secret.
  VLP_BROKER_URL: "redis://redis:6379/0"
