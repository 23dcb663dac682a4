"""The telemetry peer table: spoofed source ports cannot push the ground station out, on an
unsigned link (a station that is heard keeps its slot) and on a signed one (a signing station
takes a slot from unsigned ones). Real sockets, real frames."""
from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from host_tools import keygen
from onboard.link.mavlink import MAX_PEERS
from onboard.link.peers import PeerTable
from onboard.link.signing import load_key
from tests.mavlink_harness import Daemon, RawGcs, make_cfg, run_link

pytestmark = pytest.mark.timeout(60)


def _heartbeat(gcs: RawGcs) -> None:
    gcs.send(gcs.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0))


def _spoof_then_listen(addr, key: bytes | None, gcs_first: bool) -> tuple[int, int]:
    """64 spoofed source ports send unsigned heartbeats; the ground station (signed if `key`)
    keeps sending; how many ATTITUDE_QUATERNIONs it receives in the second after the flood."""
    gcs = RawGcs(addr, key=key)
    if gcs_first:
        _heartbeat(gcs)
        gcs.collect(0.3)
    spoofers = [RawGcs(addr, source_system=200) for _ in range(64)]
    try:
        for s in spoofers:
            _heartbeat(s)
        if not gcs_first:
            _heartbeat(gcs)
        gcs.collect(0.3)
        _heartbeat(gcs)
        msgs = gcs.collect(1.0)
    finally:
        for s in spoofers:
            s.close()
        gcs.close()
    return sum(m.get_type() == "ATTITUDE_QUATERNION" for m in msgs), len(spoofers)


def test_spoofed_ports_do_not_evict_a_heard_ground_station_on_an_unsigned_link(tmp_path: Path) -> None:
    counters = {}
    got, _ = run_link(make_cfg(tmp_path), Daemon(), lambda addr: _spoof_then_listen(addr, None, True),
                      after=lambda link: counters.update(vars(link.counters)))
    assert got >= 5, got          # link.telemetry_hz = 10: the station still sees the robot
    assert counters["peers_refused"] >= 64 - MAX_PEERS and counters["peers_evicted"] == 0


def test_a_signing_ground_station_gets_a_slot_after_a_spoofed_flood(tmp_path: Path) -> None:
    key_path = keygen.write_key(tmp_path / "k.key")
    cfg = make_cfg(tmp_path, key_file=str(key_path))
    counters = {}
    got, _ = run_link(cfg, Daemon(), lambda addr: _spoof_then_listen(addr, load_key(key_path), False),
                      after=lambda link: counters.update(vars(link.counters)))
    assert got >= 5, got
    assert counters["peers_evicted"] == 1


def test_peer_table_rules() -> None:
    t = PeerTable(2, timeout_s=10.0)
    assert t.heard(("a", 1), 0.0, False) and t.heard(("b", 1), 1.0, True)
    assert not t.heard(("c", 1), 2.0, False) and t.refused == 1          # no live entry evicted
    assert t.heard(("d", 1), 3.0, True) and ("a", 1) not in t            # signed takes the unsigned slot
    assert t.heard(("e", 1), 4.0, True) and ("b", 1) not in t            # all signed: the oldest goes
    assert not t.heard(("f", 1), 5.0, False)
    t.prune(13.5)
    assert t.addresses() == [("e", 1)] and t.heard(("f", 1), 14.0, False)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 20), st.booleans(), st.floats(0.0, 3.0)), max_size=120))
def test_peer_table_never_overflows_and_unsigned_traffic_never_evicts(events) -> None:
    """Any sequence of (source port, signed?, time step): the table stays bounded, and a peer
    that is heard within the timeout is only ever evicted by an authenticated newcomer."""
    table, now = PeerTable(4, timeout_s=10.0), 0.0
    for port, signed, dt in events:
        now += dt
        table.prune(now)
        before = set(table.addresses())
        evicted = table.evicted
        table.heard(("10.0.0.1", port), now, signed)
        assert len(table) <= 4
        gone = before - set(table.addresses())
        assert not gone or (signed and table.evicted == evicted + 1 and len(gone) == 1)
