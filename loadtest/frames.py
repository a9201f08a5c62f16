"""The frames the load test sends: one world scene's keyframes, rendered once and cached on disk.

Camera-size JPEGs (1600x900, as a camera rig sends them) are rendered by ``python -m model.world
frames`` into ``$DIMA_LOADTEST_CACHE`` (default ``~/.cache/dima-serve/frames``) as
``<split>-<scene>-<H>x<W>/frame<k>/<CAM>.jpg`` plus ``meta.json``; the model-size variant is a
sibling folder of PNGs resized to the model's input. Rendering 1600x900 costs tens of seconds,
so it must never happen per request: the load generators only read these folders.

A request body is built by hand (multipart/form-data, a part per camera, then ``meta``): the six
image parts of a keyframe are joined once, and only the small ``meta`` part, which carries the
vehicle's ``stream_id``, is added per request, so the client spends its CPU on sending, not on
re-encoding a megabyte per request.
"""

from __future__ import annotations

import io
import json
import os
import secrets
import shutil
from dataclasses import dataclass
from pathlib import Path

from model.world.camera import CAMERAS
from model.world.scenes import FRAMES as KEYFRAMES  # what one world scene holds, sent in a loop

CAMERA_SIZE = (900, 1600)  # H, W of a nuScenes camera
_EXT = {"jpg": "image/jpeg", "png": "image/png"}


def cache_root() -> Path:
    return Path(os.environ.get("DIMA_LOADTEST_CACHE") or Path.home() / ".cache" / "dima-serve" / "frames")


def _complete(folder: Path, ext: str) -> bool:
    names = ["meta.json"] + [f"{c}.{ext}" for c in CAMERAS]
    return all((folder / f"frame{k}" / n).is_file() for k in range(KEYFRAMES) for n in names)


def _publish(tmp: Path, folder: Path) -> Path:
    """Move a finished render into place in one rename, so a crash or a concurrent render never
    leaves a half-written cache that a later run would take for complete."""
    try:
        tmp.rename(folder)
    except OSError:  # another process published it first: theirs is as good as ours
        shutil.rmtree(tmp, ignore_errors=True)
    return folder


def camera_frames(
    split: str = "val", scene: int = 0, size: tuple[int, int] = CAMERA_SIZE, root: Path | None = None
) -> Path:
    """The folder of a scene's keyframes as camera JPEGs, rendered on first use."""
    folder = (root or cache_root()) / f"{split}-{scene}-{size[0]}x{size[1]}"
    if _complete(folder, "jpg"):
        return folder
    from model.world.__main__ import main as world_cli  # numpy rendering: only when not cached

    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = folder.with_name(f".{folder.name}.{secrets.token_hex(4)}")
    args = [
        "frames",
        "--split",
        split,
        "--scene",
        str(scene),
        "--frames",
        str(KEYFRAMES),
        "--image-size",
        f"{size[0]}x{size[1]}",
        "--out",
        str(tmp),
    ]
    if world_cli(args) != 0:
        raise RuntimeError(f"rendering {folder.name} failed")
    shutil.rmtree(folder, ignore_errors=True)  # an incomplete leftover of an older layout
    return _publish(tmp, folder)


def add_frames_args(parser, default_size: tuple[int, int] = CAMERA_SIZE) -> None:
    """The frame options every load test shares: world renders by size, or a folder of one's own."""
    from loadtest.cli import frame_size  # the CLI's own parser; cli imports the commands' modules

    parser.add_argument("--frame-size", type=frame_size, default=default_size, help="camera frames HxW")
    parser.add_argument("--frames-root", type=Path, help="frame cache folder (default: the user's cache)")
    parser.add_argument(
        "--frames-dir",
        type=_frames_dir_arg,
        help="send these keyframes instead of world renders: frame0..frame9, each six camera JPEGs and "
        "a meta.json, as `python -m model.nuscenes frames` writes them from a nuScenes dataroot",
    )


def keyframes_dir(folder: Path) -> Path:
    """A user's keyframe folder, checked for all of its files before any load is sent."""
    if not (_complete(folder, "jpg") or _complete(folder, "png")):
        raise FileNotFoundError(
            f"{folder} needs frame0..frame{KEYFRAMES - 1}, each with meta.json and "
            f"{', '.join(f'{c}.jpg' for c in CAMERAS)} (or .png)"
        )
    return folder


