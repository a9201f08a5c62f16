# Voluntary disruptions (node drains, upgrades) take one pod at a time: each pod keeps its
# streams' previous BEV, so losing several at once replans many streams from scratch.
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: dima-serve
  labels:
    app.kubernetes.io/name: dima-serve
spec:
  maxUnavailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: dima-serve
  # a pod that never turned ready (a model that does not load) must not block a node drain
  unhealthyPodEvictionPolicy: AlwaysAllow
