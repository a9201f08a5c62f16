# The service on the settings' default models, Tiny and Base (`make serve` adds DiMA-Tiny). The overlays pick the
# models (overlays/tiny, overlays/tiny-base); README.md says what each piece is for.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - deployment.yaml
  - service.yaml
  - ingress.yaml
  - hpa.yaml
  - pdb.yaml
  - servicemonitor.yaml  # needs the Prometheus Operator's CRDs: drop this line on a cluster without them
images:
  - name: dima-serve  # the Dockerfile's image; `kustomize edit set image dima-serve=REGISTRY/dima-serve:TAG`
    newTag: latest
