"""Ground link: time to upload and activate a 100-plan library over loopback UDP.

The real path end to end: `tailright upload`'s `upload_library` (pymavlink MAVFTP client) against
the daemon's `MavlinkLink` (FTP server, CRC32, full validation, atomic install) running in its
own event loop thread. The anchor is the file size at 1 MB/s, a round figure for a good
telemetry-grade link; loopback removes the radio, so this measures the two Python ends.
"""
from __future__ import annotations

import asyncio
import dataclasses
import logging
import tempfile
import threading
from pathlib import Path
from typing import Any

from host_tools.bench import Figure
from host_tools.benchmarks.plan_library import grid_library
from host_tools.upload import upload_in_own_process
from onboard.config import load_onboard, with_overrides
from onboard.link.mavlink import LinkStatus, MavlinkLink
from onboard.plans.tlib import encode_library

REFERENCE_BYTES_PER_S = 1_000_000


class _Daemon:
    """The daemon side of the link interface: disarmed, accepting libraries."""

    def __init__(self) -> None:
        self.activated: list[Any] = []

    def is_armed(self) -> bool:
        return False

    def arm(self) -> tuple[str, ...]:
        return ("benchmark",)

    def disarm(self) -> None:
        pass

    def release(self) -> str:
        return "benchmark"

    def arm_confirmation(self) -> Any:
        raise AssertionError("arm() always refuses here")

    def check_library(self, library: Any) -> Any:
        return None

    def library_activated(self, activated: Any) -> str:
        self.activated.append(activated)
        return ""

    def params_changed(self, cfg: Any) -> None:
        pass


def _serve(link: MavlinkLink, ready: threading.Event, stop: threading.Event, box: dict) -> None:
    async def main() -> None:
        await link.open()
        box["addr"] = link.local_address
        ready.set()
        loop = asyncio.get_running_loop()
        while not stop.is_set():
            link.tick(loop.time(), LinkStatus())
            await asyncio.sleep(0.02)
        await link.drain()
        link.close()

    asyncio.run(main())


def run() -> list[Figure]:
    logging.getLogger().setLevel(logging.WARNING)
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        (tmp / "library").mkdir()
        cfg = with_overrides(load_onboard(), {
            "paths.library": str(tmp / "library" / "active.tlib"), "paths.library_dir": str(tmp / "library"),
            "paths.param_file": str(tmp / "params.yaml"), "link.url": "udpin:127.0.0.1:0"})
        data = encode_library(dataclasses.replace(grid_library(100), robot_hash=cfg.robot.hash()), robot=cfg.robot)
        src = tmp / "lib.tlib"
        src.write_bytes(data)
        daemon = _Daemon()
        link = MavlinkLink(cfg, daemon)
        ready, stop, box = threading.Event(), threading.Event(), {}
        server = threading.Thread(target=_serve, args=(link, ready, stop, box), daemon=True)
        server.start()
        ready.wait(10)
        try:
            result = upload_in_own_process(src, f"udpout:{box['addr'][0]}:{box['addr'][1]}", timeout=300)
            seconds = result.seconds      # the client's own clock: without the process start
        finally:
            stop.set()
            server.join(30)
    mb = len(data) / 1e6
    return [
        Figure("upload: 100-plan library over loopback", seconds, "s", "size at 1 MB/s",
               len(data) / REFERENCE_BYTES_PER_S,
               note=f"{mb:.2f} MB, {mb / seconds:.2f} MB/s, incl. CRC32 + validation; activated={len(daemon.activated)}"),
        Figure("upload: throughput", mb / seconds, "MB/s", "1 MB/s reference", 1.0,
               note=f"robot: {result.robot_message}"),
    ]
