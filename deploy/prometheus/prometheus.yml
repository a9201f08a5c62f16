# Prometheus for DiMA-serve: `prometheus --config.file=deploy/prometheus/prometheus.yml` from the
# repository root (rule_files are relative to this file). Checked by `promtool check config`.
global:
  scrape_interval: 5s
  # The rule groups set no interval of their own, so they run at this one; the integration test
  # loads the same rule files with 1 s.
  evaluation_interval: 15s

rule_files:
  - recording.yml
  - alerts.yml

scrape_configs:
  - job_name: dima
    scrape_interval: 5s
    metrics_path: /metrics
    static_configs:
      - targets: ["localhost:8000"]
