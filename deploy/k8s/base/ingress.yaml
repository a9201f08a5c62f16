# ingress-nginx. A stream's previous BEV lives in the pod that planned its last frame, so the
# balancer hashes on X-Stream-Id (consistent hashing: a stream stays on its pod while the pods
# stay). Send the header on every request: ingress-nginx hashes a missing header as the empty
# string, so every request without one lands on the same pod.
apiVersion: networking.k8s.io/v1
kind: Ingress
metadata:
  name: dima-serve
  labels:
    app.kubernetes.io/name: dima-serve
  annotations:
    nginx.ingress.kubernetes.io/upstream-hash-by: "$http_x_stream_id"
    # the service's own limit (DIMA_MAX_BODY_MB, 32) answers 413 with a reason; ingress-nginx's
    # default of 1m would refuse a V2 batch before it got there
    nginx.ingress.kubernetes.io/proxy-body-size: "32m"
spec:
  ingressClassName: nginx
  rules:
    - host: dima.example.com  # yours
      http:
        # the API only: /metrics (no API key) and the probes stay inside the cluster
        paths:
          - path: /plan
            pathType: Prefix
            backend:
              service:
                name: dima-serve
                port:
                  name: http
          - path: /ask
            pathType: Prefix
            backend:
              service:
                name: dima-serve
                port:
                  name: http
          - path: /v1  # /v1/models, /v1/chat/completions
            pathType: Prefix
            backend:
              service:
                name: dima-serve
                port:
                  name: http
          - path: /v2  # KServe V2 / Open Inference Protocol
            pathType: Prefix
            backend:
              service:
                name: dima-serve
                port:
                  name: http
