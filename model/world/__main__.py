"""Command line of the world: ``generate`` a split, ``preview`` a sample, ``bench`` the speed.

python -m model.world generate --split train --out data/world [--seed 0] [--num N]
python -m model.world preview --seed 3 --out sample.png
python -m model.world bench
python -m model.world export-nuscenes --data data/world --split val --scenes 10 --out data/nuscenes-world

``generate`` keeps the complete shards it finds, so a stopped run resumes and a larger ``--num`` grows
a split (the same world's: another seed or image size is refused).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from multiprocessing import get_context
from pathlib import Path

from model.world.classes import SCENARIOS


def _size(text: str) -> tuple[int, int]:
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"image size must look like 96x160 (HxW), got {text!r}") from None
    if not (16 <= h <= 2160 and 16 <= w <= 3840):
        raise argparse.ArgumentTypeError(f"image size {h}x{w} out of range (16..2160 x 16..3840)")
    return h, w


def cmd_generate(args) -> int:
    from tqdm import tqdm

    from model.world.dataset import DEFAULT_NUM, other_world, run_indexed, shard_jobs, write_index

    num = args.num if args.num is not None else DEFAULT_NUM[args.split]
    if num <= 0:
        print(f"--num must be positive, got {num}", file=sys.stderr)
        return 2
    root = Path(args.out) / args.split
    if why := other_world(root, args.seed, args.image_size):
        print(f"{why}: generate seed {args.seed}, image size {list(args.image_size)} into another --out",
              file=sys.stderr)  # fmt: skip
        return 2
    root.mkdir(parents=True, exist_ok=True)
    jobs = shard_jobs(str(root), args.split, num, args.seed, args.image_size)
    workers = max(1, min(args.workers, len(jobs)))
    summaries = [None] * len(jobs)
    desc = f"{args.split} {args.image_size[0]}x{args.image_size[1]}"
    # the pool exists before the bar, so no worker inherits tqdm's lock half-made
    with (
        get_context("spawn").Pool(workers) if workers > 1 else _Inline() as pool,
        tqdm(total=num, unit="sample", desc=desc, smoothing=0.05) as bar,
    ):
        for i, summary in pool.imap_unordered(run_indexed, list(enumerate(jobs))):
            summaries[i] = summary
            bar.update(summary["samples"])
    total = write_index(root, args.split, jobs, summaries)
    print(f"wrote {total['samples']} samples in {len(jobs)} shards to {root}")
    print(f"perception-critical share: {total['critical_share']:.1%}")
    print("tagged samples: " + ", ".join(f"{t}={n}" for t, n in total["tags"].items()))
    print("scenarios: " + ", ".join(f"{s}={n}" for s, n in total["scenarios"].items()))
    return 0


class _Inline:
    """A stand-in for a process pool with one worker: runs the jobs here, in order."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def imap_unordered(self, fn, items):
        return map(fn, items)


def cmd_preview(args) -> int:
    from model.world.dataset import SceneRenderer, scene_plan
    from model.world.preview import draw_preview
    from model.world.scenes import FRAMES, simulate_scene

    scenario, seed = scene_plan("val", args.seed, 0)
    scenario = args.scenario or scenario
    scene = simulate_scene(scenario, seed)
    frame = args.frame if args.frame is not None else FRAMES // 2
    if not 0 <= frame < FRAMES:
        print(f"--frame must be in 0..{FRAMES - 1}", file=sys.stderr)
        return 2
    sample = SceneRenderer(args.image_size).samples(scene)[frame]
    draw_preview(sample, args.out)
    print(f"{args.out}: {scenario} (seed {args.seed}, frame {frame}), tags {sample['tags']}")
    return 0


