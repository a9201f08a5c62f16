# Recording rules: per (model, mode) latency quantiles, FPS, request and error rates over 1 m, the
# names the dashboard and the alerts read. Naming: level:metric:operation (Prometheus convention).
#
# Request latency leaves out 4xx answers: client refusals (bad image, missing camera...) return
# in microseconds and would drag the quantiles down; 5xx stay in, a 504 is a latency failure.
# model!="" drops requests refused before the model was known (a bad query string).
groups:
  - name: dima-recording
    rules:
      - record: dima:request_duration_seconds:p50_1m
        expr: >-
          histogram_quantile(0.50, sum by (le, model, mode)
          (rate(dima_request_duration_seconds_bucket{endpoint="/plan", model!="", code!~"4.."}[1m])))
      - record: dima:request_duration_seconds:p95_1m
        expr: >-
          histogram_quantile(0.95, sum by (le, model, mode)
          (rate(dima_request_duration_seconds_bucket{endpoint="/plan", model!="", code!~"4.."}[1m])))
      - record: dima:request_duration_seconds:p99_1m
        expr: >-
          histogram_quantile(0.99, sum by (le, model, mode)
          (rate(dima_request_duration_seconds_bucket{endpoint="/plan", model!="", code!~"4.."}[1m])))

      - record: dima:inference_duration_seconds:p50_1m
        expr: histogram_quantile(0.50, sum by (le, model, mode) (rate(dima_inference_duration_seconds_bucket[1m])))
      - record: dima:inference_duration_seconds:p95_1m
        expr: histogram_quantile(0.95, sum by (le, model, mode) (rate(dima_inference_duration_seconds_bucket[1m])))
      - record: dima:inference_duration_seconds:p99_1m
        expr: histogram_quantile(0.99, sum by (le, model, mode) (rate(dima_inference_duration_seconds_bucket[1m])))

      # Queue and decode time: where a request's latency goes when it is not the model.
      - record: dima:queue_duration_seconds:p95_1m
        expr: histogram_quantile(0.95, sum by (le, model, mode) (rate(dima_queue_duration_seconds_bucket[1m])))
      - record: dima:decode_duration_seconds:p95_1m
        expr: histogram_quantile(0.95, sum by (le, model) (rate(dima_decode_duration_seconds_bucket[1m])))
      - record: dima:batch_size:mean_1m
        expr: >-
          sum by (model, mode) (rate(dima_batch_size_sum[1m]))
          / sum by (model, mode) (rate(dima_batch_size_count[1m]))

      - record: dima:frames:rate1m
        expr: sum by (model, mode) (rate(dima_frames_total[1m]))
      - record: dima:requests:rate1m
        expr: sum by (model, mode) (rate(dima_request_duration_seconds_count{endpoint="/plan", model!=""}[1m]))
      # Server-side errors (500, 503 queue full, 504 deadline) over the /plan requests the server took on:
      # 4xx stay out of the denominator, or a client sending bad frames would hide real failures.
      # The `or ... * 0` gives 0, not no series, while a model has had no 5xx (no code="5xx" series yet).
      - record: dima:request_errors:ratio_1m
        expr: >-
          (
            sum by (model, mode) (rate(dima_request_duration_seconds_count{endpoint="/plan", model!="", code=~"5.."}[1m]))
            or sum by (model, mode) (rate(dima_request_duration_seconds_count{endpoint="/plan", model!="", code!~"4.."}[1m])) * 0
          )
          / sum by (model, mode) (rate(dima_request_duration_seconds_count{endpoint="/plan", model!="", code!~"4.."}[1m]))
      - record: dima:request_failures:rate1m
        expr: sum by (endpoint, reason) (rate(dima_request_failures_total[1m]))

      # The p99 latency budget of each model, as series, so one alert compares each model with its
      # own budget (label-matched). A model served without a line here raises
      # DimaModelWithoutLatencyBudget.
      - record: dima:request_duration_seconds:p99_budget
        expr: vector(0.1)
        labels:
          model: tiny
      - record: dima:request_duration_seconds:p99_budget
        expr: vector(0.4)
        labels:
          model: base
      # DiMA-Tiny: its vision planner is Tiny's graph; its dual mode may cost up to twice as much
      - record: dima:request_duration_seconds:p99_budget
        expr: vector(0.2)
        labels:
          model: dima_tiny
      # DiMA-Base: Base's graph, and the same allowance for its dual mode where it is built
      - record: dima:request_duration_seconds:p99_budget
        expr: vector(0.8)
        labels:
          model: dima_base

      # /ask and /v1/chat/completions (the MLLM, with --ask true): what LLM servers chart.
      - record: dima:ask_time_to_first_token_seconds:p50_1m
        expr: histogram_quantile(0.50, sum by (le, model) (rate(dima_ask_time_to_first_token_seconds_bucket[1m])))
      - record: dima:ask_time_to_first_token_seconds:p95_1m
        expr: histogram_quantile(0.95, sum by (le, model) (rate(dima_ask_time_to_first_token_seconds_bucket[1m])))
      - record: dima:ask_time_to_first_token_seconds:p99_1m
        expr: histogram_quantile(0.99, sum by (le, model) (rate(dima_ask_time_to_first_token_seconds_bucket[1m])))
      - record: dima:ask_time_per_output_token_seconds:p50_1m
        expr: histogram_quantile(0.50, sum by (le, model) (rate(dima_ask_time_per_output_token_seconds_bucket[1m])))
      - record: dima:ask_time_per_output_token_seconds:p95_1m
        expr: histogram_quantile(0.95, sum by (le, model) (rate(dima_ask_time_per_output_token_seconds_bucket[1m])))
      - record: dima:ask_e2e_request_latency_seconds:p95_1m
        expr: histogram_quantile(0.95, sum by (le, model) (rate(dima_ask_e2e_request_latency_seconds_bucket[1m])))
      - record: dima:ask_generation_tokens:rate1m
        expr: sum by (model) (rate(dima_ask_generation_tokens_total[1m]))
