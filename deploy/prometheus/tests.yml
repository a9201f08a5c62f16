# `promtool test rules deploy/prometheus/tests.yml`: synthetic series, the rules' values and alerts.
rule_files:
  - recording.yml
  - alerts.yml

evaluation_interval: 15s

tests:
  - interval: 15s
    input_series:
      # tiny: 10 requests per 15 s in (0.15 s, 0.2 s], and 100 fast 422s that must not count.
      - series: 'dima_request_duration_seconds_bucket{endpoint="/plan",model="tiny",mode="vision",code="200",le="0.15"}'
        values: "0x100"
      - series: 'dima_request_duration_seconds_bucket{endpoint="/plan",model="tiny",mode="vision",code="200",le="0.2"}'
        values: "0+10x100"
      - series: 'dima_request_duration_seconds_bucket{endpoint="/plan",model="tiny",mode="vision",code="200",le="0.3"}'
        values: "0+10x100"
      - series: 'dima_request_duration_seconds_bucket{endpoint="/plan",model="tiny",mode="vision",code="200",le="+Inf"}'
        values: "0+10x100"
      - series: 'dima_request_duration_seconds_bucket{endpoint="/plan",model="tiny",mode="vision",code="422",le="0.15"}'
        values: "0+100x100"
      - series: 'dima_request_duration_seconds_bucket{endpoint="/plan",model="tiny",mode="vision",code="422",le="0.2"}'
        values: "0+100x100"
      - series: 'dima_request_duration_seconds_bucket{endpoint="/plan",model="tiny",mode="vision",code="422",le="0.3"}'
        values: "0+100x100"
      - series: 'dima_request_duration_seconds_bucket{endpoint="/plan",model="tiny",mode="vision",code="422",le="+Inf"}'
        values: "0+100x100"
      # base: 10 requests per 15 s in (0.2 s, 0.3 s]: p99 0.299 s, inside its 0.4 s budget.
      - series: 'dima_request_duration_seconds_bucket{endpoint="/plan",model="base",mode="vision",code="200",le="0.15"}'
        values: "0x100"
      - series: 'dima_request_duration_seconds_bucket{endpoint="/plan",model="base",mode="vision",code="200",le="0.2"}'
        values: "0x100"
      - series: 'dima_request_duration_seconds_bucket{endpoint="/plan",model="base",mode="vision",code="200",le="0.3"}'
        values: "0+10x100"
      - series: 'dima_request_duration_seconds_bucket{endpoint="/plan",model="base",mode="vision",code="200",le="+Inf"}'
        values: "0+10x100"
      # tiny: 2 of 20 accepted requests fail with 503 (10%); the 422s stay out of the ratio.
      - series: 'dima_request_duration_seconds_count{endpoint="/plan",model="tiny",mode="vision",code="200"}'
        values: "0+18x100"
      - series: 'dima_request_duration_seconds_count{endpoint="/plan",model="tiny",mode="vision",code="503"}'
        values: "0+2x100"
      - series: 'dima_request_duration_seconds_count{endpoint="/plan",model="tiny",mode="vision",code="422"}'
        values: "0+100x100"
      - series: 'dima_request_duration_seconds_count{endpoint="/plan",model="base",mode="vision",code="200"}'
        values: "0+10x100"
      - series: 'dima_frames_total{model="tiny",mode="vision"}'
        values: "0+18x100"
      # tiny waits in (50 ms, 100 ms] for a batch that runs in (7.5 ms, 10 ms]: saturated.
      - series: 'dima_queue_duration_seconds_bucket{model="tiny",mode="vision",le="0.05"}'
        values: "0x100"
      - series: 'dima_queue_duration_seconds_bucket{model="tiny",mode="vision",le="0.1"}'
        values: "0+10x100"
      - series: 'dima_queue_duration_seconds_bucket{model="tiny",mode="vision",le="+Inf"}'
        values: "0+10x100"
      - series: 'dima_inference_duration_seconds_bucket{model="tiny",mode="vision",le="0.0075"}'
        values: "0x100"
      - series: 'dima_inference_duration_seconds_bucket{model="tiny",mode="vision",le="0.01"}'
        values: "0+10x100"
      - series: 'dima_inference_duration_seconds_bucket{model="tiny",mode="vision",le="+Inf"}'
        values: "0+10x100"
      # a: scraped, then down from 30 s on. b: up, configured tiny and base, loaded only tiny.
      # c: serves "huge", which has no latency budget.
      - series: 'up{job="dima",instance="a:8000"}'
        values: "1 1 0x98"
      - series: 'up{job="dima",instance="b:8000"}'
        values: "1x100"
      - series: 'dima_ready{job="dima",instance="b:8000"}'
        values: "0x100"
      - series: 'dima_ready{job="dima",instance="c:8000"}'
        values: "1x100"
      - series: 'dima_queue_depth{job="dima",instance="c:8000",model="huge"}'
        values: "0 0 60x98"
      - series: 'dima_queue_capacity{job="dima",instance="c:8000",model="huge"}'
        values: "64x100"
      - series: 'dima_stream_states{job="dima",instance="b:8000",model="tiny"}'
        values: "0x100"
      - series: 'dima_stream_states{job="dima",instance="b:8000",model="base"}'
        values: "0x100"
      - series: 'dima_model_info{job="dima",instance="b:8000",model="tiny",version="1",sha256="ab"}'
        values: "1x100"
      - series: 'up{job="dima",instance="c:8000"}'
        values: "1x100"
      - series: 'dima_stream_states{job="dima",instance="c:8000",model="huge"}'
        values: "0x100"
      - series: 'dima_model_info{job="dima",instance="c:8000",model="huge",version="1",sha256="cd"}'
        values: "1x100"

    promql_expr_test:
      - expr: dima:request_duration_seconds:p99_1m
        eval_time: 5m
        exp_samples:
          - labels: 'dima:request_duration_seconds:p99_1m{model="tiny",mode="vision"}'
            value: 0.1995
          - labels: 'dima:request_duration_seconds:p99_1m{model="base",mode="vision"}'
            value: 0.299
      - expr: dima:request_duration_seconds:p50_1m
        eval_time: 5m
        exp_samples:
          - labels: 'dima:request_duration_seconds:p50_1m{model="tiny",mode="vision"}'
            value: 0.175
          - labels: 'dima:request_duration_seconds:p50_1m{model="base",mode="vision"}'
            value: 0.25
      - expr: dima:request_errors:ratio_1m
        eval_time: 5m
        exp_samples:
          - labels: 'dima:request_errors:ratio_1m{model="tiny",mode="vision"}'
            value: 0.1
          - labels: 'dima:request_errors:ratio_1m{model="base",mode="vision"}'
            value: 0
      - expr: dima:frames:rate1m
        eval_time: 5m
        exp_samples:
          - labels: 'dima:frames:rate1m{model="tiny",mode="vision"}'
            value: 1.2

    alert_rule_test:
      - alertname: DimaRequestLatencyHigh
        eval_time: 10m
        exp_alerts:  # tiny only: base is slower but inside its own budget
          - exp_labels:
              severity: warning
              model: tiny
              mode: vision
            exp_annotations:
              summary: "p99 /plan latency of tiny (vision) is over budget"
              description: >-
                p99 request latency of tiny (vision) is 199.5ms over the last minute, above its budget of 100ms.
      - alertname: DimaErrorRatioHigh
        eval_time: 1m  # pending, not yet firing
        exp_alerts: []
      - alertname: DimaErrorRatioHigh
        eval_time: 5m
        exp_alerts:
          - exp_labels:
              severity: critical
              model: tiny
              mode: vision
            exp_annotations:
              summary: "tiny (vision) answers 10% 5xx"
              description: >-
                10% of /plan requests to tiny (vision) failed server-side (500, 503 queue full,
                504 deadline) over the last minute; budget 5%.
      - alertname: DimaQueueSaturated
        eval_time: 10m
        exp_alerts:
          - exp_labels:
              severity: warning
              model: tiny
              mode: vision
            exp_annotations:
              summary: "tiny (vision) requests queue longer than they run"
              description: >-
                p95 queue time of tiny (vision) is 97.5ms, over twice its p95 inference time: the batcher
                is saturated.
      - alertname: DimaTargetDown
        eval_time: 5m
        exp_alerts:
          - exp_labels:
              severity: critical
              job: dima
              instance: "a:8000"
            exp_annotations:
              summary: "DiMA-serve a:8000 is down"
              description: "Prometheus has not scraped /metrics of a:8000 for over 1 minute."
      - alertname: DimaNotReady
        eval_time: 10m
        exp_alerts:
          - exp_labels:
              severity: critical
              job: dima
              instance: "b:8000"
            exp_annotations:
              summary: "DiMA-serve b:8000 is not ready"
              description: >-
                b:8000 is up but has not been ready for 5 minutes: a configured model is
                still loading or failed to load; /readyz returns 503 and says why.
      - alertname: DimaQueueNearlyFull
        eval_time: 10m
        exp_alerts:
          - exp_labels:
              severity: warning
              job: dima
              instance: "c:8000"
              model: huge
            exp_annotations:
              summary: "huge queue on c:8000 is 93.75% full"
              description: "Requests waiting for a batch are above 80% of the queue size; add replicas or capacity."
      - alertname: DimaModelWithoutLatencyBudget
        eval_time: 20m
        exp_alerts:
          - exp_labels:
              severity: info
              model: huge
            exp_annotations:
              summary: "Model huge has no p99 latency budget"
              description: "Add a dima:request_duration_seconds:p99_budget rule for huge in recording.yml."

  # No target at all.
  - interval: 15s
    input_series:
      - series: 'dima_frames_total{model="tiny",mode="vision"}'
        values: "0+1x40"
    alert_rule_test:
      - alertname: DimaTargetMissing
        eval_time: 6m
        exp_alerts:
          - exp_labels:
              severity: critical
              job: dima  # absent() keeps the equality matchers of its argument
            exp_annotations:
              summary: "No DiMA-serve target is scraped"
              description: 'There has been no up{job="dima"} series for 5 minutes: check the scrape config.'

  # /ask: mllm_tiny's first tokens come in (1 s, 2 s]: p95 1.95 s, over the 1 s bound.
  - interval: 15s
    input_series:
      - series: 'dima_ask_time_to_first_token_seconds_bucket{model="mllm_tiny",le="1"}'
        values: "0x40"
      - series: 'dima_ask_time_to_first_token_seconds_bucket{model="mllm_tiny",le="2"}'
        values: "0+4x40"
      - series: 'dima_ask_time_to_first_token_seconds_bucket{model="mllm_tiny",le="+Inf"}'
        values: "0+4x40"
    alert_rule_test:
      - alertname: DimaAskTimeToFirstTokenHigh
        eval_time: 4m
        exp_alerts: []  # not yet 5 minutes
      - alertname: DimaAskTimeToFirstTokenHigh
        eval_time: 7m
        exp_alerts:
          - exp_labels:
              severity: warning
              model: mllm_tiny
            exp_annotations:
              summary: "/ask time to first token of mllm_tiny is over 1 s (p95)"
              description: >-
                p95 time to first token of mllm_tiny is 1.95s: raise ask_threads where cores are free,
                lower ask_queue so excess questions get 503 at once, or add replicas.
