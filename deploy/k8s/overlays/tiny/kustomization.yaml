# Tiny alone: the fast planner, in less memory than the base's Tiny and Base.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: dima-tiny
resources:
  - ../../base
patches:
  - target:
      kind: Deployment
      name: dima-serve
    patch: |-
      - op: test  # fails the build if the base's env order moved
        path: /spec/template/spec/containers/0/env/0/name
        value: DIMA_MODELS
      - op: replace
        path: /spec/template/spec/containers/0/env/0/value
        value: '["tiny"]'
      # Tiny's 233.7 MB steady RSS (docs/service.md, 30-minute soak) + 256 MB of bodies in flight
      - op: replace
        path: /spec/template/spec/containers/0/resources/requests/memory
        value: 512Mi
      - op: replace
        path: /spec/template/spec/containers/0/resources/limits/memory
        value: 512Mi
