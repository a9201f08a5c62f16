# Scales on frames planned per second per pod, the custom metric prometheus-adapter derives from
# the service's dima_frames_total counter (deploy/k8s/prometheus-adapter/values.yaml).
# Target: 6 frames/s per pod. Measured (docs/ask.md, Tiny on 2 cores, camera JPEGs, open loop):
# /plan at 6 frames/s p50 74 ms, p99 97 ms, inside Tiny's 100 ms p99 budget; at 14.4/s
# (docs/service.md) p99 was 241 ms. Those runs shared the 2 cores with their load generator, so a
# pod with 2 cores of its own has headroom at 6/s: re-measure on the target nodes and raise it.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: dima-serve
  labels:
    app.kubernetes.io/name: dima-serve
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: dima-serve
  minReplicas: 2  # one pod may drain or be evicted (the PDB) while another serves
  maxReplicas: 10
  metrics:
    - type: Pods
      pods:
        metric:
          name: dima_pod_frames_per_second
        target:
          type: AverageValue
          averageValue: "6"
  behavior:
    scaleDown:
      # each pod removed forgets its streams and moves a share of the X-Stream-Id hash ring:
      # shrink slowly, one pod a minute, after 5 minutes of lower load
      stabilizationWindowSeconds: 300
      policies:
        - type: Pods
          value: 1
          periodSeconds: 60
