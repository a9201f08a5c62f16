# For clusters on KServe, instead of base/ and an overlay: the same image as a custom predictor.
# It needs no KServe runtime: the service itself speaks the V2 / Open Inference Protocol
# (/v2/health/live, /v2/health/ready, /v2/models/{tiny,base}/infer), so tritonclient and KServe's
# own clients reach it through KServe's ingress. /plan, /ask and /metrics are served beside it.
apiVersion: serving.kserve.io/v1beta1
kind: InferenceService
metadata:
  name: dima-serve
  labels:
    app.kubernetes.io/name: dima-serve
  annotations:
    # a plain Deployment, Service and HPA, no Knative: no scale to zero (loading and warming the
    # models takes seconds, and the streams' state lives in the pods)
    serving.kserve.io/deploymentMode: RawDeployment
    serving.kserve.io/autoscalerClass: hpa
    # where Prometheus finds the metrics (KServe's annotations; scraping itself is your Prometheus')
    serving.kserve.io/enable-prometheus-scraping: "true"
    prometheus.kserve.io/port: "8080"
    prometheus.kserve.io/path: /metrics
spec:
  predictor:
    minReplicas: 2
    maxReplicas: 10
    # KServe's HPA scales on CPU; the frames-per-second HPA of base/ needs prometheus-adapter
    scaleMetric: cpu
    scaleTarget: 70
    automountServiceAccountToken: false
    enableServiceLinks: false
    terminationGracePeriodSeconds: 20  # preStop 5 s + DIMA_DRAIN_GRACE_S 10 s + exit (as base/)
    securityContext:
      runAsNonRoot: true
      runAsUser: 10001
      runAsGroup: 10001
      seccompProfile:
        type: RuntimeDefault
    containers:
      - name: kserve-container  # the name KServe gives its predictor container
        image: dima-serve:latest
        imagePullPolicy: IfNotPresent
        ports:
          - containerPort: 8080  # KServe's port for a custom predictor
            protocol: TCP
        env:
          - name: DIMA_PORT
            value: "8080"
          - name: DIMA_MODELS
            value: '["tiny","base"]'
          - name: DIMA_DRAIN_GRACE_S
            value: "10"
          - name: DIMA_ORT_THREADS
            value: "2"
          - name: DIMA_DECODE_THREADS
            value: "2"
        resources:  # as base/ (its deployment.yaml says where the figures come from)
          requests:
            cpu: "2"
            memory: 768Mi
          limits:
            cpu: "2"
            memory: 768Mi
        startupProbe:
          httpGet:
            path: /v2/health/live
            port: 8080
          periodSeconds: 2
          timeoutSeconds: 2
          failureThreshold: 60
        livenessProbe:
          httpGet:
            path: /v2/health/live
            port: 8080
          periodSeconds: 10
          timeoutSeconds: 2
          failureThreshold: 3
        readinessProbe:
          httpGet:
            path: /v2/health/ready  # as /readyz: 503 until warmed and from the start of a drain
            port: 8080
          periodSeconds: 2
          timeoutSeconds: 2
          failureThreshold: 1
        lifecycle:
          preStop:
            exec:
              command: ["sleep", "5"]
        securityContext:
          allowPrivilegeEscalation: false
          readOnlyRootFilesystem: true
          capabilities:
            drop: ["ALL"]
        volumeMounts:
          - name: tmp  # a writable temp dir (base/deployment.yaml says why)
            mountPath: /tmp
    volumes:
      - name: tmp
        emptyDir:
          sizeLimit: 512Mi
