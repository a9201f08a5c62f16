"""deploy/: the Prometheus config and rules pass promtool (and their unit tests), and the Grafana
dashboard queries only metrics the service exports or the rules record, so neither can drift."""

import json
import re
import shutil
import subprocess
from pathlib import Path

import pytest
import yaml  # PyYAML comes with uvicorn[standard]

from service.ask_metrics import AskMetrics
from service.metrics import ServiceMetrics

ROOT = Path(__file__).resolve().parents[2]
PROM = ROOT / "deploy" / "prometheus"
CONFIG = PROM / "prometheus.yml"
DASHBOARD = ROOT / "deploy" / "grafana" / "dima.json"
RULE_FILES = [PROM / f for f in yaml.safe_load(CONFIG.read_text())["rule_files"]]
# dima_ and dima: names; a ':' name is a recording rule. `le` etc. never start with "dima".
NAME = re.compile(r"\bdima[_:][A-Za-z0-9_:]*")
GRAFANA_VARS = {"__rate_interval", "__interval", "__range", "__all"}

needs_promtool = pytest.mark.skipif(
    shutil.which("promtool") is None, reason="promtool not installed (apt-get install prometheus)"
)


def promtool(*args: str) -> str:
    r = subprocess.run(["promtool", *args], cwd=ROOT, capture_output=True, text=True, timeout=60)
    out = r.stdout + r.stderr
    assert r.returncode == 0, f"promtool {' '.join(args)} failed:\n{out}"
    return out


def rules() -> list[dict]:
    groups = [g for f in RULE_FILES for g in yaml.safe_load(f.read_text())["groups"]]
    return [rule for g in groups for rule in g["rules"]]


def exported_names() -> set[str]:
    """Sample names of every metric the service registers, read from its real registry."""
    suffixes = {"counter": ("_total",), "histogram": ("_bucket", "_sum", "_count"), "gauge": ("",)}
    metrics = ServiceMetrics(dict, ["tiny"])
    AskMetrics(metrics.registry, "mllm_tiny", lambda: (0, 0))  # registered when --ask true serves the MLLM
    families = metrics.registry.collect()
    return {f.name + s for f in families for s in suffixes[f.type]}


def dashboard_queries(dash: dict) -> list[str]:
    exprs = [t["expr"] for p in dash["panels"] for t in p.get("targets", [])]
    return exprs + [v["definition"] for v in dash["templating"]["list"] if v["type"] == "query"]


@needs_promtool
def test_config_is_valid():
    out = promtool("check", "config", str(CONFIG))
    assert f"SUCCESS: {len(RULE_FILES)} rule files found" in out, out


@needs_promtool
@pytest.mark.parametrize("rule_file", RULE_FILES, ids=lambda p: p.name)
def test_rules_are_valid(rule_file):
    assert "SUCCESS" in promtool("check", "rules", str(rule_file))


@needs_promtool
def test_rule_unit_tests_pass():
    tests = PROM / "tests.yml"
    # the unit tests load exactly the shipped rule files, so a new file cannot go untested
    assert [PROM / f for f in yaml.safe_load(tests.read_text())["rule_files"]] == RULE_FILES
    assert "SUCCESS" in promtool("test", "rules", str(tests))


def test_config_scrapes_the_service_every_5s():
    config = yaml.safe_load(CONFIG.read_text())
    (job,) = [j for j in config["scrape_configs"] if j["job_name"] == "dima"]
    assert job["scrape_interval"] == "5s" and job.get("metrics_path", "/metrics") == "/metrics"
    assert job["static_configs"] == [{"targets": ["localhost:8000"]}]
    assert all(f.is_file() for f in RULE_FILES) and len(RULE_FILES) >= 2


