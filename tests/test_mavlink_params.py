"""Parameter protocol: table from the config schema, range checks, persistence, pymavlink client."""
from __future__ import annotations

import math
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from onboard.config import load_onboard
from onboard.link.params import ParamServer, ParamStore, build_table, float32
from tests.mavlink_harness import Daemon, connect, make_cfg, run_link


def _server(tmp_path: Path, armed: bool = False) -> tuple[ParamServer, list]:
    changes: list = []
    cfg = make_cfg(tmp_path)
    return ParamServer(cfg, ParamStore(Path(cfg.paths.param_file)), lambda: armed, changes.append), changes


def test_table_names_keys_and_ranges_follow_the_schema():
    table = build_table()
    assert len({p.name for p in table}) == len(table) and all(len(p.name) <= 16 for p in table)
    by = {p.name: p for p in table}
    assert by["DET_TD_ACC_G"].key == "detector.touchdown_accel_g"
    # the safe ranges are closed; where the schema is tighter it wins (timeouts: gt 0 -> open low end)
    assert (by["DET_TD_ACC_G"].low, by["DET_TD_ACC_G"].low_open) == (2.5, False)
    assert (by["DET_REL_ACC_G"].high, by["DET_REL_ACC_G"].high_open) == (0.5, False)
    assert (by["TO_IMU_S"].low, by["TO_IMU_S"].low_open, by["TO_IMU_S"].high) == (0.0, True, 0.2)
    assert by["DET_REL_SAMP"].integer and not by["DET_TD_ACC_G"].integer
    cfg = load_onboard()
    for p in table:  # the shipped YAML is inside every range
        section, name = p.key.split(".")
        assert p.problem(float(getattr(getattr(cfg, section), name))) == ""


def test_set_in_range_changes_config_and_persists(tmp_path: Path):
    server, changes = _server(tmp_path)
    reply = server.set("DET_TD_ACC_G", 2.7000000476837)  # what a float32 2.7 looks like on the wire
    assert reply.text == "" and reply.values[0].value == pytest.approx(2.7)
    assert server.config.detector.touchdown_accel_g == 2.7 and changes[-1] is server.config
    reply.persist()
    assert yaml.safe_load(Path(server.store.path).read_text()) == {"detector.touchdown_accel_g": 2.7}


@pytest.mark.parametrize("name, value, why", [
    ("DET_TD_ACC_G", 1.0, "out of range [2.5, 6]"),
    ("DET_TD_ACC_G", 25.0, "out of range"),
    ("DET_REL_ACC_G", 0.999, "out of range [0.1, 0.5]"),    # a still robot would release itself
    ("DET_REL_SAMP", 1, "out of range [5, 50]"),
    ("DET_TD_ACC_G", 1.0001, "out of range [2.5, 6]"),
    ("LNK_TELEM_HZ", 1e-30, "out of range [1, 50]"),
    ("DET_TD_ACC_G", math.nan, "not finite"),
    ("DET_REL_SAMP", 2.5, "not a whole number"),
    ("TO_IMU_S", 0.0005, "IMU period"),  # the schema allows > 0, the cross-field invariant does not
])
def test_refused_values_answer_the_unchanged_value_and_say_why(tmp_path: Path, name, value, why):
    server, changes = _server(tmp_path)
    before = server.request_read(name, -1).values[0].value
    reply = server.set(name, value)
    assert reply.values[0].value == before and reply.persist is None and changes == []
    assert why in reply.text and name in reply.text


def test_refused_while_armed(tmp_path: Path):
    server, _ = _server(tmp_path, armed=True)
    reply = server.set("PH_STANCE_S", 2.0)
    assert "armed" in reply.text and reply.values[0].value == 1.5


def test_read_by_index_and_name_and_unknown(tmp_path: Path):
    server, _ = _server(tmp_path)
    assert server.request_read("", 0).values[0].name == "DET_REL_ACC_G"
    assert server.request_read("PH_STANCE_S", -1).values[0].value == 1.5
    assert server.request_read("NOPE", -1).values == () and "unknown" in server.request_read("NOPE", -1).text
    assert server.request_read("", 99).values == ()
    assert "unknown" in server.set("NOPE", 1.0).text


def test_persisted_file_applied_leniently_at_start(tmp_path: Path):
    cfg = make_cfg(tmp_path)
    Path(cfg.paths.param_file).write_text(yaml.safe_dump({
        "phases.stance_time_s": 3.0, "detector.touchdown_accel_g": 99.0, "bogus.key": 1, "link.telemetry_hz": "x"}))
    server = ParamServer(cfg, ParamStore(Path(cfg.paths.param_file)))
    assert server.config.phases.stance_time_s == 3.0 and server.config.detector.touchdown_accel_g == 2.5
    assert len(server.load_problems) == 3
    Path(cfg.paths.param_file).write_text("{{{ not yaml")
    assert "unreadable" in ParamServer(cfg, ParamStore(Path(cfg.paths.param_file))).load_problems[0]


def test_float32_spelling():
    assert float32(2.7000000476837) == 2.7 and float32(0.05) == 0.05 and float32(10) == 10.0


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(content=st.dictionaries(st.sampled_from([p.key for p in build_table()] + ["x.y", "detector"]),
                               st.one_of(st.floats(allow_nan=True), st.integers(-10**6, 10**6), st.text(max_size=5),
                                         st.booleans(), st.none())))
