"""MAVSDK (`pip install mavsdk`: the MAVSDK C++ library through its Python binding) against the real
daemon on emulated devices (tests/daemon_rig.py: LPMS on a pty, AK60-6 and VESC responders on a
CAN bus) with its real link: discovery, telemetry, parameters, FTP, arming refused and accepted.

mavsdk 4 replaced the gRPC MAVSDK-Python (`System().connect(...)` with a mavsdk_server) by a
direct binding: `Mavsdk.add_any_connection` + `first_autopilot` is its System.connect, and it
only takes a system whose HEARTBEAT comes from MAV_COMP_ID_AUTOPILOT1.
"""
from __future__ import annotations

import asyncio
import json
from pathlib import Path

import pytest

mavsdk = pytest.importorskip("mavsdk", minversion="4")

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.ftp import FtpAsync  # noqa: E402
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync  # noqa: E402
from mavsdk.asyncio.plugins.param import ParamAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402
from mavsdk.plugins.action import ActionError, ActionResult  # noqa: E402
from mavsdk.plugins.mavlink_direct import MavlinkMessage  # noqa: E402

from onboard.core.phases import Phase  # noqa: E402
from onboard.link.mavlink import MavlinkLink  # noqa: E402
from onboard.records.logger import Logger, LoggerSettings  # noqa: E402
from tests.daemon_rig import pitch_quat, run, until, with_rig  # noqa: E402
from tests.mavlink_harness import library_bytes  # noqa: E402

pytestmark = pytest.mark.timeout(120)
PREPARE = 31012    # MAV_CMD_USER_3


async def _first(stream, pred=lambda _v: True, timeout: float = 10.0):
    async def take():
        async for value in stream:
            if pred(value):
                return value
    return await asyncio.wait_for(take(), timeout)


async def _collect_texts(tele: TelemetryAsync, texts: list[str]) -> None:
    async for st in tele.subscribe_status_text():
        texts.append(st.text)


def test_mavsdk_discovers_streams_sets_uploads_and_arms(tmp_path: Path):
    lib = tmp_path / "upload" / "slot4.tlib"
    lib.parent.mkdir()
    lib.write_bytes(library_bytes(2, 20))

    async def body(rig):
        d = rig.daemon
        rig.imu.quat_wxyz = pitch_quat(0.3)
        link = MavlinkLink(rig.cfg, d)
        await link.open()
        d.link = link
        await until(lambda: link._t0 is not None)
        got: dict = {}
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as sdk:
            await sdk.add_any_connection(f"udpout://127.0.0.1:{link.local_address[1]}")
            system = await sdk.first_autopilot(timeout_s=15.0)
            assert system is not None, "MAVSDK found no autopilot"
            got["system"] = (await system.get_system_id(), await system.has_autopilot(), await system.component_ids())
            tele = TelemetryAsync(system)
            texts: list[str] = []
            collector = asyncio.ensure_future(_collect_texts(tele, texts))
            q = await _first(tele.subscribe_attitude_quaternion(), lambda q: abs(q.y) > 0.1)
            got["quat"] = (q.w, q.x, q.y, q.z)
            got["armed_before"] = await _first(tele.subscribe_armed())
            param = ParamAsync(system)
            got["param"] = await param.get_param_float("DET_TD_ACC_G")
            await param.set_param_float("DET_TD_ACC_G", 2.75)
            got["param_after"] = (await param.get_param_float("DET_TD_ACC_G"), d.cfg.detector.touchdown_accel_g)
            ftp = FtpAsync(system)
            async for _result, _progress in ftp.upload(str(lib), "/"):
                pass
            got["uploaded"] = (Path(rig.cfg.paths.library_dir) / lib.name).read_bytes() == lib.read_bytes()
            action = ActionAsync(system)
            with pytest.raises(ActionError) as refused:
                await action.arm()
            got["refused"] = refused.value.result
            await until(lambda: any("arm refused" in t for t in texts), 5.0, what=lambda: texts)
            got["refusal_text"] = next(t for t in texts if "arm refused" in t)
            direct = MavlinkDirectAsync(system)
            ack = await direct.send_command(MavlinkMessage(
                message_name="COMMAND_LONG", target_system_id=1, target_component_id=1,
                fields_json=json.dumps({"target_system": 1, "target_component": 1, "command": PREPARE,
                                        "confirmation": 0, "param1": 1, "param2": 0, "param3": 0, "param4": 0,
                                        "param5": 0, "param6": 0, "param7": 0})))
            got["prepare_ack"] = json.loads(ack.fields_json)["result"]
            await until(lambda: d.status().failing_checks == (), 10.0, what=lambda: d.status().failing_checks)
            await action.arm()
            got["armed_after"] = await _first(tele.subscribe_armed(), bool)
            got["phase"] = d.state.phase
            await action.disarm()
            await until(lambda: d.state.phase == Phase.IDLE)
            collector.cancel()
        link.close()
        return got

    logger = Logger(LoggerSettings(log_dir=tmp_path / "logs"))
    logger.start()
    try:
        got = run(with_rig(tmp_path, body, log_sink=logger, cfg_extra={"link.url": "udpin:127.0.0.1:0"}), timeout=100)
    finally:
        logger.stop()
    sysid, has_autopilot, components = got["system"]
    assert sysid == 1 and has_autopilot and 1 in components
    w, x, y, z = got["quat"]                                      # the IMU's pitch of 0.3 rad, w first
    assert y == pytest.approx(0.1494, abs=0.01) and w == pytest.approx(0.9888, abs=0.01) and abs(x) < 0.01
    assert got["armed_before"] is False
    assert got["param"] == pytest.approx(2.5) and got["param_after"] == (pytest.approx(2.75), pytest.approx(2.75))
    assert got["uploaded"]
    assert got["refused"] == ActionResult.COMMAND_DENIED
    assert "tail_at_full_length" in got["refusal_text"]           # the failing checks by name
    assert got["prepare_ack"] == 0                                 # MAV_RESULT_ACCEPTED
    assert got["armed_after"] is True and got["phase"] == Phase.ARMED
