apiVersion: apps/v1
kind: Deployment
metadata:
  name: dima-serve
  labels:
    app.kubernetes.io/name: dima-serve
spec:
  # no `replicas`: the HPA owns the count, and an apply would otherwise reset it
  revisionHistoryLimit: 5
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxSurge: 1
      maxUnavailable: 0  # a new pod loads and warms its models before an old one drains
  selector:
    matchLabels:
      app.kubernetes.io/name: dima-serve
  template:
    metadata:
      labels:
        app.kubernetes.io/name: dima-serve
    spec:
      automountServiceAccountToken: false  # it never calls the Kubernetes API
      # service links inject DIMA_SERVE_PORT=tcp://... and the like: the settings' own DIMA_ prefix
      enableServiceLinks: false
      # preStop (5 s) + the drain (DIMA_DRAIN_GRACE_S, 10 s) + uvicorn's exit, with room to spare:
      # past this the kubelet kills the requests still in flight
      terminationGracePeriodSeconds: 20
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001  # the Dockerfile's user
        runAsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      topologySpreadConstraints:
        - maxSkew: 1
          topologyKey: kubernetes.io/hostname
          whenUnsatisfiable: ScheduleAnyway
          labelSelector:
            matchLabels:
              app.kubernetes.io/name: dima-serve
      containers:
        - name: dima-serve
          image: dima-serve  # the tag: kustomization.yaml's images
          imagePullPolicy: IfNotPresent
          ports:
            - name: http
              containerPort: 8000
          env:
            # first, by position: the overlays replace env/0 (their patch checks the name first)
            - name: DIMA_MODELS
              value: '["tiny","base"]'
            - name: DIMA_PORT
              value: "8000"
            - name: DIMA_DRAIN_GRACE_S
              value: "10"  # the settings' default, stated here beside terminationGracePeriodSeconds
            # one ONNX Runtime thread and one decode thread per CPU of the request, as on the 2-core
            # machine every figure below was measured on
            - name: DIMA_ORT_THREADS
              value: "2"
            - name: DIMA_DECODE_THREADS
              value: "2"
          # Sized from measurements on 2 cores (re-measure on the target nodes):
          # - CPU 2: the threads above; the load tests (docs/service.md) saturate 2 cores at about
          #   20 frames/s (Tiny) and 17 (Base), on decoding the camera JPEGs.
          # - memory: resident set after the warm-up plus DIMA_MAX_HELD_MB (256 MB of request
          #   bodies in flight, the most admission holds at once). Tiny alone: 233.7 MB steady over a
          #   30-minute soak, 287 MB at the peak of a V2 flood (docs/service.md) -> 512Mi
          #   (overlays/tiny). Tiny and Base: 381 MiB after the warm-up (VmRSS of `dima-serve
          #   --models '["tiny","base"]'` once ready, 2 ONNX Runtime threads; measured for this
          #   manifest, idle, not under load: to be re-measured) -> 768Mi.
          # requests = limits: Guaranteed QoS, so the CPU manager's static policy can pin the cores
          # and the pod is the last evicted under memory pressure
          resources:
            requests:
              cpu: "2"
              memory: 768Mi
            limits:
              cpu: "2"
              memory: 768Mi
          # the port opens only once the models are loaded and warmed (the app's lifespan): 4-7 s
          # here; up to 120 s before liveness takes over, for a slow node or a cold image cache
          startupProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 2
            timeoutSeconds: 2
            failureThreshold: 60
          livenessProbe:
            httpGet:
              path: /healthz  # the process is up (answered on the event loop, not behind the load)
              port: http
            periodSeconds: 10
            timeoutSeconds: 2
            failureThreshold: 3
          readinessProbe:
            httpGet:
              path: /readyz  # models loaded and warmed; 503 from the first moment of a drain
              port: http
            periodSeconds: 2
            timeoutSeconds: 2
            failureThreshold: 1
          lifecycle:
            preStop:
              # Kubernetes takes a terminating pod out of the endpoints while the kubelet stops
              # it; the wait lets ingress-nginx and kube-proxy see that before SIGTERM starts the
              # service's drain (503 `draining` to anything new, in-flight requests finish)
              exec:
                command: ["sleep", "5"]
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            # a writable temp dir for what a library may ask of tempfile; the service itself
            # writes nothing at runtime (multipart parts are slices of the body in memory;
            # traced: loading, warm-up, /plan, /metrics, the drain), given the image's ENV:
            # PYTHONDONTWRITEBYTECODE, and ORT_DISABLE_TELEMETRY, without which ONNX Runtime
            # tries ~/.cache/Microsoft
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: tmp
          emptyDir:
            sizeLimit: 512Mi  # twice DIMA_MAX_HELD_MB: only request bodies in flight land here
