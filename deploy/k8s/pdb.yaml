# Voluntary disruptions (node drains) keep at least one API pod serving.
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: vlp-api
  labels:
    app.kubernetes.io/name: vlp-service
    app.kubernetes.io/component: api
spec:
  minAvailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: vlp-service
      app.kubernetes.io/component: api
