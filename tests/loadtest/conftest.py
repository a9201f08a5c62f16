"""Fixtures of the load-test tests (``model_repo`` comes from tests/conftest.py)."""

import pytest

from loadtest.__main__ import main
from loadtest.frames import camera_frames

FRAME_SIZE = (225, 400)  # 16:9 like a camera, small enough to render in a second or two


@pytest.fixture(scope="session")
def frame_cache(tmp_path_factory):
    """A private frame cache holding val scene 0 at FRAME_SIZE (the user's ~/.cache stays untouched)."""
    root = tmp_path_factory.mktemp("frames")
    camera_frames("val", 0, FRAME_SIZE, root=root)
    return root


def smoke_compare(models: str, model_dir, frame_cache, out) -> None:
    """``loadtest compare --smoke`` of ``models`` against a dima-serve it starts on ``model_dir``,
    one ORT thread, frames from ``frame_cache``; the report goes to ``out``."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("DIMA_LOADTEST_CACHE", str(frame_cache))
        size = f"{FRAME_SIZE[0]}x{FRAME_SIZE[1]}"
        rc = main(["compare", "--smoke", "--models", models, "--model-dir", str(model_dir),
                   "--threads", "1", "--frame-size", size, "--out", str(out)])  # fmt: skip
    assert rc == 0
