"""deploy/k8s, the image and its lock, offline: the base and both overlays are built (kustomize
where it is installed, else deploy/k8s/render.py, and the two must agree), every core kind is
checked against Kubernetes' own schemas (kubernetes-validate, strict), and what the custom
resources and the manifests must say about the service is read from the service itself:
its settings, routes, metrics and upload handling. The image's own checks: test_image.py."""

import copy
import functools
import importlib.util
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import kubernetes_validate
import pytest
import yaml
from fastapi import FastAPI, Request
from fastapi.testclient import TestClient

from model.world.camera import CAMERAS
from service.app import create_app
from service.ask_metrics import AskMetrics
from service.metrics import ServiceMetrics
from service.routers import health
from service.routers.forms import read_multipart
from service.schemas import PlanMeta
from service.settings import Settings

ROOT = Path(__file__).resolve().parents[2]
K8S = ROOT / "deploy" / "k8s"
DOCKERFILE = ROOT / "Dockerfile"
LOCK = ROOT / "requirements" / "serve.lock"
# the oldest Kubernetes the manifests are meant for, and the newest kubernetes-validate knows
K8S_VERSIONS = ("1.30.0", "1.37.0")
VARIANTS = {"base": ["tiny", "base"], "overlays/tiny": ["tiny"], "overlays/tiny-base": ["tiny", "base"]}
CORE_KINDS = {"Deployment", "Service", "Ingress", "HorizontalPodAutoscaler", "PodDisruptionBudget"}
CRD_KINDS = {"ServiceMonitor"}  # no schema in kubernetes-validate: checked field by field below
# resident set once ready (warm-up at max_batch included), per served models; docs/service.md's
# 30-minute soak for Tiny, and VmRSS of `dima-serve --models '["tiny","base"]'` for both
MEASURED_RSS = {("tiny",): 233.7e6, ("tiny", "base"): 390_092 * 1024}
# KServe's fields of a predictor beside its pod spec (ComponentExtensionSpec)
KSERVE_EXTENSION = {"minReplicas", "maxReplicas", "scaleMetric", "scaleTarget", "containerConcurrency",
                    "timeout", "canaryTrafficPercent", "logger", "batcher"}  # fmt: skip

spec = importlib.util.spec_from_file_location("k8s_render", K8S / "render.py")
render = importlib.util.module_from_spec(spec)
spec.loader.exec_module(render)


def kustomize() -> list[str] | None:
    if shutil.which("kustomize"):
        return ["kustomize", "build"]
    if shutil.which("kubectl"):  # kubectl has kustomize built in
        return ["kubectl", "kustomize"]
    return None


def by_kind(objects: list[dict]) -> dict[str, dict]:
    kinds = [o["kind"] for o in objects]
    assert len(set(kinds)) == len(kinds), f"one object of each kind expected: {kinds}"
    return {o["kind"]: o for o in objects}


