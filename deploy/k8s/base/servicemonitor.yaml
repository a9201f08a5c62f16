# Prometheus Operator: scrape every pod behind the Service. The operator adds the `namespace` and
# `pod` labels that prometheus-adapter's rules map to the HPA's per-pod metric. Your Prometheus'
# serviceMonitorSelector may want a label here too (e.g. `release: <helm release>`).
apiVersion: monitoring.coreos.com/v1
kind: ServiceMonitor
metadata:
  name: dima-serve
  labels:
    app.kubernetes.io/name: dima-serve
spec:
  selector:
    matchLabels:
      app.kubernetes.io/name: dima-serve
  endpoints:
    - port: http
      path: /metrics
      # as deploy/prometheus/prometheus.yml: its recording rules and alerts assume a 5 s scrape
      interval: 5s
      scrapeTimeout: 3s  # must not exceed the interval (Prometheus' global default is 10 s)
