"""The daemon in lockstep against the harness's EmulatorSet: virtual time, no threads.

`SimRig` builds the production configuration (500 Hz loops; paths in tmp), the emulator set on
lockstep transports over host_tools.benchmarks.daemon_tick.ScriptedPlant (the robot resting on
a rig until the test drops it), a notify socket stamped with virtual time, and the logger's
shared-memory ring (the logger process cannot run on virtual time). Tests are coroutines run
by `sim_run`; `await rig.wait(pred, seconds)` waits in virtual time.
"""
from __future__ import annotations

import asyncio
import math
from pathlib import Path
from typing import Any

from host_tools.benchmarks.daemon_tick import DropScript, ScriptedPlant, _LockstepLogSink
from onboard.config import load_onboard, with_overrides
from onboard.app.daemon import Daemon
from onboard.app.sd_notify import SdNotifier
from onboard.plans.records import Plan
from sim_harness import virtual_loop as vl
from sim_harness.emulators import AkMotorParams, EmulatorSet, LpmsImperfections, VescParams
from tests.daemon_rig import NotifySocket, write_test_library


class SimRig:
    def __init__(self, tmp: Path, *, tail: str = "2dof", imu_clock_ppm: float = 0.0, legs: bool = False,
                 plans: tuple[Plan, ...] | None = None, **cfg_extra: Any) -> None:
        self.tmp = tmp
        self.with_legs = legs
        self.imu_clock_ppm = imu_clock_ppm
        values = {"paths.library": str(tmp / "active.tlib"), "paths.library_dir": str(tmp),
                  "paths.log_dir": str(tmp / "logs"), "paths.param_file": str(tmp / "params.yaml")}
        values.update(cfg_extra)
        self.cfg = with_overrides(load_onboard(), values)
        write_test_library(self.cfg, Path(self.cfg.paths.library), tail, plans)
        self.plant = ScriptedPlant(DropScript(drop_at=math.inf), self.cfg.robot.tail.length_range)
        self.notify = NotifySocket(tmp / "notify")
        self.messages: list[tuple[float, str]] = []
        self.daemon: Daemon | None = None
        self.silent_imu = False

    async def start(self) -> Daemon:
        loop = asyncio.get_running_loop()
        self.loop = loop
        clock = loop.time
        # Fresh parameter objects: the tests change them (EmulatorSet.from_config's defaults
        # are shared instances).
        self.emus = EmulatorSet.from_config(self.cfg, clock=clock, imperfections=LpmsImperfections(),
                                            vesc_params=VescParams(),
                                            ak_params=(AkMotorParams(seed=1), AkMotorParams(seed=2)))
        if not self.with_legs:
            self.emus.legs = None       # the daemon then has no leg link (as with --without-legs)
        self.emus.lpms.imp.silent = self.silent_imu
        self.emus.lpms.imp.clock_ppm = self.imu_clock_ppm
        self.wiring = self.emus.lockstep_transports(clock, imu_port=self.cfg.imu.port,
                                                    imu_baud=self.cfg.imu.baud)
        self.sink = _LockstepLogSink()
        self.daemon = Daemon(self.cfg, clock=clock, transports=self.wiring.daemon_transports(),
                             notifier=SdNotifier(str(self.notify.path)), log_sink=self.sink, load_in_thread=False)
        self.legs = self.emus.legs
        self.driver = loop.create_task(vl.run_lockstep(self.plant, self.emus.devices, 120.0,
                                                       on_step=self._on_step))
        self.runner = loop.create_task(self.daemon.run())
        await self.wait(lambda: self.daemon.ready, 5.0)
        return self.daemon

    def _on_step(self, k: int, t: float) -> None:
        self.sink.drain()
        self._poll(t)

    def _poll(self, t: float) -> None:
        while True:
            try:
                data = self.notify.sock.recv(4096)
            except BlockingIOError:
                break
            self.messages.append((t, data.decode()))

    def times(self, text: str) -> list[float]:
        self._poll(self.loop.time())
        return [t for t, m in self.messages if text in m.split("\n")]

    async def wait(self, pred, seconds: float, what=None) -> None:
        end = self.loop.time() + seconds
        while not pred():
            if self.runner.done():
                self.runner.result()
            if self.loop.time() > end:
                raise AssertionError("not reached in virtual time" + (f": {what()}" if what else ""))
            await asyncio.sleep(0.002)

    async def armed(self) -> None:
        from onboard.core.phases import Phase
        d = self.daemon
        assert d.prepare() == ""
        await self.wait(lambda: d.status().failing_checks == (), 3.0, lambda: d.status().failing_checks)
        assert d.arm() == ()
        await self.wait(lambda: d.state.phase == Phase.ARMED, 1.0)

    async def stop(self) -> None:
        try:
            if self.daemon is not None and not self.runner.done():
                self.daemon.stop()
                await self.runner
        finally:
            self.driver.cancel()
            self.sink.close()
            self.notify.close()


def sim_run(tmp: Path, body, **kw: Any) -> Any:
    async def main() -> Any:
        rig = SimRig(tmp, **kw)
        await rig.start()
        try:
            return await body(rig)
        finally:
            await rig.stop()
    return vl.run(main())