@functools.cache
def _built(variant: str) -> tuple[dict, ...]:
    cmd = kustomize()
    if cmd is None:
        return tuple(render.render(K8S / variant))
    run = subprocess.run([*cmd, str(K8S / variant)], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    return tuple(yaml.safe_load_all(run.stdout))


def built(variant: str) -> dict[str, dict]:
    """The variant's objects by kind, as kustomize builds them (a copy: tests may change it)."""
    return by_kind(copy.deepcopy(list(_built(variant))))


def kserve() -> dict:
    return yaml.safe_load((K8S / "kserve" / "inferenceservice.yaml").read_text())


def pod_specs() -> dict[str, dict]:
    """Every pod spec that runs the image: each variant's Deployment's, and KServe's predictor's."""
    pods = {v: built(v)["Deployment"]["spec"]["template"]["spec"] for v in VARIANTS}
    pods["kserve"] = kserve()["spec"]["predictor"]
    return pods


def image_env() -> dict[str, str]:
    """The Dockerfile's ENV: what a container starts with before the manifest's env."""
    (line,) = [x for x in re.sub(r"\\\n", " ", DOCKERFILE.read_text()).splitlines() if x.startswith("ENV ")]
    return dict(pair.split("=", 1) for pair in line.split()[1:])


def settings_of(container: dict, monkeypatch) -> Settings:
    """The settings the service builds in the container: the image's ENV, then the manifest's env."""
    for name in [n for n in os.environ if n.startswith("DIMA_")]:
        monkeypatch.delenv(name)
    env = image_env() | {var["name"]: var["value"] for var in container.get("env", [])}
    for name, value in env.items():
        if name.startswith("DIMA_"):
            # pydantic-settings ignores an unknown DIMA_ variable: a typo would be silently dropped
            assert name[5:].lower() in Settings.model_fields, name
            monkeypatch.setenv(name, value)
    return Settings()


@functools.cache
def served_paths() -> frozenset[str]:
    app = create_app(Settings())  # the lifespan never runs: no model is loaded
    return frozenset(app.openapi()["paths"]) | {r.path for r in health.router.routes}  # /metrics: unlisted


def exported_names() -> set[str]:
    """Sample names of every metric the service registers (as tests/deploy/test_promtool.py reads them)."""
    suffixes = {"counter": ("_total",), "histogram": ("_bucket", "_sum", "_count"), "gauge": ("",)}
    metrics = ServiceMetrics(dict, ["tiny"])
    AskMetrics(metrics.registry, "mllm_tiny", lambda: (0, 0))
    return {f.name + s for f in metrics.registry.collect() for s in suffixes[f.type]}


def prestop_sleep_s(container: dict) -> float:
    cmd = container["lifecycle"]["preStop"]["exec"]["command"]
    assert cmd[0] == "sleep" and len(cmd) == 2, cmd
    return float(cmd[1])


def selects(selector: dict, labels: dict) -> bool:
    return set(selector.get("matchLabels", selector).items()) <= set(labels.items())


# --- rendering and schemas ---------------------------------------------------------------------


@pytest.mark.skipif(kustomize() is None, reason="neither kustomize nor kubectl on PATH")
@pytest.mark.parametrize("variant", VARIANTS)
def test_kustomize_free_renderer_matches_kustomize(variant):
    ours = render.render(K8S / variant)
    theirs = list(_built(variant))
    key = lambda o: (o["kind"], o["metadata"]["name"])  # noqa: E731
    assert sorted(ours, key=key) == sorted(theirs, key=key)


def test_renderer_refuses_what_it_does_not_do(tmp_path):
    (tmp_path / "kustomization.yaml").write_text(yaml.safe_dump({"resources": [str(K8S / "base")],
                                                                 "namePrefix": "x-"}))  # fmt: skip
    with pytest.raises(render.RenderError, match="namePrefix"):
        render.render(tmp_path)
    # a JSON 6902 test op that does not hold fails the build, as in kustomize
    patch = "- op: test\n  path: /spec/template/spec/containers/0/env/0/name\n  value: DIMA_PORT\n"
    (tmp_path / "kustomization.yaml").write_text(yaml.safe_dump({"resources": [str(K8S / "base")],
        "patches": [{"target": {"kind": "Deployment", "name": "dima-serve"}, "patch": patch}]}))  # fmt: skip
    with pytest.raises(render.RenderError, match="test failed"):
        render.render(tmp_path)


@pytest.mark.parametrize("version", K8S_VERSIONS)
@pytest.mark.parametrize("variant", VARIANTS)
def test_core_kinds_pass_kubernetes_schemas(variant, version):
    validated, unknown = set(), set()
    for obj in built(variant).values():
        try:
            kubernetes_validate.validate(obj, version, strict=True)
            validated.add(obj["kind"])
        except kubernetes_validate.SchemaNotFoundError:
            unknown.add(obj["kind"])
    # a core kind with a mistyped apiVersion would land in `unknown` and go unchecked
    assert validated == CORE_KINDS and unknown == CRD_KINDS


def test_strict_validation_rejects_a_misspelled_field():
    deployment = built("base")["Deployment"]
    sc = deployment["spec"]["template"]["spec"]["containers"][0]["securityContext"]
    sc["readOnlyRootFileSystem"] = sc.pop("readOnlyRootFilesystem")
    with pytest.raises(kubernetes_validate.ValidationError, match="readOnlyRootFileSystem"):
        kubernetes_validate.validate(deployment, K8S_VERSIONS[-1], strict=True)


@pytest.mark.parametrize("version", K8S_VERSIONS)
def test_kserve_predictor_is_a_valid_pod_spec(version):
    predictor = kserve()["spec"]["predictor"]
    pod_spec = {k: v for k, v in predictor.items() if k not in KSERVE_EXTENSION}
    pod = {"apiVersion": "v1", "kind": "Pod", "metadata": {"name": "dima-serve"}, "spec": pod_spec}
    kubernetes_validate.validate(pod, version, strict=True)


# --- what the manifests say about the service --------------------------------------------------


@pytest.mark.parametrize("variant", VARIANTS)
def test_each_variant_serves_its_models(variant, monkeypatch):
    container = built(variant)["Deployment"]["spec"]["template"]["spec"]["containers"][0]
    s = settings_of(container, monkeypatch)
    assert s.models == VARIANTS[variant] and s.default_model in s.models
    assert all(f"COPY artifacts/{m}/manifest.json" in DOCKERFILE.read_text() for m in s.models)
    assert container["image"] == "dima-serve:latest"  # the base's images: entry


@pytest.mark.parametrize("where", [*VARIANTS, "kserve"])
def test_probes_and_port_are_the_services(where, monkeypatch):
    pod = pod_specs()[where]
    (container,) = pod["containers"]
    s = settings_of(container, monkeypatch)
    ports = {p.get("name"): p["containerPort"] for p in container["ports"]}
    assert s.port in ports.values() and s.host == "0.0.0.0"  # the kubelet probes the pod's IP
    paths = served_paths()
    live, ready = ("/v2/health/live", "/v2/health/ready") if where == "kserve" else ("/healthz", "/readyz")
    for probe, path in (("startupProbe", live), ("livenessProbe", live), ("readinessProbe", ready)):
        get = container[probe]["httpGet"]
        assert get["path"] == path and path in paths, probe
        assert ports.get(get["port"], get["port"]) == s.port, probe  # by name or by number


@pytest.mark.parametrize("where", [*VARIANTS, "kserve"])
def test_the_drain_fits_in_the_grace_period(where, monkeypatch):
    pod = pod_specs()[where]
    (container,) = pod["containers"]
    grace = pod["terminationGracePeriodSeconds"]
    sleep = prestop_sleep_s(container)
    # SIGTERM comes after preStop, then the service drains for at most drain_grace_s
    assert grace > sleep + settings_of(container, monkeypatch).drain_grace_s
    assert grace > sleep + Settings.model_fields["drain_grace_s"].default  # were the env var dropped
    assert 0 < sleep < grace / 2


@pytest.mark.parametrize("where", [*VARIANTS, "kserve"])
def test_runs_as_the_images_user_on_a_read_only_root(where):
    pod = pod_specs()[where]
    (container,) = pod["containers"]
    uid, gid = re.search(r"^USER (\d+):(\d+)$", DOCKERFILE.read_text(), re.M).groups()
    sc, psc = container["securityContext"], pod["securityContext"]
    assert psc["runAsNonRoot"] is True and (psc["runAsUser"], psc["runAsGroup"]) == (int(uid), int(gid))
    assert sc["readOnlyRootFilesystem"] is True and sc["allowPrivilegeEscalation"] is False
    assert sc["capabilities"]["drop"] == ["ALL"]
    assert pod["automountServiceAccountToken"] is False and pod["enableServiceLinks"] is False
    # the one writable place: the temp dir Python picks when TMPDIR is unset, from an emptyDir
    assert "TMPDIR" not in {e["name"] for e in container.get("env", [])}
    (mount,) = container["volumeMounts"]
    (volume,) = [v for v in pod["volumes"] if v["name"] == mount["name"]]
    assert mount["mountPath"] == "/tmp" and not mount.get("readOnly") and "emptyDir" in volume


def test_uploads_of_any_admitted_size_need_no_temp_dir(tmp_path, monkeypatch):
    """The multipart reader slices parts from the body the intake holds in memory (bounded by
    ``max_body_mb``), so unlike Starlette's spooled uploads a large part needs no temp file: on a
    read-only root with no temp dir, 2 MB parts are read whole."""
    app = FastAPI()

    @app.post("/plan")
    async def plan(request: Request) -> dict:
        _, frames = await read_multipart(request, PlanMeta)
        return {"bytes": sum(map(len, frames.values()))}

    def post(part_bytes: int):
        files = {cam: (f"{cam}.jpg", b"\xff" * part_bytes, "image/jpeg") for cam in CAMERAS}
        with TestClient(app, raise_server_exceptions=False) as client:
            return client.post("/plan", data={"meta": '{"command": "straight"}'}, files=files)

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "read-only-root"))  # does not exist
    assert post(100_000).json() == {"bytes": 100_000 * len(CAMERAS)}
    assert post(2_000_000).json() == {"bytes": 2_000_000 * len(CAMERAS)}


