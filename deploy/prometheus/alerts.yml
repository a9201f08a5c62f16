# Alerts on the recording rules of recording.yml. severity: critical pages, warning tickets.
groups:
  - name: dima-alerts
    rules:
      - alert: DimaTargetDown
        expr: up{job="dima"} == 0
        for: 1m
        labels:
          severity: critical
        annotations:
          summary: "DiMA-serve {{ $labels.instance }} is down"
          description: "Prometheus has not scraped /metrics of {{ $labels.instance }} for over 1 minute."

      # Prometheus lost the target itself (service discovery, a config change): up{} is gone.
      - alert: DimaTargetMissing
        expr: absent(up{job="dima"})
        for: 5m
        labels:
          severity: critical
        annotations:
          summary: "No DiMA-serve target is scraped"
          description: "There has been no up{job=\"dima\"} series for 5 minutes: check the scrape config."

      # dima_ready is 0 while a configured model is loading, warming or failed to load.
      - alert: DimaNotReady
        expr: dima_ready{job="dima"} == 0
        for: 5m
        labels:
          severity: critical
        annotations:
          summary: "DiMA-serve {{ $labels.instance }} is not ready"
          description: >-
            {{ $labels.instance }} is up but has not been ready for 5 minutes: a configured model is
            still loading or failed to load; /readyz returns 503 and says why.

      - alert: DimaRequestLatencyHigh
        expr: >-
          dima:request_duration_seconds:p99_1m
          > on (model) group_left () dima:request_duration_seconds:p99_budget
        for: 5m
        labels:
          severity: warning
        annotations:
          summary: "p99 /plan latency of {{ $labels.model }} ({{ $labels.mode }}) is over budget"
          description: >-
            p99 request latency of {{ $labels.model }} ({{ $labels.mode }}) is
            {{ $value | humanizeDuration }} over the last minute, above its budget of
            {{ with printf "dima:request_duration_seconds:p99_budget{model='%s'}" $labels.model | query }}{{ . | first | value | humanizeDuration }}{{ end }}.

      - alert: DimaModelWithoutLatencyBudget
        expr: count by (model) (dima_model_info) unless on (model) dima:request_duration_seconds:p99_budget
        for: 15m
        labels:
          severity: info
        annotations:
          summary: "Model {{ $labels.model }} has no p99 latency budget"
          description: "Add a dima:request_duration_seconds:p99_budget rule for {{ $labels.model }} in recording.yml."

      # Guarded by a minimum request rate so a single failure at night does not page.
      - alert: DimaErrorRatioHigh
        expr: dima:request_errors:ratio_1m > 0.05 and on (model, mode) dima:requests:rate1m > 0.1
        for: 2m
        labels:
          severity: critical
        annotations:
          summary: "{{ $labels.model }} ({{ $labels.mode }}) answers {{ $value | humanizePercentage }} 5xx"
          description: >-
            {{ $value | humanizePercentage }} of /plan requests to {{ $labels.model }} ({{ $labels.mode }})
            failed server-side (500, 503 queue full, 504 deadline) over the last minute; budget 5%.

      # Requests wait for a batch slot longer than the model takes to run them: the model is the
      # bottleneck (add replicas or raise max_batch). The 50 ms floor ignores the configured batch
      # delay, which alone can make queue time exceed a fast model's inference time.
      - alert: DimaQueueSaturated
        expr: >-
          dima:queue_duration_seconds:p95_1m > 0.05
          and dima:queue_duration_seconds:p95_1m > 2 * dima:inference_duration_seconds:p95_1m
        for: 5m
        labels:
          severity: warning
        annotations:
          summary: "{{ $labels.model }} ({{ $labels.mode }}) requests queue longer than they run"
          description: >-
            p95 queue time of {{ $labels.model }} ({{ $labels.mode }}) is {{ $value | humanizeDuration }},
            over twice its p95 inference time: the batcher is saturated.

      # The queue is close to its bound: the next burst will be refused with 503.
      - alert: DimaQueueNearlyFull
        expr: max by (job, instance, model) (dima_queue_depth / on (job, instance, model) dima_queue_capacity) > 0.8
        for: 1m
        labels:
          severity: warning
        annotations:
          summary: "{{ $labels.model }} queue on {{ $labels.instance }} is {{ $value | humanizePercentage }} full"
          description: "Requests waiting for a batch are above 80% of the queue size; add replicas or capacity."

      # The queue overflowed: requests were refused with 503.
      - alert: DimaQueueFull
        expr: sum by (endpoint) (rate(dima_request_failures_total{reason="queue_full"}[5m])) > 0
        for: 1m
        labels:
          severity: warning
        annotations:
          summary: "DiMA-serve refuses {{ $labels.endpoint }} requests with 503 queue_full"
          description: "{{ $value | humanize }} requests/s refused as queue_full over 5 minutes."

      # /ask answers start slowly: questions queue behind each other in the MLLM's pool, or /plan
      # load leaves it no core. 1 s is ten times the shipped MLLM's unloaded first token.
      - alert: DimaAskTimeToFirstTokenHigh
        expr: dima:ask_time_to_first_token_seconds:p95_1m > 1
        for: 5m
        labels:
          severity: warning
        annotations:
          summary: "/ask time to first token of {{ $labels.model }} is over 1 s (p95)"
          description: >-
            p95 time to first token of {{ $labels.model }} is {{ $value | humanizeDuration }}: raise
            ask_threads where cores are free, lower ask_queue so excess questions get 503 at once, or
            add replicas.
