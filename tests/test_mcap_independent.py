"""Our logs read by MCAP readers that are not the writer's own code: Foxglove's TypeScript
@mcap/core (what Foxglove opens files with), run by node (tests/js/read_mcap.mjs), with the
Foxglove schemas of @foxglove/schemas to compare ours with; and the `mcap` package's reader.

The npm packages are installed on first use into .venv/node (pinned in tests/js/package.json);
the test is skipped only when node or npm is missing on the machine.
"""
from __future__ import annotations

import fcntl
import json
import shutil
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.writer import CompressionType, Writer

from mcap.reader import make_reader

from onboard.common import so3
from onboard.config import load_robot
from onboard.records import foxglove
from onboard.records.logger import LoggerCore, LoggerSettings, read_log
from onboard.records.schema import IMU, JSON_CHANNELS, SESSION, SESSION_END, SESSION_START, LogRing, json_schema
from tests.test_review import generate_drop

FOXGLOVE_TOPICS = {foxglove.TF_TOPIC: "foxglove.FrameTransforms", foxglove.LOG_TOPIC: "foxglove.Log",
                   foxglove.ROBOT_DESCRIPTION_TOPIC: "robot_description", foxglove.LIMITS_TOPIC: "limits"}

REPO = Path(__file__).resolve().parents[1]
JS_DIR = REPO / "tests" / "js"
NODE_DIR = REPO / ".venv" / "node"
SCRIPT = JS_DIR / "read_mcap.mjs"


def _installed(pins: dict[str, str]) -> bool:
    for name, version in pins.items():
        meta = NODE_DIR / "node_modules" / name / "package.json"
        if not meta.is_file() or json.loads(meta.read_text()).get("version") != version:
            return False
    return True


