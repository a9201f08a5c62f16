"""Which JPEG decoder ``/plan`` should use: ``python -m service.decoders [--scenes 3] [--frames DIR]
[--model_dir artifacts] [--model tiny] [--runs 30] [--json out.json]``.

The candidates all wrap libjpeg-turbo with DCT-domain scaling, each decoding six camera JPEGs to
the model's input size: PIL's draft mode (the service's decoder until issue 19), ``simplejpeg``
(the service's now), ``PyTurboJPEG`` where it and the system's libturbojpeg are installed, and a
full-size decode then resize (what scaling saves). For each: p50 of the six cameras decoded one
after another on one thread, and split over two threads (three cameras each); pixel difference
from PIL's draft decode; and the planner's trajectory difference on the same frames through ONNX
Runtime (max and mean over waypoints and frames, metres), so "exact enough" is a number.

Frames are val scenes of the world rendered at camera size (1600x900) and saved as JPEG quality
90, as a rig would send them, or every ``frame*/CAM_*.jpg`` set under ``--frames`` (e.g. the
load test's cache, or a converted nuScenes slice).
"""

from __future__ import annotations

import argparse
import io
import json
import sys
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
from PIL import Image
from tqdm import tqdm

from model.world.camera import CAMERAS
from service.decode import Opened
from service.models import PlanInput, ServedModel
from service.planning import rig_ego2img

Decoder = Callable[[bytes, tuple[int, int]], np.ndarray]  # (JPEG, (H, W)) -> uint8 [H, W, 3]


def _resize(img: Image.Image, h: int, w: int) -> np.ndarray:
    if img.size != (w, h):
        img = img.resize((w, h), Image.Resampling.BILINEAR, reducing_gap=None)
    return np.asarray(img, dtype=np.uint8)


def pil_draft(data: bytes, size: tuple[int, int]) -> np.ndarray:
    h, w = size
    img = Image.open(io.BytesIO(data))
    img.draft("RGB", (w, h))
    return _resize(img.convert("RGB"), h, w)


def pil_full(data: bytes, size: tuple[int, int]) -> np.ndarray:
    return _resize(Image.open(io.BytesIO(data)).convert("RGB"), *size)


def service_decode(data: bytes, size: tuple[int, int]) -> np.ndarray:
    return Opened(data).decode(size)


