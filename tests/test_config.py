"""Tests for onboard.config: the real files load, and every kind of bad value fails at load
with one message naming file, key path, value and what is allowed."""

from __future__ import annotations

import dataclasses
import math
import shutil
import tempfile
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import onboard.config as C
from onboard.config import ConfigError

REAL_DIR = Path(C.__file__).resolve().parents[2] / "firmware_cfg"
DELETE = object()

# --------------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------------


def copy_cfg(dest: Path) -> Path:
    """A private copy of the real config tree (tests edit it freely)."""
    target = dest / "firmware_cfg"
    shutil.copytree(REAL_DIR, target)
    return target


def set_key(tree: Any, dotted: str, value: Any) -> None:
    """Set (or DELETE) `a.b[1].c` in a parsed YAML tree."""
    parts: list[Any] = []
    for part in dotted.split("."):
        name, *idx = part.replace("]", "").split("[")
        parts.append(name)
        parts.extend(int(i) for i in idx)
    node = tree
    for p in parts[:-1]:
        node = node[p]
    if value is DELETE:
        del node[parts[-1]]
    else:
        node[parts[-1]] = value


def edit(cfg: Path, rel: str, changes: dict[str, Any]) -> Path:
    path = cfg / rel
    tree = yaml.safe_load(path.read_text())
    for dotted, value in changes.items():
        set_key(tree, dotted, value)
    path.write_text(yaml.safe_dump(tree, sort_keys=False))
    return path


def load_for(cfg: Path, rel: str) -> Callable[[], Any]:
    """The loader that exercises file `rel`: onboard.yaml loads a1_tail and every device file."""
    if rel == PLATFORM:
        return lambda: C.load_robot(cfg / rel)
    return lambda: C.load_onboard(cfg / "onboard.yaml")


def assert_error(err: ConfigError, file: Path, key: str, *fragments: str) -> None:
    text = str(err)
    assert err.file is not None and Path(err.file).resolve() == file.resolve(), text
    assert err.key == key, text
    assert str(file) in text and key in text, text
    for fragment in fragments:
        assert fragment in text, text
    assert "\n" not in text


# --------------------------------------------------------------------------------------------
# the real files
# --------------------------------------------------------------------------------------------


def test_real_robots_load_into_frozen_tuples() -> None:
    a1 = C.load_robot("a1_tail")
    assert a1.name == "a1_tail" and a1.body.kind == "a1" and a1.landing is None
    assert a1.body.inertia_diag == (0.12, 0.39, 0.45)
    assert isinstance(a1.legs, C.LegsConfig) and a1.legs.link_com[2] == (0.00472659, 0.0, -0.131975)
    assert a1.tail.pitch_range == pytest.approx((-math.pi / 2, math.pi))
    assert a1.tail.yaw_range == pytest.approx((math.radians(-80), math.radians(80)))
    with pytest.raises(dataclasses.FrozenInstanceError):
        a1.tail.mass = 2.0  # type: ignore[misc]
    platform = C.load_robot("test_platform")
    assert platform.legs is None and platform.landing == C.LandingConfig(3000.0, 300.0)
    assert a1.hash() != platform.hash()


def test_real_onboard_loads_and_resolves_relative_references() -> None:
    cfg = C.load_onboard()
    assert cfg.source == (REAL_DIR / "onboard.yaml").absolute()
    assert cfg.robot == C.load_robot("a1_tail")
    assert cfg.imu == C.load_device("imu", REAL_DIR / "devices/lpms_be1.yaml")
    assert [m.can_id for m in cfg.tail_motors.motors] == [1, 2]
    assert cfg.vesc.can_bitrate == cfg.can.bitrate == 1_000_000
    assert cfg.paths.library == Path("/var/lib/tailright/library/active.tlib")
    assert isinstance(cfg.loops.control_hz, float) and isinstance(cfg.imu.stream_rate_hz, int)
    # acc_calibrated (bit 1) + gyro_align_calibrated (bit 7) + quaternion (bit 11); 15 + 12 + 12 + 16 bytes
    assert cfg.imu.output_mask == 0x882 and cfg.imu.frame_bytes == 55


def test_lpms_field_table_matches_the_lpms_packets() -> None:
    lpms = pytest.importorskip("onboard.drivers.lpms.packets")
    assert {f.name: (f.bit, f.count) for f in lpms.FIELDS} == C.LPMS_OUTPUT_FIELDS


