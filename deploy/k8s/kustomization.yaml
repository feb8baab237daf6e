# The VLP service on Kubernetes, without a namespace (choose one: `kubectl apply -k deploy/k8s -n NAME`, or
# add `namespace:` here). PostgreSQL and Redis are not part of it: point secret.yaml and configmap.yaml at yours.
# Order on a first install or an upgrade:
#   kubectl delete job vlp-migrate --ignore-not-found     # a Job's template is immutable
#   kubectl apply -k deploy/k8s
#   kubectl wait --for=condition=complete job/vlp-migrate --timeout=15m
#   kubectl rollout status deployment/vlp-api
# The image: ghcr.io/vlp-service/vlp-service:0.1.0 is a placeholder for your registry and tag; replace it with
#   (cd deploy/k8s && kustomize edit set image ghcr.io/vlp-service/vlp-service=REGISTRY/IMAGE:TAG)
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - configmap.yaml
  - secret.yaml
  - migrate-job.yaml
  - deployment.yaml
  - service.yaml
  - hpa.yaml
  - pdb.yaml
images:
  - name: ghcr.io/vlp-service/vlp-service
    newTag: 0.1.0
