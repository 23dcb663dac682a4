"""`tailrightd` / `python -m onboard`: run the onboard daemon from its configuration.

Builds the production transports from the config (the LPMS UART, the CAN bus through
python-can: socketcan on the robot, slcan / virtual on a bench, the VESC UART if configured),
starts the MCAP logger process, raises the control thread to real time where permitted, and
runs the daemon until SIGTERM or SIGINT, which stop it cleanly: STOPPING=1, the tail limp
(zero command, then EXIT_MOTOR_MODE), the VESC at zero current, the log closed.

Exit codes: 0 stopped by a signal; 1 start-up or runtime failure (systemd restarts it);
2 bad command line; 78 (EX_CONFIG) bad configuration, which a restart cannot fix.
"""
from __future__ import annotations

import argparse
import asyncio
import logging
import signal
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Literal, Sequence

if TYPE_CHECKING:
    # imported where used at run time: `--check` and `--help` must not pay for the daemon stack
    from onboard.app.daemon import Daemon
    from onboard.config import OnboardConfig
    from onboard.drivers.legs import RobotLegPort
    from onboard.link.mavlink import MavlinkLink
    from onboard.records.logger import Logger

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_USAGE = 2
EXIT_CONFIG = 78

log = logging.getLogger("tailrightd")


def _rt_priority(text: str) -> int:
    """SCHED_FIFO priorities are 1..99 on Linux (sched_get_priority_max); 0 = normal scheduling."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 0 <= value <= 99:
        raise argparse.ArgumentTypeError(f"--rt-priority {text!r}: allowed 0 (normal scheduling) or 1..99 (SCHED_FIFO)")
    return value


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="tailrightd", description="Tailright onboard daemon (tail controller).")
    p.add_argument("--config", type=Path, default=None,
                   help="onboard.yaml (default: $TAILRIGHT_CONFIG_DIR/onboard.yaml, else the repository's)")
    p.add_argument("--rt-priority", type=_rt_priority, default=50, metavar="N",
                   help="SCHED_FIFO priority of the control thread, 1..99; 0 = normal scheduling (default 50)")
    p.add_argument("--cpu", type=int, action="append", default=[], metavar="N",
                   help="pin the control thread to this CPU (repeatable; default: as systemd's CPUAffinity)")
    p.add_argument("--no-mlock", action="store_true", help="do not lock the daemon's memory")
    p.add_argument("--without-legs", action="store_true",
                   help="run the tail only and leave the legs to the A1's own controller")
    p.add_argument("--no-logger", action="store_true",
                   help="no MCAP logger process (bench use: arming is refused with logger_running)")
    p.add_argument("--no-link", action="store_true", help="no MAVLink link (link.url is not opened)")
    p.add_argument("--check", action="store_true", help="load and check the configuration, then exit")
    p.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"))
    return p


def main(argv: Sequence[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:     # argparse: --help is 0, a usage error 2
        return int(exc.code or 0)
    logging.basicConfig(level=args.log_level, stream=sys.stderr,
                        format="%(levelname)s %(name)s: %(message)s")
    from onboard.config import ConfigError, load_onboard
    try:
        cfg = load_onboard(args.config)
    except ConfigError as exc:
        log.error("configuration: %s", exc)
        return EXIT_CONFIG
    if args.check:
        print(f"{cfg.source}: ok (robot {cfg.robot.name}, IMU {cfg.imu.port}, CAN {cfg.can.interface} "
              f"{cfg.can.channel}, VESC over {cfg.vesc.transport})")
        return EXIT_OK
    legs = _legs(cfg, args.without_legs)
    if legs is False:
        return EXIT_CONFIG
    try:
        return asyncio.run(_serve(cfg, args, legs or None))
    except KeyboardInterrupt:  # a second Ctrl-C during shutdown
        return EXIT_FAILURE


def _legs(cfg: OnboardConfig, without: bool) -> RobotLegPort | Literal[False] | None:
    """The leg port, None without legs, False if the robot has legs this build cannot drive."""
    if cfg.robot.legs is None or without:
        return None
    from onboard.drivers.legs import LegsUnavailableError, RobotLegPort
    try:
        return RobotLegPort()
    except LegsUnavailableError as exc:
        log.error("%s; or start with --without-legs to run the tail alone", exc)
        return False


async def _serve(cfg: OnboardConfig, args: argparse.Namespace, legs: RobotLegPort | None) -> int:
    from onboard.transports.can import CanTransport, CanTransportError
    from onboard.app.daemon import Daemon, DaemonError, Transports
    from onboard.app.rt import configure_control_thread
    from onboard.app.sd_notify import SdNotifier
    from onboard.transports.serial import SerialTransport

    clock = time.monotonic
    notifier = SdNotifier.from_environment()
    link = None
    logger = None if args.no_logger else _start_logger(cfg)
    try:
        try:
            can_transport = CanTransport.from_config(cfg.can, clock=clock)
        except CanTransportError as exc:
            log.error("%s", exc)
            return EXIT_FAILURE
        vesc_uart = SerialTransport(cfg.vesc.uart_port, cfg.vesc.uart_baud) if cfg.vesc.transport == "uart" else None
        transports = Transports(imu=SerialTransport(cfg.imu.port, cfg.imu.baud), can=can_transport,
                                vesc_uart=vesc_uart)
        daemon = Daemon(cfg, clock=clock, transports=transports, legs=legs, notifier=notifier,
                        log_sink=logger, session_prefix=time.strftime("tailright-%Y%m%d-%H%M%S"), journal=True)
        if not args.no_link:
            link = await _open_link(cfg, daemon)
            if link is None:
                return EXIT_CONFIG
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, _on_signal, daemon, sig)
        # After the logger process and before any thread of ours: both start as SCHED_OTHER.
        configure_control_thread(args.rt_priority or None, args.cpu, lock=not args.no_mlock)
        try:
            await daemon.start()
        except DaemonError as exc:
            log.error("%s", exc)
            notifier.stopping(f"start-up failed: {exc}")
            return EXIT_FAILURE
        await daemon.run()
        return EXIT_OK
    finally:
        if link is not None:
            link.close()
        if logger is not None:
            logger.stop()
        notifier.close()


def _on_signal(daemon: Daemon, sig: signal.Signals) -> None:
    log.info("%s: stopping", sig.name)
    daemon.stop()


async def _open_link(cfg: OnboardConfig, daemon: Daemon) -> MavlinkLink | None:
    """The MAVLink link on link.url; the parameters persisted by it apply to the daemon."""
    from onboard.link.mavlink import MavlinkLink
    try:
        link = MavlinkLink(cfg, daemon)
        await link.open()
    except (OSError, ValueError) as exc:     # bad url, port in use, unreadable signing key
        log.error("MAVLink link (link.url = %s): %s", cfg.link.url, exc)
        return None
    daemon.link = link
    if link.params.config != cfg:
        daemon.params_changed(link.params.config)
    return link


def _start_logger(cfg: OnboardConfig) -> Logger:
    from onboard.config.urdf import build_urdf
    from onboard.records.logger import Logger, LoggerSettings
    logger = Logger(LoggerSettings(log_dir=Path(cfg.paths.log_dir), robot_description=build_urdf(cfg.robot)))
    logger.start()
    return logger


if __name__ == "__main__":
    sys.exit(main())
