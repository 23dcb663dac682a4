"""Test harness for the ground link: a real MavlinkLink in the test's event loop, real pymavlink
clients in a worker thread (they block), a minimal daemon object standing in for tailrightd.

The daemon here is not a fake of anything on the wire: it is the other side of the link's narrow
Python interface (arm / disarm / release / library_activated / params_changed), recording calls.
"""
from __future__ import annotations

import asyncio
import dataclasses
import os
from pathlib import Path
from typing import Any, Callable

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

from onboard.config import OnboardConfig, load_onboard, load_robot, with_overrides  # noqa: E402
from onboard.link.mavlink import LinkStatus, MavlinkLink  # noqa: E402
from onboard.plans.tlib import encode_library  # noqa: E402
from tests.plan_builders import make_library, make_plan  # noqa: E402

GCS_SYS, GCS_COMP = 255, 190


class Daemon:
    """The daemon side of the link interface, with settable pre-arm failures."""

    def __init__(self) -> None:
        self.armed = False
        self.failing: tuple[str, ...] = ()
        self.activated: list[Any] = []
        self.configs: list[OnboardConfig] = []
        self.releases = 0
        self.phase = "IDLE"
        self.prepared = False
        self.check_delay_s = 0.0
        self.library_problem = ""

    def is_armed(self) -> bool:
        return self.armed

    def arm(self) -> tuple[str, ...]:
        if not self.failing:
            self.armed, self.phase = True, "ARMED"
        return self.failing

    def disarm(self) -> None:
        self.armed, self.phase = False, "IDLE"

    def release(self) -> str:
        if not self.armed:
            return "not armed"
        self.releases += 1
        self.phase = "FLIGHT"
        return ""

    def prepare(self, height: float | None = None) -> str:
        if self.phase != "IDLE":
            return f"prepare refused in {self.phase} (allowed in IDLE only)"
        self.prepared = True
        self.prepare_height = height
        return ""

    def relax(self) -> None:
        self.prepared = False

    def arm_confirmation(self) -> Any:
        import concurrent.futures
        done: concurrent.futures.Future = concurrent.futures.Future()
        done.set_result("")      # arm() armed at once: the link answers without IN_PROGRESS
        return done

    def check_library(self, library: Any) -> Any:
        """The daemon's own checks (worker thread): `check_delay_s` long, refusing with
        `library_problem` if set."""
        import time
        time.sleep(self.check_delay_s)
        if self.library_problem:
            from onboard.plans.records import LibraryError
            raise LibraryError(self.library_problem)
        return ("prepared", library)

    def library_activated(self, activated: Any) -> str:
        self.activated.append(activated)
        return ""

    def params_changed(self, cfg: OnboardConfig) -> None:
        self.configs.append(cfg)

    def status(self) -> LinkStatus:
        return LinkStatus(phase=self.phase, phase_number=1 if self.armed else 0, armed=self.armed,
                          prearm_failures=self.failing, quat=(0.0, 0.0, 0.0, 1.0), tail=(0.1, -0.2, 0.49),
                          imu_ok=True, motors_ok=True, logger_ok=True)


def make_cfg(tmp: Path, key_file: str = "", url: str = "udpin:127.0.0.1:0") -> OnboardConfig:
    lib_dir = tmp / "library"
    lib_dir.mkdir(exist_ok=True)
    return with_overrides(load_onboard(), {
        "paths.library": str(lib_dir / "active.tlib"), "paths.library_dir": str(lib_dir),
        "paths.log_dir": str(tmp / "log"), "paths.param_file": str(tmp / "params.yaml"),
        "link.url": url, "link.key_file": key_file,
    })


def library_bytes(n_plans: int = 2, n: int = 20, names: str = "ab") -> bytes:
    robot = load_robot("a1_tail")
    plans = [make_plan(f"{names[0]}{i}", "2dof" if i % 2 == 0 else "3dof", (0.1 * i, 0.3, -0.2), n=n)
             for i in range(n_plans)]
    return encode_library(dataclasses.replace(make_library(plans), robot_hash=robot.hash()), robot=robot)


def connect(addr: tuple[str, int], key: bytes | None = None, source_system: int = GCS_SYS,
            source_component: int = GCS_COMP) -> Any:
    """A pymavlink ground station talking to the link; waits for the link's heartbeat."""
    conn = mavutil.mavlink_connection(f"udpout:{addr[0]}:{addr[1]}", source_system=source_system,
                                      source_component=source_component)
    if key is not None:
        conn.setup_signing(key, sign_outgoing=True)
    conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    hb = conn.wait_heartbeat(timeout=5)
    assert hb is not None, "no heartbeat from the link"
    return conn


def run_link(cfg: OnboardConfig, daemon: Daemon, client: Callable[[tuple[str, int]], Any], *,
             timeout: float = 40.0, tick_hz: float = 50.0,
             after: Callable[[MavlinkLink], None] | None = None, link_kwargs: dict | None = None) -> Any:
    """Run the link in a fresh event loop while `client(address)` runs in a thread; return its result."""

    async def main() -> Any:
        loop = asyncio.get_running_loop()
        link = MavlinkLink(cfg, daemon, **(link_kwargs or {}))
        await link.open()
        stop = asyncio.Event()

        async def ticker() -> None:
            while not stop.is_set():
                link.tick(loop.time(), daemon.status())
                await asyncio.sleep(1.0 / tick_hz)

        task = asyncio.create_task(ticker())
        try:
            return await asyncio.wait_for(loop.run_in_executor(None, client, link.local_address), timeout)
        finally:
            stop.set()
            await task
            await link.drain()
            if after is not None:
                after(link)
            link.close()

    return asyncio.run(main())


class RawGcs:
    """A ground station on a bare UDP socket: exact control over every frame (replays, garbage,
    several frames in one datagram), with pymavlink's codec for building and reading frames."""

    def __init__(self, addr: tuple[str, int], key: bytes | None = None, timestamp: int | None = None,
                 source_system: int = GCS_SYS, source_component: int = GCS_COMP) -> None:
        import socket

        from pymavlink.dialects.v20 import common as mavlink
        self.addr = addr
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.frames: list[bytes] = []
        self.mav = mavlink.MAVLink(self, source_system, source_component)
        self.mav.robust_parsing = True
        self.rx = mavlink.MAVLink(None)
        self.rx.robust_parsing = True
        if key is not None:
            import time as _time
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = 3
            self.mav.signing.timestamp = timestamp if timestamp is not None else int(
                (_time.time() - 1_420_070_400) * 100_000)

    def write(self, frame: bytes) -> None:  # pymavlink's "file": keep the packed frame
        self.frames.append(bytes(frame))

    def frame(self, msg: Any) -> bytes:
        self.mav.send(msg)
        return self.frames[-1]

    def send(self, msg: Any) -> bytes:
        raw = self.frame(msg)
        self.sock.sendto(raw, self.addr)
        return raw

    def send_raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.addr)

    def collect(self, seconds: float, until: Callable[[Any], bool] | None = None) -> list[Any]:
        """Messages received for `seconds` (or until `until(msg)` is true)."""
        import socket
        import time as _time
        out: list[Any] = []
        end = _time.monotonic() + seconds
        while _time.monotonic() < end:
            try:
                data, _ = self.sock.recvfrom(65536)
            except socket.timeout:
                continue
            for m in self.rx.parse_buffer(data) or []:
                if m.get_type() == "BAD_DATA":
                    continue
                out.append(m)
                if until is not None and until(m):
                    return out
        return out

    def close(self) -> None:
        self.sock.close()