def test_lpms_frame_size_matches_protocol_example() -> None:
    # lpms/PROTOCOL.md section 5: calibrated acc + calibrated gyro + quaternion + Euler = 67 bytes (41 in 16 bit)
    imu = C.load_device("imu", REAL_DIR / "devices/lpms_be1.yaml")
    fields = ("acc_calibrated", "gyro_align_calibrated", "quaternion", "euler")
    assert dataclasses.replace(imu, output_fields=fields).frame_bytes == 67
    assert dataclasses.replace(imu, output_fields=fields, precision="fixed16").frame_bytes == 41


def test_differential_matrix_and_inverse() -> None:
    diff = C.load_device("differential", REAL_DIR / "devices/differential.yaml")
    assert diff.matrix.shape == (2, 2)
    np.testing.assert_allclose(diff.matrix @ diff.inverse, np.eye(2))
    np.testing.assert_allclose(diff.inverse, [[1.0, 1.0], [1.0, -1.0]])


def test_hash_ignores_formatting_and_key_order_but_not_values(tmp_path: Path) -> None:
    original = C.load_robot("a1_tail")
    tree = yaml.safe_load((REAL_DIR / "robots/a1_tail.yaml").read_text())
    shuffled = {k: tree[k] for k in reversed(list(tree))}
    shuffled["tail"] = {k: shuffled["tail"][k] for k in sorted(shuffled["tail"])}
    text = yaml.safe_dump(shuffled, sort_keys=False, default_flow_style=True)
    text = text.replace("mass: 1.25", "mass: 1.250").replace("gravity: 9.81", "gravity: 981.0e-2")
    (tmp_path / "r.yaml").write_text("# reformatted\n" + text)
    reformatted = C.load_robot(tmp_path / "r.yaml")
    assert reformatted == original and reformatted.hash() == original.hash()
    heavier = dataclasses.replace(original, tail=dataclasses.replace(original.tail, mass=1.75))
    assert len(heavier.hash()) == 64 and heavier.hash() != original.hash()
    assert original.hash() == C.config_hash(original)      # the cached identity is the computed one


def test_replace_and_with_overrides_are_validated() -> None:
    robot = C.load_robot("a1_tail")
    heavier = C.with_overrides(robot, {"tail.mass": 1.75, "tail.length_range": [0.1, 0.5]})
    assert heavier.tail.mass == 1.75 and heavier.tail.length_range == (0.1, 0.5)
    assert robot.tail.mass == 1.25
    with pytest.raises(ConfigError, match=r"tail\.mass = -1\.0: out of range \(allowed: > 0\)"):
        C.with_overrides(robot, {"tail.mass": -1})
    with pytest.raises(ConfigError, match="did you mean 'mass'"):
        C.with_overrides(robot, {"tail.mas": 1.0})
    with pytest.raises(ConfigError, match=r"length_range = \(0\.5, 0\.1\): upside down"):
        dataclasses.replace(robot.tail, length_range=(0.5, 0.1))
    onboard = C.load_onboard()
    with pytest.raises(ConfigError, match=r"loops\.control_hz = 1000\.0: above the IMU stream rate"):
        C.with_overrides(onboard, {"loops.control_hz": 1000})


def test_env_var_overrides_config_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    cfg = copy_cfg(tmp_path)
    edit(cfg, "robots/a1_tail.yaml", {"tail.mass": 2.5})
    monkeypatch.setenv(C.CONFIG_DIR_ENV, str(cfg))
    assert C.config_dir() == cfg
    assert C.load_robot("a1_tail").tail.mass == 2.5
    assert C.load_onboard().source == (cfg / "onboard.yaml").absolute()


def test_yaml_1_2_exponent_floats_are_numbers(tmp_path: Path) -> None:
    cfg = copy_cfg(tmp_path)
    path = cfg / "devices/ak60_6.yaml"
    path.write_text(path.read_text().replace("reply_timeout_s: 0.01", "reply_timeout_s: 1e-2"))
    assert C.load_device("tail_motors", path).reply_timeout_s == 0.01


# --------------------------------------------------------------------------------------------
# one test per kind of error (tmp copies of the real files with one value changed)
# --------------------------------------------------------------------------------------------

ROBOT = "robots/a1_tail.yaml"
PLATFORM = "robots/test_platform.yaml"
IMU = "devices/lpms_be1.yaml"
AK = "devices/ak60_6.yaml"
DIFF = "devices/differential.yaml"
VESC = "devices/vesc.yaml"
ONBOARD = "onboard.yaml"