def test_alerts_are_labelled_and_explained():
    alerts = [r for r in rules() if "alert" in r]
    assert {"DimaTargetDown", "DimaNotReady", "DimaRequestLatencyHigh", "DimaErrorRatioHigh",
            "DimaQueueSaturated", "DimaAskTimeToFirstTokenHigh"} <= {a["alert"] for a in alerts}  # fmt: skip
    for a in alerts:
        assert a["labels"]["severity"] in {"critical", "warning", "info"}, a["alert"]
        assert a.get("for") and a["annotations"]["summary"] and a["annotations"]["description"], a["alert"]


def test_latency_budget_per_served_model():
    budgets = {r["labels"]["model"]: float(re.fullmatch(r"vector\((.+)\)", r["expr"])[1])
               for r in rules() if r.get("record") == "dima:request_duration_seconds:p99_budget"}  # fmt: skip
    assert budgets == {"tiny": 0.1, "base": 0.4, "dima_tiny": 0.2, "dima_base": 0.8}
    # every planner the image carries has one, or serving it would raise the missing-budget alert
    image = re.findall(r"COPY .*artifacts/(\w+)/planner\.onnx", (ROOT / "Dockerfile").read_text())
    assert image and set(image) <= set(budgets), image


def test_rules_read_only_exported_metrics():
    known = exported_names() | {r["record"] for r in rules() if "record" in r}
    used = {n for r in rules() for n in NAME.findall(r["expr"])}
    assert used, "no metric found in the rules"
    assert used <= known, f"rules query unknown metrics: {sorted(used - known)}"


def test_dashboard_is_well_formed():
    dash = json.loads(DASHBOARD.read_text())
    assert 36 <= dash["schemaVersion"] <= 41
    variables = {v["name"]: v for v in dash["templating"]["list"]}
    ds = variables["datasource"]
    assert ds["type"] == "datasource" and ds["query"] == "prometheus"
    for name in ("model", "mode"):
        assert variables[name]["definition"].startswith("label_values("), name
    ids = [p["id"] for p in dash["panels"]]
    assert len(ids) == len(set(ids)) >= 10, ids
    cells = set()
    for p in dash["panels"]:
        g = p["gridPos"]
        assert {"h", "w", "x", "y"} <= g.keys() and g["x"] + g["w"] <= 24, p["title"]
        mine = {(x, y) for x in range(g["x"], g["x"] + g["w"]) for y in range(g["y"], g["y"] + g["h"])}
        assert not mine & cells, f"panel {p['title']!r} overlaps another"
        cells |= mine
        sources = [p["datasource"]] + [t["datasource"] for t in p["targets"]]
        assert p["targets"] and all(d["uid"] == "${datasource}" for d in sources), p["title"]
    types = {p["type"] for p in dash["panels"]}
    assert {"timeseries", "heatmap", "table"} <= types
    (heatmap,) = [p for p in dash["panels"] if p["type"] == "heatmap"]
    assert heatmap["targets"][0]["format"] == "heatmap" and "_bucket" in heatmap["targets"][0]["expr"]


def test_dashboard_queries_only_exported_or_recorded_names():
    dash = json.loads(DASHBOARD.read_text())
    recorded = {r["record"] for r in rules() if "record" in r}
    known = exported_names() | recorded
    queries = dashboard_queries(dash)
    used = {n for q in queries for n in NAME.findall(q)}
    assert used - known == set(), f"the dashboard queries unknown metrics: {sorted(used - known)}"
    # the latency panels read the recording rules, not ad-hoc quantiles
    assert {"dima:request_duration_seconds:p99_1m", "dima:inference_duration_seconds:p95_1m"} <= used
    variables = {v["name"] for v in dash["templating"]["list"]}
    referenced = {m for q in queries for m in re.findall(r"\$\{?(\w+)", q)}
    assert referenced - variables - GRAFANA_VARS == set(), referenced


def test_drift_check_catches_a_renamed_metric():
    # the name check itself must be able to fail
    assert "dima_request_duration_seconds_bucket" in exported_names()
    assert "dima_request_latency_seconds_bucket" not in exported_names()
    assert NAME.findall('rate(dima_frames_total{model="x"}[1m]) / dima:frames:rate1m') == [
        "dima_frames_total",
        "dima:frames:rate1m",
    ]