def test_loading_and_planning_write_nothing_with_the_images_env(tmp_path):
    """The rest of the read-only root: with the image's ENV, loading and running a model writes
    nothing to HOME or the temp dir (ONNX Runtime keeps telemetry under ~/.cache without
    ORT_DISABLE_TELEMETRY)."""
    home, tmp = tmp_path / "home", tmp_path / "tmp"
    home.mkdir(), tmp.mkdir()
    env = {k: v for k, v in image_env().items() if not k.startswith("DIMA_")}
    env |= {"PATH": os.environ["PATH"], "HOME": str(home), "TMPDIR": str(tmp), "OMP_NUM_THREADS": "1"}
    code = "from service.models import load_model; load_model('artifacts', 'tiny', 1).warmup(1)"
    run = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, timeout=120
    )
    assert run.returncode == 0, run.stderr
    assert list(home.rglob("*")) == [] and list(tmp.rglob("*")) == []


@pytest.mark.parametrize("variant", VARIANTS)
def test_resources_cover_the_measured_memory(variant, monkeypatch):
    container = built(variant)["Deployment"]["spec"]["template"]["spec"]["containers"][0]
    s = settings_of(container, monkeypatch)
    res = container["resources"]
    assert res["requests"] == res["limits"]  # Guaranteed QoS
    assert res["limits"]["cpu"] == str(s.ort_threads) == str(s.decode_threads)
    limit = res["limits"]["memory"]
    assert limit.endswith("Mi")
    # the resident set once warmed, plus the request bodies admission may hold at once
    assert int(limit[:-2]) * 2**20 > MEASURED_RSS[tuple(s.models)] + s.max_held_mb * 1e6
    (tmp,) = [
        v for v in built(variant)["Deployment"]["spec"]["template"]["spec"]["volumes"] if v["name"] == "tmp"
    ]
    assert int(tmp["emptyDir"]["sizeLimit"][:-2]) * 2**20 >= s.max_held_mb * 1e6