# (file edited, {key: new value}, file blamed, key blamed, text fragments)
CASES = {
    "missing key": (ROBOT, {"tail.mass": DELETE}, ROBOT, "tail.mass", "missing key", "> 0"),
    "missing section": (ONBOARD, {"loops": DELETE}, ONBOARD, "loops", "missing key"),
    "unknown key": (ROBOT, {"tail.lenght_range": [0.1, 0.4]}, ROBOT, "tail.lenght_range",
                    "unknown key; did you mean 'length_range'?"),
    "bool is not an int": (IMU, {"baud": True}, IMU, "baud", "= True", "wrong type bool, expected an integer"),
    "float is not an int": (AK, {"motors[0].can_id": 1.0}, AK, "motors[0].can_id", "expected an integer"),
    "string is not a number": (ROBOT, {"tail.mass": "heavy"}, ROBOT, "tail.mass", "'heavy'", "a number"),
    "bool is not a number": (ROBOT, {"gravity": True}, ROBOT, "gravity", "wrong type bool"),
    "nan": (ROBOT, {"tail.mass": float("nan")}, ROBOT, "tail.mass", "not finite"),
    "list length": (ROBOT, {"body.inertia_diag": [0.1, 0.2]}, ROBOT, "body.inertia_diag", "exactly 3"),
    "scalar for list": (ROBOT, {"tail.torque_limit": 9.0}, ROBOT, "tail.torque_limit", "a list of 2 items"),
    "null section": (ONBOARD, {"can": None}, ONBOARD, "can", "expected a mapping"),
    "mass out of range": (ROBOT, {"tail.mass": -1.25}, ROBOT, "tail.mass", "= -1.25", "out of range", "> 0"),
    "inertia element": (ROBOT, {"body.inertia_diag[1]": 0.0}, ROBOT, "body.inertia_diag[1]", "= 0.0", "> 0"),
    "nested element": (ROBOT, {"legs.link_inertia_diag[2][1]": -1.0}, ROBOT, "legs.link_inertia_diag[2][1]", "> 0"),
    "AK can id range": (AK, {"motors[1].can_id": 0x800}, AK, "motors[1].can_id", "= 2048", "<= 2047"),
    "VESC id range": (VESC, {"can_id": 255}, VESC, "can_id", "<= 254"),
    "baud set": (IMU, {"baud": 9600}, IMU, "baud", "not allowed", "115200, 230400, 256000, 460800, 921600"),
    "stream rate set": (IMU, {"stream_rate_hz": 200}, IMU, "stream_rate_hz", "one of 5, 10, 50, 100, 250, 500"),
    "output field name": (IMU, {"output_fields": ["acc_calibrated", "gyro"]}, IMU, "output_fields[1]",
                          "'gyro'", "gyro_align_calibrated"),
    "output field twice": (IMU, {"output_fields": ["quaternion", "quaternion"]}, IMU, "output_fields",
                           "repeated"),
    "precision set": (IMU, {"precision": "float64"}, IMU, "precision", "float32, fixed16"),
    "transport set": (VESC, {"transport": "spi"}, VESC, "transport", "can, uart"),
    "can interface set": (ONBOARD, {"can.interface": "pcan"}, ONBOARD, "can.interface",
                          "socketcan, slcan, virtual, serial"),
    "direction set": (AK, {"motors[0].direction": 0}, AK, "motors[0].direction", "one of 1, -1"),
    "range upside down": (ROBOT, {"tail.length_range": [0.49, 0.12]}, ROBOT, "tail.length_range", "upside down"),
    "triangle inequality": (PLATFORM, {"body.inertia_diag": [0.05, 0.1, 0.22]}, PLATFORM, "body.inertia_diag",
                            "each principal value <= sum of the other two"),
    "pitch range without 0": (ROBOT, {"tail.pitch_range_deg": [10.0, 180.0]}, ROBOT, "tail.pitch_range_deg",
                              "must contain 0"),
    "landing length unreachable": (ROBOT, {"tail.landing_length_fraction": 0.2}, ROBOT,
                                   "tail.landing_length_fraction", "shorter than length_range min"),
    "posture outside joint range": (ROBOT, {"legs.flight_posture[2]": 0.0}, ROBOT, "legs.flight_posture[2]",
                                    "outside its joint range"),
    "legs missing on an a1": (ROBOT, {"legs": None}, ROBOT, "legs", "a1 has legs"),
    "legs on a cuboid": (PLATFORM, {"body.kind": "cuboid", "legs": yaml.safe_load(
        (REAL_DIR / ROBOT).read_text())["legs"]}, PLATFORM, "legs", "cuboid has no legs"),
    "control rate above IMU stream": (ONBOARD, {"loops.control_hz": 1000}, ONBOARD, "loops.control_hz",
                                      "= 1000.0", "imu.stream_rate_hz = 500"),
    "IMU stream below control rate": (IMU, {"stream_rate_hz": 250}, ONBOARD, "loops.control_hz",
                                      "imu.stream_rate_hz = 250"),
    "AK id used twice": (AK, {"motors[1].can_id": 1}, AK, "motors[1].can_id", "used twice"),
    "VESC host id equals its id": (VESC, {"host_can_id": 10}, VESC, "host_can_id", "equals can_id"),
    "LPMS bandwidth above baud": (IMU, {"baud": 230400}, IMU, "stream_rate_hz", "needs 275000 bit/s",
                                  "above baud 230400"),
    "differential singular": (DIFF, {"motor_to_joint": [[0.5, 0.5], [1.0, 1.0]]}, DIFF, "motor_to_joint",
                              "singular"),
    "keepalive not below timeout": (VESC, {"keepalive_period_s": 1.0}, VESC, "keepalive_period_s",
                                    "command_timeout_s = 1"),
    "torque limit above firmware range": (AK, {"torque_limit": 20.0}, AK, "torque_limit", "t_max = 15"),
    "VESC bitrate differs from bus": (VESC, {"can_bitrate": 500000}, VESC, "can_bitrate",
                                      "can.bitrate = 1000000"),
    "bus not at AK rate": (ONBOARD, {"can.bitrate": 500000}, ONBOARD, "can.bitrate", "AK60-6"),
    "telemetry above control rate": (ONBOARD, {"loops.telemetry_hz": 1000}, ONBOARD, "loops.telemetry_hz",
                                     "above loops.control_hz = 500"),
    "link telemetry above control rate": (ONBOARD, {"link.telemetry_hz": 501}, ONBOARD, "link.telemetry_hz",
                                          "above loops.control_hz"),
    "IMU in degrees": (IMU, {"units": "deg"}, IMU, "units", "the daemon needs rad"),
    "IMU without quaternion": (IMU, {"output_fields": ["acc_calibrated", "gyro_raw"]}, IMU, "output_fields",
                               "lacks an orientation"),
    "IMU mount differs from robot": (IMU, {"mount_rpy_deg": [0.0, 0.0, 90.0]}, IMU, "mount_rpy_deg",
                                     "differs from the robot's"),
    "tail joint torque beyond motors": (ROBOT, {"tail.torque_limit": [12.0, 9.0]}, ROBOT, "tail.torque_limit",
                                        "needs 10.5 N m per motor"),
    "motor angles would wrap": (AK, {"mit_ranges.p_max": 4.0}, ROBOT, "tail.pitch_range_deg", "would wrap"),
    "missing referenced file": (ONBOARD, {"devices.vesc": "devices/vesk.yaml"}, ONBOARD, "devices.vesc",
                                "does not exist"),
    "empty path": (ONBOARD, {"paths.log_dir": ""}, ONBOARD, "paths.log_dir", "empty path"),
    "id out of MAVLink range": (ONBOARD, {"link.system_id": 0}, ONBOARD, "link.system_id", ">= 1"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_each_bad_value_fails_at_load_with_one_message(case: str, tmp_path: Path) -> None:
    edited, changes, blamed, key, *fragments = CASES[case]
    cfg = copy_cfg(tmp_path)
    edit(cfg, edited, changes)
    with pytest.raises(ConfigError) as info:
        load_for(cfg, edited)()
    assert_error(info.value, cfg / blamed, key, *fragments)


def write_text_case(tmp_path: Path, rel: str, old: str, new: str) -> Path:
    cfg = copy_cfg(tmp_path)
    path = cfg / rel
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new, 1))
    return path