def test_any_param_file_content_is_survived(tmp_path: Path, content: dict):
    cfg = make_cfg(tmp_path)
    path = tmp_path / "p.yaml"
    path.write_text(yaml.safe_dump(content))
    out, accepted, problems = ParamStore(path).apply(cfg, build_table())
    assert len(accepted) + len(problems) == len(content)


def test_pymavlink_client_lists_sets_and_the_value_survives_a_restart(tmp_path: Path):
    cfg = make_cfg(tmp_path)

    def set_client(addr):
        conn = connect(addr)
        conn.mav.param_request_list_send(1, 1)
        got = {}
        while len(got) < 13:
            m = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=3)
            assert m is not None
            got[m.param_id] = m
        conn.mav.param_set_send(1, 1, b"PH_STANCE_S", 2.25, 9)
        echo = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=3)
        conn.mav.param_set_send(1, 1, b"PH_STANCE_S", 50.0, 9)  # out of range
        seen = {}
        while len(seen) < 2:
            m = conn.recv_match(type=["PARAM_VALUE", "STATUSTEXT"], blocking=True, timeout=3)
            assert m is not None
            seen[m.get_type()] = m
        refused, text = seen["PARAM_VALUE"], seen["STATUSTEXT"]
        conn.close()
        return got, echo, refused, text

    got, echo, refused, text = run_link(cfg, Daemon(), set_client)
    assert sorted(got) == sorted(p.name for p in build_table())
    assert {m.param_count for m in got.values()} == {13} and sorted(m.param_index for m in got.values()) == list(
        range(13))
    assert (echo.param_id, echo.param_value) == ("PH_STANCE_S", 2.25)
    assert refused.param_value == 2.25 and "out of range" in text.text

    def read_client(addr):
        conn = connect(addr)
        conn.mav.param_request_read_send(1, 1, b"PH_STANCE_S", -1)
        m = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=3)
        conn.close()
        return m

    daemon = Daemon()
    assert run_link(cfg, daemon, read_client).param_value == 2.25  # a new link reads the file


# name: (lowest accepted, highest accepted, refused below, refused above), as a ground station types them
BOUNDARIES = {
    "DET_REL_ACC_G": (0.1, 0.5, 0.09, 0.51),
    "DET_REL_SAMP": (5, 50, 4, 51),
    "DET_TD_ACC_G": (2.5, 6.0, 2.4, 6.1),
    "DET_TD_SAMP": (1, 2, 0, 3),
    "DET_TD_MIN_S": (0.05, 0.4, 0.04, 0.41),
    "PH_RET_TOL_DEG": (0.5, 10.0, 0.4, 10.1),
    "PH_RET_LEAD_S": (0.0, 0.2, -0.01, 0.21),
    "PH_STANCE_S": (0.2, 10.0, 0.1, 10.1),
    "PH_IDLE_DAMP": (0.01, 1.0, 0.0, 1.01),
    "TO_IMU_S": (0.002, 0.2, 0.0019, 0.201),      # low: one IMU period at 500 Hz (the config's rule)
    "TO_MOTOR_S": (0.001, 0.1, 0.0, 0.101),
    "TO_VESC_S": (0.001, 1.0, 0.0, 1.01),
    "LNK_TELEM_HZ": (1.0, 50.0, 0.9, 51.0),
}


def test_every_tunable_has_its_boundaries_listed():
    assert sorted(BOUNDARIES) == sorted(p.name for p in build_table())


@pytest.mark.parametrize("name", sorted(BOUNDARIES))
def test_boundary_values_round_trip_through_param_set_and_outside_is_refused(tmp_path: Path, name: str):
    """With a pymavlink client: each boundary value, sent as float32, is accepted and echoed;
    just outside is refused with the unchanged value and a STATUSTEXT naming the range."""
    cfg = make_cfg(tmp_path)
    daemon = Daemon()
    low, high, below, above = BOUNDARIES[name]

    def client(addr):
        conn = connect(addr)
        out = []
        for value in (low, high, below, above):
            conn.mav.param_set_send(cfg.link.system_id, cfg.link.component_id, name.encode(), value, 9)
            seen: dict = {}
            while "PARAM_VALUE" not in seen:
                m = conn.recv_match(type=["PARAM_VALUE", "STATUSTEXT"], blocking=True, timeout=3)
                assert m is not None, f"no answer to {name} = {value}"
                seen.setdefault(m.get_type(), m)
            out.append((seen["PARAM_VALUE"].param_value, seen.get("STATUSTEXT")))
        conn.close()
        return out

    (v_low, t_low), (v_high, t_high), (v_below, t_below), (v_above, t_above) = run_link(cfg, daemon, client)
    assert t_low is None and t_high is None, (t_low, t_high)
    assert float32(v_low) == pytest.approx(low) and float32(v_high) == pytest.approx(high)
    key = next(p.key for p in build_table() if p.name == name)
    section, field = key.split(".")
    assert [getattr(getattr(c, section), field) for c in daemon.configs] == [float32(low), float32(high)]
    assert v_below == v_above == v_high                 # refused: the value stays
    for text in (t_below, t_above):
        assert text is not None and name in text.text and ("out of range" in text.text or "shorter" in text.text)
