"""Fixtures of the load-test tests (``model_repo`` comes from tests/conftest.py)."""

import pytest

from loadtest.frames import camera_frames

FRAME_SIZE = (225, 400)  # 16:9 like a camera, small enough to render in a second or two


@pytest.fixture(scope="session")
def frame_cache(tmp_path_factory):
    """A private frame cache holding val scene 0 at FRAME_SIZE (the user's ~/.cache stays untouched)."""
    root = tmp_path_factory.mktemp("frames")
    camera_frames("val", 0, FRAME_SIZE, root=root)
    return root
