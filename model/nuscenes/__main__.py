"""Command line: convert a nuScenes split into the world's shards.

python -m model.nuscenes convert --dataroot data/nuscenes --version v1.0-mini --split val --out data/nusc
python -m model.nuscenes roundtrip --world data/world --dataroot data/nusc-world --converted data/nusc-back
python -m model.nuscenes frames --dataroot data/nuscenes --version v1.0-mini --scene scene-0103 --out F
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _size(text: str) -> tuple[int, int]:
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"image size must look like 96x160 (HxW), got {text!r}") from None
    if not (16 <= h <= 2160 and 16 <= w <= 3840):
        raise argparse.ArgumentTypeError(f"image size {h}x{w} out of range (16..2160 x 16..3840)")
    return h, w


def cmd_convert(args) -> int:
    from tqdm import tqdm

    from model.nuscenes.devkit import INSTALL, DatasetError

    try:
        from model.nuscenes.convert import ConvertConfig, Converter, convert
    except ImportError as err:  # pyquaternion, shapely: the devkit's dependencies
        print(f"convert: {INSTALL} ({err})", file=sys.stderr)
        return 2

    cfg = ConvertConfig(args.dataroot, args.version, args.split, args.out, args.image_size, args.drivelm,
                        args.tags, args.scenes, args.scenes_per_shard)  # fmt: skip
    try:
        conv = Converter(cfg)
        with tqdm(total=len(conv.scenes), unit="scene", desc=f"nuScenes {args.version} {args.split}") as bar:
            index = convert(cfg, progress=bar.update, conv=conv)
    except (DatasetError, ValueError) as err:
        print(f"convert: {err}", file=sys.stderr)
        return 2
    print(f"wrote {index['samples']} samples of {index['source']['scenes']} scenes in "
          f"{len(index['shards'])} shards to {args.out}/{args.split}")  # fmt: skip
    return 0


def cmd_roundtrip(args) -> int:
    from model.nuscenes.devkit import INSTALL, DatasetError

    try:
        from model.nuscenes.roundtrip import measure, report
    except ImportError as err:
        print(f"roundtrip: {INSTALL} ({err})", file=sys.stderr)
        return 2

    try:
        rt = measure(args.world, args.dataroot, args.converted, args.split)
    except (DatasetError, FileNotFoundError) as err:
        print(f"roundtrip: {err}", file=sys.stderr)
        return 2
    print(report(rt))
    return 0 if rt.passes() else 1


def cmd_frames(args) -> int:
    from model.nuscenes.devkit import INSTALL, DatasetError

    try:
        from model.nuscenes.convert import ConvertConfig, Converter
        from model.nuscenes.keyframes import KEYFRAMES, scene_index, write_keyframes
    except ImportError as err:
        print(f"frames: {INSTALL} ({err})", file=sys.stderr)
        return 2
    try:
        conv = Converter(ConvertConfig(args.dataroot, args.version, args.split, out=str(args.out)))
        index = scene_index(conv, args.scene)
        write_keyframes(conv, index, Path(args.out), args.start)
    except DatasetError as err:
        print(f"frames: {err}", file=sys.stderr)
        return 2
    name = conv.scenes[index]["name"]
    print(f"wrote keyframes {args.start}..{args.start + KEYFRAMES - 1} of {name} to {args.out}/ "
          f"(python -m loadtest compare --frames-dir {args.out})")  # fmt: skip
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m model.nuscenes", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("convert", help="a nuScenes split as the world's shards")
    c.add_argument("--dataroot", required=True, help="the folder holding v1.0-*/, samples/ and maps/")
    c.add_argument("--version", required=True, help="v1.0-mini or v1.0-trainval")
    c.add_argument("--split", choices=["train", "val"], required=True)
    c.add_argument("--out", required=True, help="dataset folder; the split goes to OUT/SPLIT")
    c.add_argument("--drivelm", help="DriveLM-nuScenes QA JSON for this split")
    c.add_argument("--tags", help="JSON {tag: [scene name, ...]} for the targeted and long-tail splits")
    c.add_argument("--image-size", type=_size, default=(96, 160), help="HxW per camera (default 96x160)")
    c.add_argument("--scenes", type=int, default=None, help="convert the first N scenes only")
    c.add_argument("--scenes-per-shard", type=int, default=10)
    c.set_defaults(fn=cmd_convert)
    r = sub.add_parser("roundtrip", help="compare a converted world export with the world's own labels")
    r.add_argument("--world", required=True, help="the dataset folder export-nuscenes read")
    r.add_argument("--dataroot", required=True, help="what export-nuscenes wrote")
    r.add_argument("--converted", required=True, help="what convert wrote from it")
    r.add_argument("--split", choices=["train", "val"], default="val")
    r.set_defaults(fn=cmd_roundtrip)
    f = sub.add_parser("frames", help="a scene's camera JPEGs and meta, as the load tests send them")
    f.add_argument("--dataroot", required=True, help="the folder holding v1.0-*/, samples/ and maps/")
    f.add_argument("--version", required=True, help="v1.0-mini or v1.0-trainval")
    f.add_argument("--split", choices=["train", "val"], default="val")
    f.add_argument("--scene", required=True, help="a scene's name (scene-0103) or its position in the split")
    f.add_argument("--start", type=int, default=0, help="the scene's first keyframe sent")
    f.add_argument("--out", type=Path, required=True, help="folder for frame0..frame9")
    f.set_defaults(fn=cmd_frames)
    args = parser.parse_args(argv)
    return args.fn(args)


if __name__ == "__main__":
    sys.exit(main())