def cmd_bench(args) -> int:
    import numpy as np

    from model.world.dataset import SceneRenderer, make_scene, shard_jobs, write_index, write_shard
    from model.world.labels import SceneLabeller
    from model.world.reader import WorldReader
    from model.world.scenes import FRAMES

    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})  # one core, as the issue asks
    print(f"cores used: {len(os.sched_getaffinity(0)) if hasattr(os, 'sched_getaffinity') else 'all'}")
    t0 = time.perf_counter()
    scenes = [make_scene("val", i, 54321) for i in range(args.scenes)]
    sim_s = (time.perf_counter() - t0) / (len(scenes) * FRAMES)
    t0 = time.perf_counter()
    for sc in scenes:
        lab = SceneLabeller(sc)
        for k in range(FRAMES):
            lab.labels(k)
    label_s = (time.perf_counter() - t0) / (len(scenes) * FRAMES)
    print(f"simulation: {1 / sim_s:8.1f} samples/s   labels: {1 / label_s:8.1f} samples/s")
    for size, n_scenes in (((96, 160), len(scenes)), ((900, 1600), 1)):
        renderer = SceneRenderer(size)
        t0 = time.perf_counter()
        count = 0
        for sc in scenes[:n_scenes]:
            count += len(renderer.samples(sc, qa=True))
        dt = time.perf_counter() - t0
        label = f"6 x {size[0]}x{size[1]}"
        print(f"render+labels+QA {label}: {count / dt:8.2f} samples/s ({dt / count * 1e3:.0f} ms each)")
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "val"
        root.mkdir()
        jobs = shard_jobs(str(root), "val", args.reader_samples, 7, (96, 160))
        write_index(root, "val", jobs, [write_shard(j) for j in jobs])
        reader = WorldReader(tmp, "val")
        rng = np.random.default_rng(0)
        t0 = time.perf_counter()
        for i in rng.integers(0, len(reader), 2000):
            _ = reader[int(i)]["images"].sum()
        rand = 2000 / (time.perf_counter() - t0)
        t0 = time.perf_counter()
        n = 0
        for _ in range(3):
            for batch in reader.iter_batches(32, seed=1):
                n += len(batch["index"])
        stream = n / (time.perf_counter() - t0)
    print(f"reader 6 x 96x160: random access {rand:8.0f} samples/s, iter_batches(32) {stream:8.0f} samples/s")
    return 0


def cmd_stats(args) -> int:
    """What a generated split holds, and how much its futures need perception."""
    import numpy as np

    from model.world.reader import WorldReader

    for split in args.split:
        r = WorldReader(args.data, split)
        fut = np.concatenate([lab["ego_future"] for lab in r._labels])  # [N, 6, 2]
        status = np.concatenate([lab["ego_status"] for lab in r._labels])  # [N, 3]
        # the best an ego-status-only extrapolation does: constant speed and yaw rate (a unicycle)
        t = np.arange(1, fut.shape[1] + 1) * 0.5
        v, w = status[:, :1], status[:, 2:3]
        turning = np.abs(w) > 1e-3
        safe_w = np.where(turning, w, 1.0)
        x = np.where(turning, v / safe_w * np.sin(w * t), v * t)
        y = np.where(turning, v / safe_w * (1 - np.cos(w * t)), 0.0)
        err = np.hypot(fut[..., 0] - x, fut[..., 1] - y)
        idx = r.index
        print(f"{split}: {len(r)} samples, image size {idx['image_size'][0]}x{idx['image_size'][1]}")
        print(f"  perception-critical (future != empty-road drive): {idx['critical_share']:.1%}")
        print(
            f"  future departs > 1 m from constant speed + yaw rate: {(err.max(1) > 1.0).mean():.1%}"
            f" (its mean L2 at 3 s: {err[:, -1].mean():.2f} m)"
        )
        print("  tagged: " + ", ".join(f"{k}={n}" for k, n in idx["tags"].items()))
    return 0


def cmd_frames(args) -> int:
    """One scene's keyframes as a camera rig would send them: a JPEG per camera and a meta.json."""
    import io
    import json

    from PIL import Image

    from model.world.camera import CAMERAS
    from model.world.classes import COMMANDS
    from model.world.dataset import SceneRenderer, make_scene

    out = Path(args.out)
    samples = SceneRenderer(args.image_size).samples(make_scene(args.split, args.scene, args.seed), qa=False)
    for k, s in enumerate(samples[: args.frames]):
        folder = out / f"frame{k}"
        folder.mkdir(parents=True, exist_ok=True)
        for cam, img in zip(CAMERAS, s["images"], strict=True):
            buf = io.BytesIO()
            Image.fromarray(img).save(buf, format="JPEG", quality=args.quality)
            (folder / f"{cam}.jpg").write_bytes(buf.getvalue())
        status = [round(float(v), 4) for v in s["ego_status"]]
        meta = {"command": COMMANDS[int(s["command"])], "ego_status": status,
                "stream_id": f"{args.split}-scene{args.scene}"}  # fmt: skip
        (folder / "meta.json").write_text(json.dumps(meta) + "\n")
    print(f"wrote {min(args.frames, len(samples))} frames of {args.split} scene {args.scene} to {out}/")
    return 0