def test_yaml_syntax_error_names_file_and_line(tmp_path: Path) -> None:
    path = write_text_case(tmp_path, VESC, "can_id: 10\n", "can_id: [10\n")
    with pytest.raises(ConfigError) as info:
        C.load_device("vesc", path)
    line = path.read_text().splitlines().index("can_id: [10") + 1
    assert info.value.line is not None and abs(info.value.line - line) <= 1
    assert str(info.value).startswith(f"{path}:{info.value.line}: YAML syntax error")


def test_duplicate_key_is_an_error_with_its_line(tmp_path: Path) -> None:
    path = write_text_case(tmp_path, VESC, "can_id: 10\n", "can_id: 10\ncan_id: 11\n")
    line = path.read_text().splitlines().index("can_id: 11") + 1
    with pytest.raises(ConfigError, match=rf"{path}:{line}: YAML syntax error: duplicate key 'can_id'"):
        C.load_device("vesc", path)


@pytest.mark.parametrize("text, fragment", [("", "empty file"), ("- 1\n- 2\n", "expected a mapping"),
                                            ("1: 2\n", "key is not a string")])
def test_file_that_is_not_a_mapping(tmp_path: Path, text: str, fragment: str) -> None:
    path = tmp_path / "r.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=fragment) as info:
        C.load_robot(path)
    assert str(path) in str(info.value)