def turbojpeg_decoder() -> Decoder | str:
    """PyTurboJPEG's decoder at the largest 1/2, 1/4 or 1/8 scale that covers the target, or why not."""
    try:
        from turbojpeg import TJPF_RGB, TurboJPEG

        tj = TurboJPEG()
    except (ImportError, OSError, RuntimeError) as err:  # no wheel, or no libturbojpeg to load
        return f"{type(err).__name__}: {str(err).splitlines()[0]}"

    def decode(data: bytes, size: tuple[int, int]) -> np.ndarray:
        h, w = size
        width, height, _, _ = tj.decode_header(data)
        scale = next(s for s in (8, 4, 2, 1) if s == 1 or (width // s >= w and height // s >= h))
        img = tj.decode(data, pixel_format=TJPF_RGB, scaling_factor=(1, scale))
        return _resize(Image.fromarray(img), h, w)

    return decode


def rendered_frames(scenes: int, frames_per_scene: int) -> list[dict[str, bytes]]:
    """Val scenes 0..scenes-1 at camera size, their first keyframes, JPEG quality 90 per camera."""
    from model.world.dataset import SceneRenderer, make_scene

    out = []
    renderer = SceneRenderer((900, 1600))
    for scene in tqdm(range(scenes), desc="render 1600x900", unit="scene"):
        for s in renderer.samples(make_scene("val", scene, 0), qa=False)[:frames_per_scene]:
            jpegs = {}
            for cam, img in zip(CAMERAS, s["images"], strict=True):
                buf = io.BytesIO()
                Image.fromarray(img).save(buf, format="JPEG", quality=90)
                jpegs[cam] = buf.getvalue()
            out.append(jpegs)
    return out


def folder_frames(root: Path) -> list[dict[str, bytes]]:
    sets = sorted(d for d in root.rglob("frame*") if all((d / f"{c}.jpg").is_file() for c in CAMERAS))
    return [{c: (d / f"{c}.jpg").read_bytes() for c in CAMERAS} for d in sets]


def interleaved_p50_ms(calls: dict[str, Callable[[], object]], runs: int) -> dict[str, float]:
    """p50 ms of each call, timed in rounds of one call each, so a shared host's drift over the
    run lands on every candidate alike rather than on whichever ran in a slow minute."""
    for fn in calls.values():
        fn()
    times = {k: [] for k in calls}
    for _ in tqdm(range(runs), desc="decode rounds", unit="round", leave=False):
        for k, fn in calls.items():
            t = time.perf_counter()
            fn()
            times[k].append(time.perf_counter() - t)
    return {k: float(np.median(v) * 1e3) for k, v in times.items()}


def plans(model: ServedModel, images: list[np.ndarray], src_hw: tuple[int, int]) -> np.ndarray:
    """Trajectories [F, T, 2] of frames [F][6, H, W, 3] (default rig, straight, no ego status)."""
    from service.decode import scale_ego2img

    e2i = scale_ego2img(rig_ego2img(*src_hw), src_hw, model.image_size)
    status = np.zeros(3, np.float32)
    return np.stack([model.run([PlanInput(im, e2i, 2, status)])[0]["trajectory"] for im in images])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m service.decoders", description=__doc__.split("\n")[0])
    p.add_argument("--scenes", type=int, default=3, help="val scenes to render (without --frames)")
    p.add_argument("--frames-per-scene", type=int, default=4)
    p.add_argument("--frames", type=Path, help="folders frame*/CAM_*.jpg to read instead of rendering")
    p.add_argument("--model_dir", type=Path, default=Path("artifacts"))
    p.add_argument("--model", default="tiny")
    p.add_argument("--threads", type=int, default=2, help="ONNX Runtime threads for the plan difference")
    p.add_argument("--runs", type=int, default=30, help="timed decodes of the six cameras per decoder")
    p.add_argument("--json", type=Path)
    args = p.parse_args(argv)
    if not (args.model_dir / args.model / "planner.onnx").is_file():
        print(f"no planner.onnx for {args.model} under {args.model_dir}", file=sys.stderr)
        return 2
    if args.frames:
        frames = folder_frames(args.frames)
    else:
        frames = rendered_frames(args.scenes, args.frames_per_scene)
    if not frames:
        print(f"no frame*/CAM_*.jpg sets under {args.frames}", file=sys.stderr)
        return 2
    model = ServedModel(args.model_dir / args.model, args.threads)
    size, src_hw = model.image_size, Opened(frames[0][CAMERAS[0]]).hw
    candidates: dict[str, Decoder | str] = {
        "PIL draft (before)": pil_draft, "simplejpeg (service)": service_decode,
        "PyTurboJPEG": turbojpeg_decoder(), "PIL full + resize": pil_full,
    }  # fmt: skip
    decoded = {n: [np.stack([d(f[c], size) for c in CAMERAS]) for f in frames]
               for n, d in candidates.items() if callable(d)}  # fmt: skip
    ref = decoded["PIL draft (before)"]
    ref_plan = plans(model, ref, src_hw)
    pool = ThreadPoolExecutor(1)  # the second thread; the first is this one
    one = frames[0]
    print(f"{len(frames)} frames of six {src_hw[1]}x{src_hw[0]} JPEGs to {size[1]}x{size[0]} ({args.model}); "
          f"p50 of {args.runs} interleaved rounds of one frame's six cameras")  # fmt: skip
    print("| decoder | one thread ms | two threads ms | pixels vs PIL draft: max / mean | "
          "plan vs PIL draft: max / mean m |")  # fmt: skip
    print("|---|---:|---:|---:|---:|")

    def one_thread(d: Decoder) -> Callable[[], list]:
        return lambda: [d(one[c], size) for c in CAMERAS]

    def two_threads(d: Decoder) -> Callable[[], list]:
        def split():
            half = pool.submit(lambda: [d(one[c], size) for c in CAMERAS[:3]])
            return [d(one[c], size) for c in CAMERAS[3:]] + half.result()

        return split

    usable = {n: d for n, d in candidates.items() if callable(d)}
    calls = {(n, 1): one_thread(d) for n, d in usable.items()}
    calls |= {(n, 2): two_threads(d) for n, d in usable.items()}
    p50 = interleaved_p50_ms(calls, args.runs)
    rows = []
    for name, dec in candidates.items():
        if not callable(dec):
            print(f"| {name} | not available: {dec} | | | |")
            continue
        seq, par = p50[name, 1], p50[name, 2]
        px = np.abs(np.stack(decoded[name]).astype(np.int16) - np.stack(ref).astype(np.int16))
        dplan = np.linalg.norm(plans(model, decoded[name], src_hw) - ref_plan, axis=-1)
        rows.append({"decoder": name, "one_thread_ms": seq, "two_threads_ms": par, "px_max": int(px.max()),
                     "px_mean": float(px.mean()), "plan_max_m": float(dplan.max()),
                     "plan_mean_m": float(dplan.mean())})  # fmt: skip
        print(f"| {name} | {seq:.2f} | {par:.2f} | {px.max()} / {px.mean():.3f} | {dplan.max():.4f} / "
              f"{dplan.mean():.4f} |")  # fmt: skip
    if args.json:
        args.json.write_text(json.dumps({"frames": len(frames), "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