@pytest.mark.parametrize("variant", VARIANTS)
def test_selectors_find_the_pods_and_the_service(variant):
    k = built(variant)
    deployment, service, pdb, monitor = (k[x] for x in ("Deployment", "Service", "PodDisruptionBudget",
                                                          "ServiceMonitor"))  # fmt: skip
    pod_labels = deployment["spec"]["template"]["metadata"]["labels"]
    assert selects(deployment["spec"]["selector"], pod_labels)
    assert selects(service["spec"]["selector"], pod_labels)
    assert selects(pdb["spec"]["selector"], pod_labels)
    assert selects(monitor["spec"]["selector"], service["metadata"]["labels"])
    namespaces = {o["metadata"].get("namespace") for o in k.values()}
    assert len(namespaces) == 1  # the ServiceMonitor selects in its own namespace only
    # the Service's port goes to the container's, and the ServiceMonitor scrapes it for /metrics
    (port,) = service["spec"]["ports"]
    container = deployment["spec"]["template"]["spec"]["containers"][0]
    assert port["targetPort"] in {p["name"] for p in container["ports"]}
    (endpoint,) = monitor["spec"]["endpoints"]
    assert endpoint["port"] == port["name"] and endpoint["path"] == "/metrics"
    assert "/metrics" in served_paths()
    prometheus = yaml.safe_load((ROOT / "deploy" / "prometheus" / "prometheus.yml").read_text())
    (job,) = [j for j in prometheus["scrape_configs"] if j["job_name"] == "dima"]
    assert endpoint["interval"] == job["scrape_interval"]  # what the recording rules assume
    seconds = lambda d: float(d.rstrip("s"))  # noqa: E731
    assert seconds(endpoint["scrapeTimeout"]) <= seconds(endpoint["interval"])