def test_unreadable_and_unknown_names(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read"):
        C.load_device("vesc", tmp_path / "nope.yaml")
    with pytest.raises(ConfigError, match=r"unknown robot \(allowed: a1_tail, test_platform"):
        C.load_robot("a2_tail")
    with pytest.raises(ConfigError, match="allowed: imu, tail_motors, differential, vesc"):
        C.load_device("lidar", REAL_DIR / IMU)


# --------------------------------------------------------------------------------------------
# property test: arbitrary mutations either load or raise ConfigError, nothing else
# --------------------------------------------------------------------------------------------

FILES = (ROBOT, PLATFORM, IMU, AK, DIFF, VESC, ONBOARD)
TREES = {rel: yaml.safe_load((REAL_DIR / rel).read_text()) for rel in FILES}

scalars = (st.none() | st.booleans() | st.integers(-(2**70), 2**70) | st.floats(allow_nan=True)
           | st.text(max_size=12) | st.sampled_from([0, 1, -1, 0.0, 500, 1_000_000, "can", "rad", "pitch"]))
values = st.recursive(scalars, lambda inner: st.lists(inner, max_size=4)
                      | st.dictionaries(st.text(max_size=8), inner, max_size=3), max_leaves=8)


def all_paths(tree: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    out = []
    items = tree.items() if isinstance(tree, dict) else enumerate(tree) if isinstance(tree, list) else ()
    for k, v in items:
        out.append(prefix + (k,))
        out.extend(all_paths(v, prefix + (k,)))
    return out


def is_number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def node_at(tree: Any, path: tuple[Any, ...]) -> Any:
    for p in path:
        tree = tree[p]
    return tree


@st.composite
def mutated(draw: st.DrawFn) -> tuple[str, Any]:
    """One real file with 1-3 random edits: scale a number (reaches range and cross-field checks),
    replace any node by a random value, delete or rename a key; rarely the whole file replaced."""
    rel = draw(st.sampled_from(FILES))
    tree = yaml.safe_load(yaml.safe_dump(TREES[rel]))  # deep copy
    for _ in range(draw(st.integers(1, 3))):
        paths = all_paths(tree)
        numbers = [p for p in paths if is_number(node_at(tree, p))]
        action = draw(st.sampled_from(["scale", "scale", "replace", "delete", "rename"]))
        if not paths or (action == "scale" and not numbers):
            break
        path = draw(st.sampled_from(numbers if action == "scale" else paths))
        parent, key = node_at(tree, path[:-1]), path[-1]
        if action == "scale":
            factor = draw(st.sampled_from([-1, 0, 0.5, 2, 10]) | st.floats(-4, 4))
            parent[key] = float(parent[key] * factor) if isinstance(parent[key], float) else int(parent[key] * factor)
        elif action == "replace":
            parent[key] = draw(values)
        elif action == "delete":
            del parent[key]
        elif isinstance(parent, dict):
            parent[draw(st.text(min_size=1, max_size=8))] = parent.pop(key)
    if draw(st.integers(0, 9)) == 0:
        tree = draw(values)
    return rel, tree


@pytest.fixture(scope="module")
def base_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return copy_cfg(tmp_path_factory.mktemp("cfg"))


@settings(max_examples=250, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(mutated())
def test_mutated_files_load_or_raise_config_error(base_dir: Path, case: tuple[str, Any]) -> None:
    rel, tree = case
    with tempfile.TemporaryDirectory(dir=base_dir.parent) as tmp:
        cfg = Path(tmp) / "firmware_cfg"
        shutil.copytree(base_dir, cfg)
        (cfg / rel).write_text(yaml.safe_dump(tree, allow_unicode=True))
        try:
            loaded = load_for(cfg, rel)()
        except ConfigError as err:
            assert err.file is not None and "\n" not in str(err)
            return
        assert isinstance(loaded, (C.RobotConfig, C.OnboardConfig))
        robot = loaded if isinstance(loaded, C.RobotConfig) else loaded.robot
        assert len(robot.hash()) == 64
