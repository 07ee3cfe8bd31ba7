"""Every task's frame range is checked by one rule (config.common.check_frame_range): stop > start."""
from __future__ import annotations

import pytest

from torchretarget.config import config_from_data
from torchretarget.core.errors import ConfigError

CASES = [
    ({"task": "rig_retarget", "source": {"path": "a.glb", "start": 4, "stop": 4}, "target": {"path": "b.glb"}},
     "source.stop: expected a value > source.start (4), got 4"),
    ({"task": "deformation_transfer", "source": {"reference": "a.obj", "poses": ["b.obj"], "start": 3, "stop": 1},
      "target": {"reference": "c.obj"}, "markers": {"file": "m.cons"}},
     "source.stop: expected a value > source.start (3), got 1"),
    ({"task": "motion_to_drawing", "motion": {"bvh": "a.bvh", "start": 5, "stop": 2}, "character": {"folder": "c"}},
     "motion.stop: expected a value > motion.start (5), got 2"),
    ({"task": "rig_recovery", "model": {"path": "a.glb"}, "desired": {"animation_file": "a.glb", "start": 2,
                                                                        "stop": 2}},
     "desired.stop: expected a value > desired.start (2), got 2"),
]


@pytest.mark.parametrize("data, message", CASES, ids=[c[0]["task"] for c in CASES])
def test_stop_before_start_names_the_key(data, message):
    with pytest.raises(ConfigError) as err:
        config_from_data(data)
    assert message in str(err.value)
    ok = {**data}
    section = next(k for k in ("source", "motion", "desired") if k in data)
    ok[section] = {**data[section], "stop": None}  # None: to the end of the clip
    config_from_data(ok)
