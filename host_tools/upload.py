"""`tailright upload LIB --to URL`: put a plan library on the robot and make it the active one.

Steps, each with a clear error if it fails:
  1. check the file locally (onboard.plans.tlib.decode_library: the robot would refuse it anyway);
  2. connect (--to, host_tools.link_address: `udpout:ROBOT:PORT` or `ROBOT[:PORT]` sends to a
     robot whose link.url is udpin:0.0.0.0:PORT, `udp:`/`udpin:HOST:PORT` listens here for a
     robot whose link.url is udpout:<this machine>:PORT), send a GCS heartbeat and wait
     --connect-timeout for the robot's;
  3. upload to library_dir/slot<N>.tlib with pymavlink's `mavftp.MAVFTP` (cmd_put +
     process_ftp_reply), showing progress: one updating bar on a terminal, a line per quarter
     otherwise;
  4. ask the robot for the file's CalcFileCRC32 and compare it with our own MAVLink CRC32
     (pymavlink's cmd_crc only logs the value, so the request is made here);
  5. send "select library" (MAV_CMD_USER_2, param1 = slot, param2/3 = CRC halves, param4 = 1) and
     wait for its final COMMAND_ACK (IN_PROGRESS comes at once; ACCEPTED once the daemon has
     installed the library, DENIED once it refused it); a refusal reports the robot's STATUSTEXT reason.

`upload_library(path, url, key=..., timeout=...)` is the same path for scripts and the harness.
Exit status: 0 done, 1 the upload failed (no robot, refused, timed out), 2 a bad argument (the
address, the key file, the slot).
"""
from __future__ import annotations

import argparse
import logging
import multiprocessing
import os
import struct
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

os.environ["MAVLINK20"] = "1"  # before pymavlink.mavutil is imported: sign and speak v2 from the start

from pymavlink import mavftp, mavutil  # noqa: E402

from host_tools.link_address import AddressError, parse_address  # noqa: E402
from onboard.link.ftp import FtpError, FtpPacket, Op, mavlink_crc32, parse_packet  # noqa: E402
from onboard.link.commands import SELECT_LIBRARY, split_crc  # noqa: E402
from onboard.link.library_slots import MAX_SLOT, slot_name  # noqa: E402
from onboard.link.signing import KeyFileError, load_key  # noqa: E402
from onboard.plans.records import LibraryError  # noqa: E402
from onboard.plans.tlib import decode_library  # noqa: E402

GCS_SYSTEM, GCS_COMPONENT = 255, mavutil.mavlink.MAV_COMP_ID_MISSIONPLANNER
WRITE_BLOCK = 239        # the FTP maximum: three times fewer round trips than pymavlink's default 80
WRITE_QUEUE = 8
FINAL_ACK_WAIT_S = 10.0  # after IN_PROGRESS: installing a large library takes seconds on a Pi
CONNECT_TIMEOUT_S = 10.0


class UploadError(RuntimeError):
    """The upload did not make the library active; the message says at which step and why."""


@dataclass(frozen=True)
class UploadResult:
    remote_name: str
    size: int
    crc32: int
    seconds: float
    robot_message: str


def _ftp_settings() -> Any:
    return mavftp.MAVFTPSettings([
        ("debug", int, 0), ("pkt_loss_tx", int, 0), ("pkt_loss_rx", int, 0), ("max_backlog", int, 5),
        ("burst_read_size", int, 239), ("write_size", int, WRITE_BLOCK), ("write_qsize", int, WRITE_QUEUE),
        ("idle_detection_time", float, 3.7), ("read_retry_time", float, 1.0), ("retry_time", float, 0.5),
    ])


