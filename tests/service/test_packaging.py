"""The serving path needs no torch, and the Dockerfile installs and copies what `make serve` uses
(no Docker engine here: the image cannot be built, so its recipe is checked against the repo)."""

import json
import re
import subprocess
import sys
from pathlib import Path

from service.settings import Settings

ROOT = Path(__file__).resolve().parents[2]


def test_the_service_imports_without_torch():
    code = ("import sys; import service.app, service.__main__; "
            "bad = [m for m in ('torch', 'scipy', 'matplotlib') if m in sys.modules]; "
            "print(bad); assert not bad")  # fmt: skip
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert run.returncode == 0, run.stdout + run.stderr


def test_the_mllm_answers_without_torch():
    code = ("import sys, numpy as np; from pathlib import Path; from service.mllm.runtime import MLLMRuntime;"
            " from service.mllm.generation import Generation; from model.mllm.sampling import Sampling; "
            "from model.world.camera import CameraRig; rt = MLLMRuntime(Path('artifacts/mllm_tiny')); "
            "h, w = rt.image_size; scene, _ = rt.scene(np.zeros((6, h, w, 3), np.uint8), "
            "CameraRig.build(h, w).ego2img, 2, None); g = Generation(rt, scene, 'Is it safe?', Sampling(3)); "
            "list(g); bad = [m for m in ('torch', 'transformers') if m in sys.modules]; "
            "print(g.answer.tokens, bad); assert g.answer.tokens and not bad")  # fmt: skip
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert run.returncode == 0, run.stdout + run.stderr


def test_dockerfile_matches_make_serve():
    docker = (ROOT / "Dockerfile").read_text()
    make = (ROOT / "Makefile").read_text()
    docker_extras = re.findall(r'pip install "\.\[([a-z,]+)\]"', docker)
    serve_block = make.split("$(SERVE_STAMP): pyproject.toml", 1)[1].split("\n\n", 1)[0]
    make_extras = re.findall(r'pip install --quiet -e "\.\[([a-z,]+)\]"', serve_block)
    assert docker_extras == make_extras == ["serve"]
    assert not [line for line in docker.splitlines() if line.startswith("RUN") and "torch" in line]
    assert "FROM python:3.11-slim" in docker
    assert re.search(r"^USER (?!root)\w+", docker, re.M) and "HEALTHCHECK" in docker and "/healthz" in docker
    for package in ("model", "service"):
        assert re.search(rf"^COPY {package} \./{package}$", docker, re.M), package
    # the models `make serve` serves and the image's own default (DIMA_MODELS chooses among them)
    make_models = json.loads(re.search(r"^MODELS \?= (.+)$", make, re.M).group(1))
    assert "dima_tiny" in make_models and set(Settings().models) <= set(make_models)
    for name in make_models:
        listed = json.loads((ROOT / "artifacts" / name / "manifest.json").read_text())["files"]
        for f in ("manifest.json", *listed):  # the graphs its manifest vouches for, int8 included
            assert f"artifacts/{name}/{f}" in docker
            assert (ROOT / "artifacts" / name / f).is_file(), f"artifacts/{name}/{f} is not in the repo"
    mllm = Settings().ask_model  # what DIMA_ASK=true serves: the mllm/ folder its manifest vouches for
    listed = json.loads((ROOT / "artifacts" / mllm / "manifest.json").read_text())["files"]
    graphs = [f for f in listed if f.startswith("mllm/")]
    assert "mllm/decoder.onnx" in graphs and f"COPY artifacts/{mllm}/mllm ./artifacts/{mllm}/mllm" in docker
    assert f"artifacts/{mllm}/manifest.json" in docker and "checkpoint.pt" not in docker
    assert all((ROOT / "artifacts" / mllm / f).is_file() for f in graphs)
    assert 'CMD ["dima-serve"]' in docker
    # both keep ONNX Runtime from writing its telemetry store under ~/.cache (tests/deploy/test_k8s.py)
    serve_rule = make.split("\nserve:", 1)[1].split("\n\n", 1)[0]
    assert "ORT_DISABLE_TELEMETRY=1 " in docker
    assert "ORT_DISABLE_TELEMETRY=1 $(VENV)/bin/dima-serve" in serve_rule
