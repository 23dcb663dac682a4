"""phases.hold_gains and phases.prepare_reselect_s: loaded from onboard.yaml, each bad value
fails at load with one message like every other key (helpers from test_config)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

import onboard.config as C
from onboard.config import ConfigError
from tests.test_config import assert_error, copy_cfg, edit

ONBOARD = "onboard.yaml"


def test_real_values() -> None:
    phases = C.load_onboard().phases
    assert (phases.hold_gains.kp, phases.hold_gains.kd) == (150.0, 6.0)
    assert phases.prepare_reselect_s == 0.05


CASES: dict[str, tuple[dict[str, Any], str, tuple[str, ...]]] = {
    "hold kp missing": ({"phases.hold_gains.kp": None}, "phases.hold_gains.kp", ("expected a number",)),
    "hold kp not positive": ({"phases.hold_gains.kp": 0.0}, "phases.hold_gains.kp", ("out of range", "> 0")),
    "hold kd not positive": ({"phases.hold_gains.kd": -1.0}, "phases.hold_gains.kd", ("> 0",)),
    "hold kp beyond MIT range": ({"phases.hold_gains.kp": 1200.0}, "phases.hold_gains.kp",
                                 ("needs 600 N m/rad per motor", "mit_ranges.kp_max = 500")),
    "hold kd beyond MIT range": ({"phases.hold_gains.kd": 12.0}, "phases.hold_gains.kd",
                                 ("needs 6 N m s/rad per motor", "mit_ranges.kd_max = 5")),
    "reselect not positive": ({"phases.prepare_reselect_s": 0.0}, "phases.prepare_reselect_s", ("> 0",)),
    "reselect too slow": ({"phases.prepare_reselect_s": 5.0}, "phases.prepare_reselect_s", ("<= 1",)),
    "reselect below a tick": ({"phases.prepare_reselect_s": 0.001}, "phases.prepare_reselect_s",
                              ("shorter than one control period 1/500 s",)),
}


@pytest.mark.parametrize("case", list(CASES))
def test_bad_value_fails_at_load(case: str, tmp_path: Path) -> None:
    changes, key, fragments = CASES[case]
    cfg = copy_cfg(tmp_path)
    edit(cfg, ONBOARD, changes)
    with pytest.raises(ConfigError) as info:
        C.load_onboard(cfg / ONBOARD)
    assert_error(info.value, cfg / ONBOARD, key, *fragments)
