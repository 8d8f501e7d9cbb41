# Workers and users reach the server at http://flyby-server:8080 inside the
# namespace (http://flyby-server.flyby.svc:8080 from elsewhere in the
# cluster). Expose it outside through an Ingress or LoadBalancer of your own;
# prefer TLS there, the bearer tokens travel in every request.
apiVersion: v1
kind: Service
metadata:
  name: flyby-server
  namespace: flyby
  labels:
    app.kubernetes.io/name: flyby
    app.kubernetes.io/component: server
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: flyby
    app.kubernetes.io/component: server
  ports:
    - name: http
      port: 8080
      targetPort: http
      protocol: TCP