def _connect(text: str, key: bytes | None, deadline: float) -> tuple[Any, int, int]:
    address = parse_address(text)
    try:
        conn = mavutil.mavlink_connection(address.url, source_system=GCS_SYSTEM, source_component=GCS_COMPONENT)
    except OSError as exc:
        raise UploadError(f"cannot open {address.url}: {exc.strerror or exc}") from None
    if key is not None:
        conn.setup_signing(key, sign_outgoing=True)
    try:
        while time.monotonic() < deadline:
            conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=1.0)
            if hb is not None and hb.type != mavutil.mavlink.MAV_TYPE_GCS:
                return conn, hb.get_srcSystem(), hb.get_srcComponent()
    except OSError as exc:      # sendto: network unreachable, no route, ...
        conn.close()
        raise UploadError(f"cannot reach a robot at {address.url}: {exc.strerror or exc}") from None
    conn.close()
    hint = (f"is tailrightd running there with link.url = udpin:0.0.0.0:{address.port}?" if address.mode == "out"
            else f"is tailrightd's link.url udpout:<this machine>:{address.port}?")
    if key is not None:
        hint += " and signed with this key?"
    raise UploadError(f"no heartbeat from a robot at {address.url} ({hint})")


def _remote_crc(conn: Any, target: tuple[int, int], name: str, deadline: float) -> int:
    seq = int(time.monotonic() * 1000) & 0xFFFF
    payload = FtpPacket(seq, 0, Op.CALC_FILE_CRC32, len(name), 0, 0, 0, name.encode("ascii")).pack()
    next_send = 0.0
    while time.monotonic() < deadline:
        if time.monotonic() >= next_send:
            conn.mav.file_transfer_protocol_send(0, target[0], target[1], payload)
            next_send = time.monotonic() + 5.0  # the robot computes it off its loop; large files take a moment
        m = conn.recv_match(type="FILE_TRANSFER_PROTOCOL", blocking=True, timeout=0.2)
        if m is None or (m.target_system, m.target_component) != (GCS_SYSTEM, GCS_COMPONENT):
            continue
        p = parse_packet(bytes(m.payload))
        if p.req_opcode != Op.CALC_FILE_CRC32 or p.seq != (seq + 1) & 0xFFFF:
            continue
        if p.opcode == Op.ACK and p.size == 4:
            return struct.unpack("<I", p.data)[0]
        raise UploadError(f"robot refused CalcFileCRC32 of {name}: {_nak_text(p)}")
    raise UploadError(f"timed out waiting for the robot's CRC32 of {name}")


def _nak_text(p: FtpPacket) -> str:
    if not p.data:
        return "NAK without an error code"
    try:
        text = FtpError(p.data[0]).name
    except ValueError:
        text = f"error {p.data[0]}"
    return f"{text} (errno {p.data[1]})" if p.data[0] == FtpError.FAIL_ERRNO and len(p.data) > 1 else text


def _activate(conn: Any, target: tuple[int, int], slot: int, crc: int, deadline: float) -> str:
    """Send SELECT_LIBRARY until a final COMMAND_ACK arrives; return the robot's message."""
    low, high = split_crc(crc)
    texts: list[str] = []
    assembler = TextAssembler()
    confirmation, next_send = 0, 0.0
    while time.monotonic() < deadline:
        if time.monotonic() >= next_send:
            conn.mav.command_long_send(target[0], target[1], SELECT_LIBRARY, confirmation, slot, low, high, 1, 0, 0, 0)
            confirmation = min(confirmation + 1, 255)
            next_send = time.monotonic() + 3.0
        m = conn.recv_match(type=["COMMAND_ACK", "STATUSTEXT"], blocking=True, timeout=0.2)
        if m is None or m.get_srcSystem() != target[0] or m.get_srcComponent() != target[1]:
            continue
        if m.get_type() == "STATUSTEXT":
            text = assembler.add(m)
            if text is not None:
                texts.append(text)
            continue
        if m.command != SELECT_LIBRARY:
            continue
        result = m.result
        if result == mavutil.mavlink.MAV_RESULT_ACCEPTED:
            return "".join(texts[-1:]) or "accepted"
        if result == mavutil.mavlink.MAV_RESULT_IN_PROGRESS:
            # the robot checks and installs it: the final ACK follows; ask again only if it is lost
            next_send = time.monotonic() + FINAL_ACK_WAIT_S
            continue
        if result == mavutil.mavlink.MAV_RESULT_TEMPORARILY_REJECTED:
            next_send = min(next_send, time.monotonic() + 1.0)  # busy (our own retransmission?): wait, ask again
            continue
        reason = _join_texts(texts) or f"MAV_RESULT {result}"
        raise UploadError(f"robot refused the library: {reason}")
    raise UploadError("timed out waiting for the robot to acknowledge the library (select library command)")


