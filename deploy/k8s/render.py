"""Render a kustomization without kustomize: ``python deploy/k8s/render.py deploy/k8s/overlays/tiny``.

For machines without ``kustomize`` or ``kubectl kustomize``; pipe it to ``kubectl apply -f -``.
It knows only what deploy/k8s uses: ``resources`` (files and kustomization folders),
``namespace``, ``images`` (newName, newTag) and ``patches`` given inline as JSON 6902 with a
kind/name target (ops add, replace, remove, test). Any other field is an error, never ignored,
so its output is what kustomize gives (tests/deploy/test_k8s.py compares the two where kustomize
is installed).
"""

from __future__ import annotations

import copy
import sys
from pathlib import Path

import yaml

KNOWN = {"apiVersion", "kind", "resources", "namespace", "images", "patches"}
# kinds without a namespace, which kustomize's namespace transformer leaves alone (deploy/k8s has none)
CLUSTER_SCOPED = {"Namespace", "CustomResourceDefinition", "ClusterRole", "ClusterRoleBinding",
                  "PersistentVolume", "StorageClass", "PriorityClass", "IngressClass"}  # fmt: skip


class RenderError(ValueError):
    pass


def render(folder: Path) -> list[dict]:
    """The objects the kustomization in ``folder`` builds, in the order of its resources."""
    folder = Path(folder)
    k = yaml.safe_load((folder / "kustomization.yaml").read_text())
    unknown = set(k) - KNOWN
    if unknown:
        raise RenderError(f"{folder}: this renderer does not do {sorted(unknown)}: use kustomize")
    objects: list[dict] = []
    for entry in k.get("resources", []):
        path = folder / entry
        if path.is_dir():
            objects += render(path)
        else:
            objects += [d for d in yaml.safe_load_all(path.read_text()) if d]
    for patch in k.get("patches", []):
        _patch(objects, patch, folder)
    for image in k.get("images", []):
        for obj in objects:
            _set_image(obj, image)
    if "namespace" in k:
        for obj in objects:
            if obj["kind"] not in CLUSTER_SCOPED:
                obj["metadata"]["namespace"] = k["namespace"]
    return objects


def _patch(objects: list[dict], patch: dict, folder: Path) -> None:
    if set(patch) != {"target", "patch"} or set(patch["target"]) - {"kind", "name"}:
        raise RenderError(f"{folder}: only inline patches with a kind/name target: {patch}")
    ops = yaml.safe_load(patch["patch"])
    if not isinstance(ops, list):
        raise RenderError(f"{folder}: only JSON 6902 patches (a list of ops), not strategic merge")
    target = patch["target"]
    hits = [o for o in objects if o["kind"] == target.get("kind", o["kind"])
            and o["metadata"]["name"] == target.get("name", o["metadata"]["name"])]  # fmt: skip
    if not hits:
        raise RenderError(f"{folder}: patch target {target} matches nothing")
    for obj in hits:
        for op in ops:
            _apply(obj, op)


def _apply(obj: dict, op: dict) -> None:
    *parents, last = [p.replace("~1", "/").replace("~0", "~") for p in op["path"].split("/")[1:]]
    node = obj
    for p in parents:
        node = node[int(p)] if isinstance(node, list) else node[p]
    key: int | str = int(last) if isinstance(node, list) and last != "-" else last
    kind = op["op"]
    if kind == "test":
        if node[key] != op["value"]:
            raise RenderError(f"patch test failed at {op['path']}: {node[key]!r} != {op['value']!r}")
    elif kind == "replace":
        node[key]  # noqa: B018 (JSON 6902: replace needs the value to exist)
        node[key] = copy.deepcopy(op["value"])
    elif kind == "add":
        if isinstance(node, list):
            node.insert(len(node) if key == "-" else key, copy.deepcopy(op["value"]))
        else:
            node[key] = copy.deepcopy(op["value"])
    elif kind == "remove":
        del node[key]
    else:
        raise RenderError(f"JSON 6902 op {kind!r} is not supported here")


def _set_image(node, image: dict) -> None:
    """kustomize's images transformer: every container whose image is ``name``, whatever its tag."""
    if isinstance(node, dict):
        for field in ("containers", "initContainers"):
            for c in node[field] if isinstance(node.get(field), list) else []:
                name, tag = _split_image(c.get("image", ""))
                if name == image["name"]:
                    tag = f":{image['newTag']}" if "newTag" in image else tag
                    c["image"] = image.get("newName", name) + tag
        for v in node.values():
            _set_image(v, image)
    elif isinstance(node, list):
        for v in node:
            _set_image(v, image)


def _split_image(ref: str) -> tuple[str, str]:
    """``host:5000/dima-serve:1.0`` -> (``host:5000/dima-serve``, ``:1.0``); a digest counts as a tag."""
    if "@" in ref:
        name, digest = ref.split("@", 1)
        return name, "@" + digest
    head, _, last = ref.rpartition("/")
    if ":" in last:
        last, tag = last.split(":", 1)
        return (f"{head}/" if head else "") + last, ":" + tag
    return ref, ""


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print(__doc__, file=sys.stderr)
        return 2
    yaml.safe_dump_all(render(Path(argv[0])), sys.stdout, sort_keys=False)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