@pytest.fixture(scope="module")
def node_modules() -> Path:
    node, npm = shutil.which("node"), shutil.which("npm")
    if node is None or npm is None:
        pytest.skip(f"independent MCAP reader needs node and npm on PATH (node: {node}, npm: {npm})")
    pins = json.loads((JS_DIR / "package.json").read_text())["dependencies"]
    NODE_DIR.mkdir(parents=True, exist_ok=True)
    with open(NODE_DIR / ".install.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # xdist workers: one installs, the others wait
        if not _installed(pins):
            for name in ("package.json", "package-lock.json"):  # the lock pins the whole tree
                shutil.copy(JS_DIR / name, NODE_DIR / name)
            proc = subprocess.run([npm, "install", "--prefix", str(NODE_DIR), "--no-audit", "--no-fund",
                                   "--omit=dev", "--ignore-scripts"],
                                  capture_output=True, text=True, timeout=180)
            assert proc.returncode == 0 and _installed(pins), (
                f"npm install of {pins} into {NODE_DIR} failed (is the npm registry reachable?):\n"
                f"{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}")
    return NODE_DIR


def read_with_node(path: Path, modules: Path) -> dict[str, Any]:
    proc = subprocess.run([shutil.which("node") or "node", str(SCRIPT), str(path), str(modules)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, f"read_mcap.mjs failed on {path}:\n{proc.stderr[-3000:]}"
    return json.loads(proc.stdout)


@pytest.fixture(scope="module")
def drop_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return generate_drop(tmp_path_factory.mktemp("drop"))


def _python_counts(path: Path) -> dict[str, int]:
    # review's reader: onboard.records.logger.read_log raises struct.error on some cuts (reported)
    return {topic: len(msgs) for topic, msgs in read_log(path).messages.items()}


def test_complete_log_matches_channels_schemas_counts_and_metadata(drop_log: Path, node_modules: Path) -> None:
    js = read_with_node(drop_log, node_modules)
    st, ix = js["stream"], js["indexed"]
    py = read_log(drop_log)
    assert st["error"] is None and st["footer"] and st["dataEnd"]
    assert st["header"] == {"profile": "", "library": "tailright"}
    # Channels: one per ChannelSpec and the Foxglove ones, JSON messages on a jsonschema schema equal to ours.
    assert set(st["channels"]) == {c.topic for c in JSON_CHANNELS} | set(FOXGLOVE_TOPICS)
    assert {t: st["channels"][t]["schemaName"] for t in FOXGLOVE_TOPICS} == FOXGLOVE_TOPICS
    for spec in JSON_CHANNELS:
        ch = st["channels"][spec.topic]
        assert ch["messageEncoding"] == "json"
        schema = st["schemas"][ch["schemaName"]]
        assert schema["encoding"] == "jsonschema" and schema["schema"] == json_schema(spec)
    # Every message valid against its schema, log time = the record's t_ns + the clock's offset.
    records = sum(len(py.messages[c.topic]) for c in JSON_CHANNELS)
    assert st["problems"] == [] and st["offsets"] == {py.metadata["clock"]["epoch_offset_ns"]: records}
    counts = _python_counts(drop_log)
    assert st["counts"] == counts and sum(counts.values()) > 5000
    assert st["metadata"] == py.metadata and set(py.metadata) == {"config", "limits", "clock", "plan", "sim"}
    # The summary section: statistics and the message index agree with the data.
    assert ix["error"] is None
    assert ix["statistics"]["messageCount"] == sum(counts.values())
    assert ix["statistics"]["channelMessageCounts"] == {t: n for t, n in counts.items() if n}
    assert ix["counts"] == counts and ix["outOfOrder"] == 0
    assert ix["metadata"] == py.metadata
    assert ix["schemas"] == {**{c.topic.strip("/"): "jsonschema" for c in JSON_CHANNELS},
                             **{n: "jsonschema" for n in FOXGLOVE_TOPICS.values()}}
    assert ix["chunks"] > 1


def _small_log(tmp_path: Path, compression: str) -> Path:
    ring = LogRing.create(capacity=256)
    try:
        core = LoggerCore(ring, LoggerSettings(tmp_path, compression=compression), _NoMeta(), clock=lambda: 0.0)
        for action, k in ((SESSION_START, 0), (SESSION_END, 1)):
            if action == SESSION_END:
                rec = IMU.new_record()
                for i in range(100):
                    rec["t_ns"], rec["sensor_timestamp"], rec["quat_xyzw"] = 1000 + i, i, (0.0, 0.0, 0.0, 1.0)
                    ring.put(IMU.id, rec)
            s = SESSION.new_record()
            s["t_ns"], s["action"], s["session"], s["name"] = 10 * k, action, 1, compression.encode()
            ring.put(SESSION.id, s)
        core.step()
        core.close()
        return core.paths[0]
    finally:
        ring.close()


class _NoMeta:
    def get_nowait(self) -> Any:
        import queue
        raise queue.Empty


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_every_logger_compression_reads(tmp_path: Path, node_modules: Path, compression: str) -> None:
    path = _small_log(tmp_path, compression)
    js = read_with_node(path, node_modules)
    assert js["stream"]["error"] is None and js["indexed"]["error"] is None
    assert js["stream"]["counts"]["/imu"] == 100 == js["indexed"]["counts"]["/imu"]
    assert js["stream"]["counts"]["/session"] == 2 and js["stream"]["problems"] == []


def test_cut_off_log_reads_up_to_the_cut(drop_log: Path, tmp_path: Path, node_modules: Path) -> None:
    data = drop_log.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:len(data) * 2 // 3])
    js = read_with_node(cut, node_modules)
    st = js["stream"]
    assert not st["footer"] and st["error"]  # says it is incomplete
    assert js["indexed"]["error"]            # no summary to index from
    py = _python_counts(cut)
    assert st["counts"] == py and 0 < py["/imu"] < _python_counts(drop_log)["/imu"]
    assert st["problems"] == []


def test_schema_check_catches_a_message_that_breaks_its_schema(tmp_path: Path, node_modules: Path) -> None:
    """The JS check is not vacuous: a message off its schema is reported."""
    path = tmp_path / "bad.mcap"
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.NONE)
        w.start(profile="", library="test")
        sid = w.register_schema(name="imu", encoding="jsonschema", data=json.dumps(json_schema(IMU)).encode())
        cid = w.register_channel(topic="/imu", message_encoding="json", schema_id=sid)
        msg = {"t_ns": 5, "sensor_timestamp": 1.5, "quat_xyzw": [0, 0, 1], "gyro_rad_s": [0, 0, 0],
               "acc_m_s2": [0, 0, "x"], "extra": 1}
        w.add_message(channel_id=cid, log_time=7, publish_time=7, sequence=1, data=json.dumps(msg).encode())
        w.finish()
    st = read_with_node(path, node_modules)["stream"]
    problems = " | ".join(st["problems"])
    for needle in ("sensor_timestamp: 1.5 is not integer", "quat_xyzw: 3 < minItems 4",
                   "acc_m_s2[2]: \"x\" is not number|null", "field extra not in the schema"):
        assert needle in problems
    assert st["offsets"] == {"2": 1}   # log time 7 for t_ns 5


def test_foxglove_schemas_epoch_times_and_the_transform_chain(drop_log: Path, node_modules: Path) -> None:
    """What Foxglove needs: its well-known schemas (by name and field, against @foxglove/schemas),
    log times in UTC epoch ns, and /tf frames that chain tail_end -> ... -> world."""
    st = read_with_node(drop_log, node_modules)["stream"]
    assert st["foxglove"] and all(v["known"] and v["equal"] for v in st["foxglove"].values()), st["foxglove"]
    assert set(st["foxglove"]) == {"foxglove.FrameTransforms", "foxglove.Log"}
    py = read_log(drop_log)
    clock = py.metadata["clock"]
    assert clock["time_base"] == "simulation" and clock["t_ns_zero_utc"] == "2026-01-01T00:00:00.000000Z"
    assert 1_767_225_600 <= int(st["firstLogTime"]) // 10**9 < 1_767_225_600 + 3600   # 2026-01-01, not 1970
    imu, tail = py.messages["/imu"], py.messages["/tail_state"]
    offset = int(clock["epoch_offset_ns"])
    base = np.array(load_robot("a1_tail").tail.base_position)
    assert len(st["tf"]) > 5
    for tf in st["tf"]:
        assert tf["resolved"] and tf["chain"] == ["tail_end", "tail_yaw_link", "tail_pitch_link", "body", "world"]
        t_ns = int(tf["t"]) - offset
        ts = next(m for m in tail if m["t_ns"] == t_ns)
        q = [m for m in imu if m["t_ns"] <= t_ns][-1]["quat_xyzw"]
        # independently: p = R_wb (base + Ry(pitch) Rz(yaw) (-L, 0, 0))
        r_bt = so3.quat_to_rot(so3.quat_mul(so3.quat_exp([0.0, ts["pitch_rad"], 0.0]), so3.quat_exp([0.0, 0.0, ts["yaw_rad"]])))
        expected = so3.quat_to_rot(np.array(q)) @ (base + r_bt @ np.array([-ts["length_m"], 0.0, 0.0]))
        got = tf["position"]
        assert [got["x"], got["y"], got["z"]] == pytest.approx(expected.tolist(), abs=1e-9)


def test_the_mcap_python_reader_sees_epoch_times_and_foxglove_messages(drop_log: Path) -> None:
    offset = int(read_log(drop_log).metadata["clock"]["epoch_offset_ns"])
    n = {"records": 0, "tf": 0, "log": 0}
    with open(drop_log, "rb") as f:
        reader = make_reader(f)
        names = {s.name for s in reader.get_summary().schemas.values()}
        assert {"foxglove.FrameTransforms", "foxglove.Log", "robot_description", "imu"} <= names
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            msg = json.loads(message.data)
            assert message.publish_time == message.log_time > 10**18
            if "t_ns" in msg:
                assert message.log_time == msg["t_ns"] + offset
                n["records"] += 1
            elif schema.name == "foxglove.FrameTransforms":
                for tf in msg["transforms"]:
                    assert tf["timestamp"]["sec"] * 10**9 + tf["timestamp"]["nsec"] == message.log_time
                n["tf"] += 1
            elif schema.name == "foxglove.Log":
                assert msg["level"] in (2, 3, 4) and msg["message"] and msg["name"] == "tailrightd.phase"
                n["log"] += 1
            elif channel.topic == "/robot_description":
                assert msg["data"].startswith("<?xml") and "tail_end" in msg["data"]
    assert n["records"] > 5000 and n["tf"] > 100 and n["log"] == 5