class TextAssembler:
    """Joins MAVLink 2 STATUSTEXT chunks (same id, chunk_seq 0, 1, ...; a short chunk ends the text)."""

    def __init__(self) -> None:
        self._parts: dict[int, list[str]] = {}

    def add(self, m: Any) -> str | None:
        raw = m.text.encode("utf-8", "replace") if isinstance(m.text, str) else bytes(m.text)
        text = raw.split(b"\0", 1)[0].decode("utf-8", "replace")
        if m.id == 0:
            return text
        parts = self._parts.setdefault(m.id, [])
        if m.chunk_seq != len(parts):
            self._parts.pop(m.id, None)  # a lost chunk: drop the text rather than garble it
            return None
        parts.append(text)
        if len(raw.rstrip(b"\0")) < 50:
            return "".join(self._parts.pop(m.id))
        return None


def _join_texts(texts: list[str]) -> str:
    refusals = [t for t in texts if ("refused" in t or "failed" in t or "not installed" in t) and "busy" not in t]
    return refusals[-1] if refusals else (texts[-1] if texts else "")


def progress_bar(stream: Any = None, width: int = 30) -> Callable[[float | None], None]:
    """MAVFTP's progress callback (fractions 0..1, None at the end) on stderr: on a terminal one
    bar redrawn in place when the whole percentage changes, otherwise a plain line per quarter
    (MAVFTP calls back once per acknowledged block: hundreds of times for one library)."""
    out = sys.stderr if stream is None else stream
    tty = bool(getattr(out, "isatty", lambda: False)())
    shown = -1
    finished = False

    def show(fraction: float | None) -> None:
        nonlocal finished, shown
        if fraction is None or finished:
            return
        fraction = min(max(fraction, 0.0), 1.0)
        step = int(fraction * 100) if tty else int(fraction * 4) * 25
        if step == shown:
            return
        shown = step
        if tty:
            filled = int(round(fraction * width))
            out.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {step:3d}%" + ("\n" if step == 100 else ""))
        else:
            out.write(f"upload {step}%\n")
        finished = step == 100
        out.flush()
    return show


def upload_in_own_process(path: str | os.PathLike[str], url: str, key: bytes | None = None,
                           timeout: float = 60.0) -> UploadResult:
    """upload_library in a fresh (spawned) process, as from another machine: pymavlink's FTP
    client polls, and in the process of the link it talks to (a harness, a benchmark) it takes
    the GIL from that side's event loop until replies time out."""
    with ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn")) as pool:
        return pool.submit(upload_library, path, url, key, timeout).result()


