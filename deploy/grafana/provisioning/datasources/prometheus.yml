# Grafana provisioning: the Prometheus of deploy/prometheus/prometheus.yml as the default data source.
apiVersion: 1
datasources:
  - name: Prometheus
    type: prometheus
    uid: prometheus
    access: proxy
    url: http://localhost:9090
    isDefault: true
    jsonData:
      timeInterval: 5s  # the scrape interval: $__rate_interval is at least 4 of them
