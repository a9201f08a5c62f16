"""ONNX Runtime's spin setting: three modes, the old true/false still read, the same plans in each."""

import numpy as np
import pytest
from pydantic import ValidationError

from model.world.camera import CameraRig
from service.models import PlanInput, ServedModel, Spin
from service.settings import Settings


@pytest.mark.parametrize("given, mode", [
    ("off", Spin.OFF), ("run", Spin.RUN), ("always", Spin.ALWAYS),
    ("false", Spin.OFF), ("true", Spin.ALWAYS), (False, Spin.OFF), (True, Spin.ALWAYS),
])  # fmt: skip
def test_spin_modes_and_the_old_flag_values(given, mode):
    assert Settings(ort_spin=given).ort_spin is mode


def test_an_unknown_spin_mode_is_refused_with_the_choices():
    with pytest.raises(ValidationError, match="'off', 'run' or 'always'"):
        Settings(ort_spin="sometimes")


def test_each_mode_sets_its_session_options_and_plans_alike(model_repo):
    outs = []
    for mode in Spin:
        model = ServedModel(model_repo / "tiny", threads=2, spin=mode)
        opts = model.session.get_session_options()
        spinning = opts.get_session_config_entry("session.intra_op.allow_spinning")
        assert spinning == ("0" if mode is Spin.OFF else "1")
        if mode is Spin.RUN:  # the pool stops spinning as a run returns
            assert opts.get_session_config_entry("session.force_spinning_stop") == "1"
        (h, w), rng = model.image_size, np.random.default_rng(0)
        images = rng.integers(0, 256, (6, h, w, 3), dtype=np.uint8)
        outs.append(model.run([PlanInput(images, CameraRig.build(h, w).ego2img, command=1)])[0])
    for other in outs[1:]:
        assert other.keys() == outs[0].keys()
        for k in other:
            np.testing.assert_array_equal(other[k], outs[0][k])
