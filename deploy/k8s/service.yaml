apiVersion: v1
kind: Service
metadata:
  name: vlp-api
  labels:
    app.kubernetes.io/name: vlp-service
    app.kubernetes.io/component: api
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: vlp-service
    app.kubernetes.io/component: api
  ports:
    - name: http
      port: 80
      targetPort: http
      protocol: TCP