def test_ingress_hashes_on_the_stream_header_and_keeps_metrics_inside():
    k = built("base")
    ingress, service = k["Ingress"], k["Service"]
    notes = ingress["metadata"]["annotations"]
    # the header the service reads (its OpenAPI), as nginx names a request header's variable
    params = create_app(Settings()).openapi()["paths"]["/plan"]["post"]["parameters"]
    (header,) = [p["name"] for p in params if p["in"] == "header"]
    assert header.lower() == "x-stream-id"
    nginx_var = "$http_" + header.lower().replace("-", "_")
    assert notes["nginx.ingress.kubernetes.io/upstream-hash-by"] == nginx_var
    assert notes["nginx.ingress.kubernetes.io/proxy-body-size"] == f"{Settings().max_body_mb:g}m"
    (rule,) = ingress["spec"]["rules"]
    paths = rule["http"]["paths"]
    served = served_paths()
    for p in paths:
        assert p["backend"]["service"] == {"name": service["metadata"]["name"],
                                           "port": {"name": service["spec"]["ports"][0]["name"]}}  # fmt: skip
        assert p["pathType"] == "Prefix"
        assert any(s == p["path"] or s.startswith(p["path"] + "/") for s in served), p["path"]
    for private in ("/metrics", "/healthz", "/readyz"):
        assert not any(private == p["path"] or private.startswith(p["path"] + "/") for p in paths), private
    for public in ("/plan", "/ask", "/v1/chat/completions", "/v2/models/{name}/infer"):
        assert any(public == p["path"] or public.startswith(p["path"] + "/") for p in paths), public


def test_hpa_scales_on_a_metric_the_adapter_derives_from_the_service():
    k = built("base")
    hpa, deployment, pdb = k["HorizontalPodAutoscaler"], k["Deployment"], k["PodDisruptionBudget"]
    assert hpa["spec"]["scaleTargetRef"] == {"apiVersion": "apps/v1", "kind": "Deployment",
                                             "name": deployment["metadata"]["name"]}  # fmt: skip
    (metric,) = hpa["spec"]["metrics"]
    assert metric["type"] == "Pods" and metric["pods"]["target"]["type"] == "AverageValue"
    name = metric["pods"]["metric"]["name"]
    values = yaml.safe_load((K8S / "prometheus-adapter" / "values.yaml").read_text())
    rules = {r["name"]["as"]: r for r in values["rules"]["custom"]}
    assert name in rules, f"{name} is not a prometheus-adapter rule's output: {sorted(rules)}"
    exported = exported_names()
    for rule in rules.values():  # every rule, the HPA's and the alternative
        series = re.match(r"^(\w+)\{", rule["seriesQuery"]).group(1)
        assert series in exported, f"{series} is not a metric service/metrics.py exports"
        assert re.fullmatch(rule["name"]["matches"], series)
        # per pod: the labels the Prometheus Operator puts on each target
        assert rule["resources"]["overrides"] == {"namespace": {"resource": "namespace"},
                                                  "pod": {"resource": "pod"}}  # fmt: skip
        assert 'namespace!=""' in rule["seriesQuery"] and 'pod!=""' in rule["seriesQuery"]
        query = rule["metricsQuery"]
        assert "<<.Series>>{<<.LabelMatchers>>}" in query and "by (<<.GroupBy>>)" in query
        # a counter is only meaningful as a rate, a gauge as it is
        assert ("rate(" in query) == series.endswith("_total")
    assert rules[name]["seriesQuery"].startswith("dima_frames_total")
    assert float(metric["pods"]["target"]["averageValue"]) > 0
    # one pod may be evicted (the PDB) and one still serve
    assert hpa["spec"]["minReplicas"] > pdb["spec"]["maxUnavailable"]
    assert "replicas" not in deployment["spec"]  # the HPA owns it


def test_kserve_inference_service(monkeypatch):
    isvc = kserve()
    assert isvc["apiVersion"] == "serving.kserve.io/v1beta1" and isvc["kind"] == "InferenceService"
    notes = isvc["metadata"]["annotations"]
    assert notes["serving.kserve.io/deploymentMode"] == "RawDeployment"
    predictor = isvc["spec"]["predictor"]
    assert 1 <= predictor["minReplicas"] <= predictor["maxReplicas"]  # never scaled to zero
    (container,) = predictor["containers"]
    assert container["name"] == "kserve-container"
    s = settings_of(container, monkeypatch)
    assert [p["containerPort"] for p in container["ports"]] == [s.port]
    assert notes["prometheus.kserve.io/port"] == str(s.port)
    assert notes["prometheus.kserve.io/path"] == "/metrics"
    assert notes["serving.kserve.io/enable-prometheus-scraping"] == "true"
    base = built("base")["Deployment"]["spec"]["template"]["spec"]
    assert container["image"] == base["containers"][0]["image"]
    assert container["resources"] == base["containers"][0]["resources"]
    assert s.models == Settings().models
    assert {"/v2/health/live", "/v2/health/ready", "/v2/models/{name}/infer"} <= served_paths()
