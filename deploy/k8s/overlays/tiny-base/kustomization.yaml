# Tiny and Base (?model=base; Tiny stays the default): the base as it is, the service's own
# default models, in a namespace of its own.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: dima-tiny-base
resources:
  - ../../base
patches:
  - target:
      kind: Deployment
      name: dima-serve
    patch: |-
      - op: test
        path: /spec/template/spec/containers/0/env/0/name
        value: DIMA_MODELS
      - op: replace  # stated, not inherited: the base's value may change without this overlay's meaning changing
        path: /spec/template/spec/containers/0/env/0/value
        value: '["tiny","base"]'