def cmd_export_nuscenes(args) -> int:
    """Generated shards as a nuScenes dataset (tables, JPEGs, map expansion) that the devkit loads."""
    from tqdm import tqdm

    from model.world.nuscenes_export import ExportConfig, export

    splits = tuple(dict.fromkeys(args.split))
    cfg = ExportConfig(args.data, splits, args.scenes, args.out, args.version, args.location)
    try:
        with tqdm(total=args.scenes * len(splits), unit="scene", desc="export " + "+".join(splits)) as bar:
            done = export(cfg, progress=bar.update)
    except ImportError as err:  # the devkit names the official scenes: its split lists are the truth
        print(f"export-nuscenes needs nuscenes-devkit ({err}): see README, nuScenes", file=sys.stderr)
        return 2
    except (FileNotFoundError, ValueError, RuntimeError) as err:
        print(f"export-nuscenes: {err}", file=sys.stderr)
        return 2
    print(f"wrote {done['scenes']} scenes, {done['samples']} samples, {done['images']} images to {args.out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m model.world", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="cmd", required=True)
    g = sub.add_parser("generate", help="write a dataset split as shards")
    g.add_argument("--split", choices=["train", "val"], required=True)
    g.add_argument("--out", required=True, help="dataset folder; the split goes to OUT/SPLIT")
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--num", type=int, default=None, help="samples (default: train 20000, val 3000)")
    g.add_argument("--image-size", type=_size, default=(96, 160), help="HxW per camera (default 96x160)")
    g.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    g.set_defaults(fn=cmd_generate)
    p = sub.add_parser("preview", help="draw one sample: six views, BEV and QA")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="sample.png")
    p.add_argument("--scenario", choices=SCENARIOS, default=None)
    p.add_argument("--frame", type=int, default=None)
    p.add_argument("--image-size", type=_size, default=(270, 480))
    p.set_defaults(fn=cmd_preview)
    b = sub.add_parser("bench", help="samples per second: rendering (one core) and reading")
    b.add_argument("--scenes", type=int, default=6)
    b.add_argument("--reader-samples", type=int, default=250)
    b.set_defaults(fn=cmd_bench)
    st = sub.add_parser("stats", help="what generated splits hold")
    st.add_argument("--data", required=True)
    st.add_argument("--split", nargs="+", default=["train", "val"])
    st.set_defaults(fn=cmd_stats)
    f = sub.add_parser("frames", help="JPEG frames of one scene, as a camera rig sends them")
    f.add_argument("--split", choices=["train", "val"], default="val")
    f.add_argument("--scene", type=int, default=0)
    f.add_argument("--seed", type=int, default=0)
    f.add_argument("--frames", type=int, default=2, help="keyframes to write (at most 10)")
    f.add_argument("--image-size", type=_size, default=(900, 1600), help="HxW (default: camera size)")
    f.add_argument("--quality", type=int, default=90)
    f.add_argument("--out", required=True)
    f.set_defaults(fn=cmd_frames)
    n = sub.add_parser("export-nuscenes", help="write generated scenes in nuScenes' on-disk format")
    n.add_argument("--data", required=True, help="dataset folder written by generate")
    n.add_argument("--split", choices=["train", "val"], nargs="+", default=["val"], help="one or both")
    n.add_argument("--scenes", type=int, required=True, help="the first N complete scenes of each split")
    n.add_argument("--out", required=True, help="the nuScenes dataroot to write")
    n.add_argument("--version", choices=["v1.0-mini", "v1.0-trainval"], default="v1.0-trainval")
    n.add_argument("--location", default="boston-seaport", help="map name (one of nuScenes' four)")
    n.set_defaults(fn=cmd_export_nuscenes)
    args = parser.parse_args(argv)
    return args.fn(args)


if __name__ == "__main__":
    sys.exit(main())
