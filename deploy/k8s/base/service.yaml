apiVersion: v1
kind: Service
metadata:
  name: dima-serve
  labels:
    app.kubernetes.io/name: dima-serve  # the ServiceMonitor selects the Service by it
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: dima-serve
  ports:
    - name: http  # the Ingress and the ServiceMonitor name the port, not its number
      port: 8000
      targetPort: http
      protocol: TCP
