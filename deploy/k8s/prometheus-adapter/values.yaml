# prometheus-adapter (Helm chart prometheus-community/prometheus-adapter): serves the per-pod
# custom metric that base/hpa.yaml scales on, from what the ServiceMonitor scrapes.
#   helm install prometheus-adapter prometheus-community/prometheus-adapter -n monitoring \
#     -f deploy/k8s/prometheus-adapter/values.yaml
# `rules.custom` is the adapter's own config format (its --config file's `rules:`).
prometheus:
  url: http://prometheus-operated.monitoring.svc  # yours: the Prometheus the ServiceMonitor feeds
  port: 9090
rules:
  default: false  # only these: the chart's defaults would list every series of the cluster
  custom:
    # frames planned per second by a pod, all models and modes together: the HPA's metric
    - seriesQuery: 'dima_frames_total{namespace!="",pod!=""}'
      resources:
        overrides:
          namespace: {resource: namespace}
          pod: {resource: pod}
      name:
        matches: "^dima_frames_total$"
        as: dima_pod_frames_per_second
      # 1 minute of 5 s scrapes: steady enough for the HPA's 15 s loop
      metricsQuery: 'sum(rate(<<.Series>>{<<.LabelMatchers>>}[1m])) by (<<.GroupBy>>)'
    # requests being served by a pod, all endpoints together (the probes and /metrics are not
    # counted): an alternative to scale on, in hpa.yaml's metric name
    - seriesQuery: 'dima_requests_in_flight{namespace!="",pod!=""}'
      resources:
        overrides:
          namespace: {resource: namespace}
          pod: {resource: pod}
      name:
        matches: "^dima_requests_in_flight$"
        as: dima_pod_requests_in_flight
      metricsQuery: 'sum(<<.Series>>{<<.LabelMatchers>>}) by (<<.GroupBy>>)'