def upload_library(path: str | os.PathLike[str], url: str, key: bytes | None = None, timeout: float = 60.0,
                   slot: int = 0, progress: Callable[[float | None], None] | None = None,
                   connect_timeout: float = CONNECT_TIMEOUT_S) -> UploadResult:
    """Upload, verify and activate a library; raise UploadError naming the failed step, or
    AddressError (a ValueError) for an address that cannot be used (host_tools.link_address)."""
    if not 0 <= slot <= MAX_SLOT:
        raise UploadError(f"slot {slot} out of range (allowed: 0..{MAX_SLOT})")
    local = Path(path)
    try:
        data = local.read_bytes()
        decode_library(data)
    except OSError as exc:
        raise UploadError(f"{local}: cannot read: {exc.strerror}") from None
    except LibraryError as exc:
        raise UploadError(f"{local}: not a valid plan library, not uploading: {exc}") from None
    crc = mavlink_crc32(data)
    start = time.monotonic()
    deadline = start + timeout
    conn, sysid, compid = _connect(url, key, min(deadline, start + connect_timeout))
    try:
        remote = slot_name(slot)
        ftp = mavftp.MAVFTP(conn, sysid, compid, settings=_ftp_settings())
        started = ftp.cmd_put([str(local), remote], progress_callback=progress)
        if started.error_code != 0:
            raise UploadError(f"cannot start the upload of {local}: FTP error {started.error_code}")
        remaining = max(deadline - time.monotonic(), 4.0)
        done = ftp.process_ftp_reply("put", timeout=remaining)
        if done.error_code != 0:
            raise UploadError(f"upload of {local} to {remote} failed: {_ftp_error_name(done)}")
        remote_crc = _remote_crc(conn, (sysid, compid), remote, deadline)
        if remote_crc != crc:
            raise UploadError(f"CRC32 mismatch after upload: robot has 0x{remote_crc:08x}, "
                              f"{local.name} is 0x{crc:08x} (the transfer lost or changed data; upload again)")
        message = _activate(conn, (sysid, compid), slot, crc, deadline)
    finally:
        conn.close()
    return UploadResult(remote, len(data), crc, time.monotonic() - start, message)


def _ftp_error_name(ret: Any) -> str:
    code = ret.error_code
    try:
        name = mavftp.FtpError(code).name
    except ValueError:
        name = str(code)
    if getattr(ret, "system_error", 0):
        name += f" (errno {ret.system_error}: {os.strerror(ret.system_error)})"
    return name


def add_parser(subparsers: Any) -> None:
    p = subparsers.add_parser("upload", help="upload a plan library to the robot and activate it",
                              description=__doc__.splitlines()[0])
    p.add_argument("library", type=Path, help="the .tlib file")
    p.add_argument("--to", required=True, metavar="ADDRESS",
                   help="the robot: ROBOT[:PORT] or udpout:ROBOT:PORT (send to it, port 14555 by default), "
                        "udp:HOST:PORT or udpin:HOST:PORT (listen here for a robot sending to us)")
    p.add_argument("--key", type=Path, default=None, help="32-byte signing key file (tailright keygen)")
    p.add_argument("--timeout", type=float, default=120.0, help="seconds for the whole upload (default 120)")
    p.add_argument("--connect-timeout", type=float, default=CONNECT_TIMEOUT_S,
                   help=f"seconds to wait for the robot's heartbeat (default {CONNECT_TIMEOUT_S:g})")
    p.add_argument("--slot", type=int, default=0, help=f"upload slot 0..{MAX_SLOT} (default 0)")
    p.set_defaults(func=_run)


def _argument_problem(args: argparse.Namespace) -> str:
    """What is wrong with the arguments ("" if nothing): checked before any network traffic."""
    if not args.library.is_file():
        return f"{args.library}: no such file"
    if not 0 <= args.slot <= MAX_SLOT:
        return f"--slot {args.slot} (allowed: 0..{MAX_SLOT})"
    try:
        parse_address(args.to)
        if args.key is not None:
            load_key(args.key)
    except (AddressError, KeyFileError) as exc:
        return str(exc)
    return ""


def _run(args: argparse.Namespace) -> int:
    logging.getLogger().setLevel(logging.WARNING)  # pymavlink's mavftp logs every step at INFO
    problem = _argument_problem(args)
    if problem:
        print(f"tailright upload: {problem}", file=sys.stderr)
        return 2
    try:
        key = load_key(args.key) if args.key is not None else None
        result = upload_library(args.library, args.to, key=key, timeout=args.timeout, slot=args.slot,
                                progress=progress_bar(), connect_timeout=args.connect_timeout)
    except (UploadError, AddressError, KeyFileError, OSError) as exc:
        print(f"tailright upload: {exc}", file=sys.stderr)
        return 1
    print(f"{args.library} -> {result.remote_name}: {result.size} bytes, crc 0x{result.crc32:08x}, "
          f"{result.seconds:.1f} s; robot: {result.robot_message}")
    return 0
