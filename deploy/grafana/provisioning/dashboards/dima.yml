# Grafana provisioning: loads the dashboards under /var/lib/grafana/dashboards (mount dima.json there).
apiVersion: 1
providers:
  - name: dima
    type: file
    folder: DiMA
    allowUiUpdates: false
    options:
      path: /var/lib/grafana/dashboards
