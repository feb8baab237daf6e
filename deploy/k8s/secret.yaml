# REPLACE every value below before applying (or delete this file from kustomization.yaml and create the
# Secret out of band, e.g. with `kubectl create secret generic vlp-secrets --from-literal=...` or a secret
# manager). The placeholders are deliberately unusable: the password is wrong, and a bootstrap admin key
# shorter than 24 characters is refused at startup, so a forgotten placeholder never becomes an admin key.
apiVersion: v1
kind: Secret
metadata:
  name: vlp-secrets
  labels:
    app.kubernetes.io/name: vlp-service
type: Opaque
stringData:
  VLP_DATABASE_URL: "postgresql+psycopg://vlp:REPLACE-ME@postgres:5432/vlp"
  # Only for the first start on an empty database: set 24+ random characters, create real keys with it,
  # then remove it (an empty value disables it).
  VLP_BOOTSTRAP_ADMIN_KEY: "REPLACE-ME"