def _frames_dir_arg(text: str) -> Path:
    import argparse

    try:
        return keyframes_dir(Path(text))
    except FileNotFoundError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def chosen_frames(args, split: str = "val", scene: int = 0) -> Path:
    """``--frames-dir`` where given, else the world scene's renders at ``--frame-size``."""
    if args.frames_dir is not None:
        return args.frames_dir  # checked by the parser
    return camera_frames(split, scene, args.frame_size, root=args.frames_root)


def frames_label(args) -> str:
    """What the run sends, for its report: the user's keyframes or the world's renders' size."""
    if args.frames_dir is not None:
        return f"the keyframes in {args.frames_dir}"
    return f"{args.frame_size[0]}x{args.frame_size[1]} world JPEGs"


def as_model_png(jpeg: bytes, size: tuple[int, int]) -> bytes:
    """One camera JPEG resized (bilinear, as the service resizes) to the model's (H, W), as PNG."""
    from PIL import Image

    with Image.open(io.BytesIO(jpeg)) as im:
        small = im.convert("RGB").resize((size[1], size[0]), Image.BILINEAR)
    out = io.BytesIO()
    small.save(out, format="PNG")
    return out.getvalue()


def model_frames(cameras: Path, size: tuple[int, int]) -> Path:
    """The camera keyframes resized to the model's input (H, W) as PNG, next to them in the cache."""
    folder = cameras.with_name(f"{cameras.name}-png{size[0]}x{size[1]}")
    if _complete(folder, "png"):
        return folder
    tmp = folder.with_name(f".{folder.name}.{secrets.token_hex(4)}")
    for k in range(KEYFRAMES):
        src, dst = cameras / f"frame{k}", tmp / f"frame{k}"
        dst.mkdir(parents=True)
        jpegs = {cam: (src / f"{cam}.jpg").read_bytes() for cam in CAMERAS}
        for cam, jpeg in jpegs.items():
            (dst / f"{cam}.png").write_bytes(as_model_png(jpeg, size))
        shutil.copy(src / "meta.json", dst / "meta.json")
    shutil.rmtree(folder, ignore_errors=True)
    return _publish(tmp, folder)


@dataclass(frozen=True)
class Keyframe:
    images: dict[str, bytes]  # camera -> JPEG or PNG, in CAMERAS order
    meta: dict  # command, ego_status (the stream_id is the sender's)
    ext: str


def load_keyframes(folder: Path) -> list[Keyframe]:
    frames = []
    for k in range(KEYFRAMES):
        sub = folder / f"frame{k}"
        ext = next((e for e in _EXT if (sub / f"{CAMERAS[0]}.{e}").is_file()), None)
        if ext is None:
            raise FileNotFoundError(f"no {CAMERAS[0]}.jpg or .png in {sub}")
        meta = json.loads((sub / "meta.json").read_text())
        meta.pop("stream_id", None)
        frames.append(Keyframe({c: (sub / f"{c}.{ext}").read_bytes() for c in CAMERAS}, meta, ext))
    return frames


def _part(boundary: bytes, name: str, filename: str, ctype: str, data: bytes) -> bytes:
    head = f'Content-Disposition: form-data; name="{name}"; filename="{filename}"\r\nContent-Type: {ctype}'
    return b"--" + boundary + b"\r\n" + head.encode() + b"\r\n\r\n" + data + b"\r\n"


class Bodies:
    """multipart/form-data bodies of a scene's keyframes for POST /plan, one boundary for all."""

    def __init__(self, keyframes: list[Keyframe]):
        self.keyframes = keyframes
        blobs = [d for f in keyframes for d in f.images.values()]
        while True:  # a boundary that occurs inside an image would cut it short
            self.boundary = b"dima" + secrets.token_hex(16).encode()
            if not any(self.boundary in d for d in blobs):
                break
        self.content_type = f"multipart/form-data; boundary={self.boundary.decode()}"
        self._images = [
            b"".join(_part(self.boundary, c, f"{c}.{f.ext}", _EXT[f.ext], d) for c, d in f.images.items())
            for f in keyframes
        ]

    def __len__(self) -> int:
        return len(self.keyframes)

    def body(self, k: int, stream_id: str, meta: dict | None = None) -> bytes:
        """Keyframe k's request: its /plan meta with ``stream_id``, or ``meta`` as given (/ask)."""
        fields = meta if meta is not None else self.keyframes[k].meta | {"stream_id": stream_id}
        tail = _part(self.boundary, "meta", "meta.json", "application/json", json.dumps(fields).encode())
        return self._images[k] + tail + b"--" + self.boundary + b"--\r\n"
