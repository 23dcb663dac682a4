"""MAVLink FTP server: byte-exact against onboard/link/PROTOCOL.md, refusals with exact NAKs, real pymavlink client."""
from __future__ import annotations

import errno
import logging
import os
import struct
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from onboard.link.ftp import (MAX_DATA, PAYLOAD_BYTES, FtpError, FtpLimits, FtpPacket, MavFtpServer, Op,
                                   file_crc32, mavlink_crc32, parse_packet)
from tests.mavlink_harness import Daemon, connect, library_bytes, make_cfg, run_link

CLIENT = (255, 190)


def req(seq: int, opcode: int, data: bytes = b"", offset: int = 0, session: int = 0, size: int | None = None) -> bytes:
    return FtpPacket(seq, session, opcode, len(data) if size is None else size, 0, 0, offset, data).pack()


def reply(server: MavFtpServer, payload: bytes, client=CLIENT, may_write: bool = True) -> FtpPacket:
    result = server.handle(payload, client, may_write)
    replies = result.replies if result.deferred is None else result.deferred()
    assert len(replies) == 1
    assert len(replies[0]) == PAYLOAD_BYTES
    return parse_packet(replies[0])


def nak(packet: FtpPacket) -> tuple[int, ...]:
    assert packet.opcode == Op.NAK, packet
    return tuple(packet.data)


@pytest.fixture
def server(tmp_path: Path) -> MavFtpServer:
    root = tmp_path / "lib"
    root.mkdir()
    return MavFtpServer(root, protected=frozenset({"active.tlib"}))


# --- link/PROTOCOL.md sections 1-2, byte for byte-----------------------------------------------

def test_crc32_vectors_are_not_zlib():
    import zlib
    assert mavlink_crc32(b"123456789") == 0x2DFD2D88
    assert zlib.crc32(b"123456789") == 0xCBF43926
    assert mavlink_crc32(b"hello") == 0xF032519B
    assert mavlink_crc32(b"lo", mavlink_crc32(b"hel")) == 0xF032519B  # continues over chunks


def test_protocol_note_create_write_ack_bytes(server: MavFtpServer):
    (server.root / "tail").mkdir()
    create = req(5, Op.CREATE_FILE, b"/tail/params.bin")
    assert create[:12] == bytes.fromhex("050000061000000000000000") and create[12:28] == b"/tail/params.bin"
    assert reply(server, create).opcode == Op.ACK
    write = req(6, Op.WRITE_FILE, bytes.fromhex("DEADBEEF"), offset=80)
    assert write[:16] == bytes.fromhex("06000007040000005000000" "0DEADBEEF")
    ack = server.handle(write, CLIENT).replies[0]
    assert ack == bytes.fromhex("070000800007000050000000").ljust(PAYLOAD_BYTES, b"\0")
    assert (server.root / "tail" / "params.bin").read_bytes() == bytes(80) + bytes.fromhex("DEADBEEF")


def test_protocol_note_nak_file_not_found_bytes(server: MavFtpServer):
    out = server.handle(req(7, Op.CREATE_FILE, b"/nodir/params.bin"), CLIENT).replies[0]
    assert out == bytes.fromhex("08000081010600000000000" "00A").ljust(PAYLOAD_BYTES, b"\0")


def test_protocol_note_reset_sessions_frame_parses_zero_extended(server: MavFtpServer):
    from pymavlink.dialects.v20 import common as mavlink

    class Sink:
        def write(self, b):
            self.b = bytes(b)

    sink = Sink()
    mav = mavlink.MAVLink(sink, 255, 190)
    mav.send(mav.file_transfer_protocol_encode(0, 1, 191, req(0, Op.RESET_SESSIONS)))
    assert sink.b == bytes.fromhex("FD070000 00FFBE6E0000 00 01BF00000002 8284".replace(" ", ""))
    msg = mavlink.MAVLink(None).parse_buffer(sink.b)[0]
    assert len(msg.payload) == 251  # the parser zero-extends the 7 bytes on the wire
    packet = reply(server, bytes(msg.payload))
    assert (packet.opcode, packet.req_opcode, packet.seq, packet.size) == (Op.ACK, Op.RESET_SESSIONS, 1, 0)


# --- NAKs: exact codes and sizes --------------------------------------------------------------

@pytest.mark.parametrize("path", [b"../x.tlib", b"/../../etc/passwd", b"sub/../../x", b"..", b"a/..\\..\\b"])
def test_traversal_refused_with_eacces(server: MavFtpServer, path: bytes):
    for op in (Op.CREATE_FILE, Op.OPEN_FILE_RO, Op.LIST_DIRECTORY, Op.REMOVE_FILE, Op.CALC_FILE_CRC32):
        assert nak(reply(server, req(1, op, path))) == (FtpError.FAIL_ERRNO, errno.EACCES)
    assert not (server.root.parent / "x.tlib").exists()


def test_symlink_out_of_root_refused(server: MavFtpServer, tmp_path: Path):
    secret = tmp_path / "secret.txt"
    secret.write_bytes(b"key")
    (server.root / "link.tlib").symlink_to(secret)
    (server.root / "dirlink").symlink_to(tmp_path)
    assert nak(reply(server, req(1, Op.OPEN_FILE_RO, b"link.tlib"))) == (FtpError.FAIL_ERRNO, errno.EACCES)
    assert nak(reply(server, req(2, Op.CREATE_FILE, b"dirlink/new.tlib"))) == (FtpError.FAIL_ERRNO, errno.EACCES)
    assert secret.read_bytes() == b"key" and not (tmp_path / "new.tlib").exists()


def test_absolute_path_is_inside_the_virtual_root(server: MavFtpServer):
    # "/etc/passwd" names <root>/etc/passwd: absent, never the robot's /etc/passwd
    assert nak(reply(server, req(1, Op.OPEN_FILE_RO, b"/etc/passwd"))) == (FtpError.FILE_NOT_FOUND,)
    (server.root / "x.tlib").write_bytes(b"abc")
    ack = reply(server, req(2, Op.OPEN_FILE_RO, b"/x.tlib"))
    assert ack.opcode == Op.ACK and ack.size == 4 and struct.unpack("<I", ack.data) == (3,)


def test_active_library_is_write_protected(server: MavFtpServer):
    (server.root / "active.tlib").write_bytes(b"old")
    (server.root / "slot0.tlib").write_bytes(b"new")
    for payload in (req(1, Op.CREATE_FILE, b"active.tlib"), req(2, Op.OPEN_FILE_WO, b"/active.tlib"),
                    req(3, Op.REMOVE_FILE, b"active.tlib"), req(4, Op.TRUNCATE_FILE, b"active.tlib"),
                    req(5, Op.RENAME, b"slot0.tlib\0active.tlib"), req(6, Op.RENAME, b"active.tlib\0x.tlib"),
                    req(7, Op.REMOVE_DIRECTORY, b"/")):
        assert nak(reply(server, payload)) == (FtpError.FILE_PROTECTED,)
    assert (server.root / "active.tlib").read_bytes() == b"old"
    assert reply(server, req(8, Op.OPEN_FILE_RO, b"active.tlib")).opcode == Op.ACK  # reading is fine


def test_writes_refused_while_armed_and_unsigned(tmp_path: Path):
    armed = [False]
    server = MavFtpServer(tmp_path, is_armed=lambda: armed[0])
    assert reply(server, req(1, Op.CREATE_FILE, b"a.tlib")).opcode == Op.ACK
    armed[0] = True  # arming mid-upload stops the upload
    assert nak(reply(server, req(2, Op.WRITE_FILE, b"xx"))) == (FtpError.FILE_PROTECTED,)
    assert nak(reply(server, req(3, Op.CREATE_FILE, b"b.tlib"))) == (FtpError.FILE_PROTECTED,)
    armed[0] = False
    assert nak(reply(server, req(4, Op.WRITE_FILE, b"xx"), may_write=False)) == (FtpError.FAIL_ERRNO, errno.EPERM)
    assert reply(server, req(5, Op.LIST_DIRECTORY, b"/"), may_write=False).opcode == Op.ACK
    assert server.counters.refused_unsigned == 1 and server.counters.refused_protected == 2
    assert (tmp_path / "a.tlib").read_bytes() == b""


def test_oversized_write_and_truncate_refused(tmp_path: Path):
    server = MavFtpServer(tmp_path, limits=FtpLimits(max_file_bytes=1000))
    assert reply(server, req(1, Op.CREATE_FILE, b"big.tlib")).opcode == Op.ACK
    assert reply(server, req(2, Op.WRITE_FILE, b"x" * 10, offset=990)).opcode == Op.ACK
    assert nak(reply(server, req(3, Op.WRITE_FILE, b"x" * 11, offset=990))) == (FtpError.FAIL_ERRNO, errno.EFBIG)
    assert nak(reply(server, req(4, Op.WRITE_FILE, b"x", offset=0xFFFFFFFF))) == (FtpError.FAIL_ERRNO, errno.EFBIG)
    assert nak(reply(server, req(5, Op.TRUNCATE_FILE, b"big.tlib", offset=1001))) == (FtpError.FAIL_ERRNO,
                                                                                       errno.EFBIG)
    assert (tmp_path / "big.tlib").stat().st_size == 1000


def test_sessions_are_per_client_and_limited(tmp_path: Path):
    server = MavFtpServer(tmp_path, limits=FtpLimits(max_sessions=2))
    a, b, c = (255, 190), (254, 190), (253, 1)
    assert reply(server, req(1, Op.CREATE_FILE, b"a.bin"), a).opcode == Op.ACK
    assert reply(server, req(1, Op.CREATE_FILE, b"b.bin"), b).opcode == Op.ACK  # same session number
    assert nak(reply(server, req(1, Op.CREATE_FILE, b"c.bin"), c)) == (FtpError.NO_SESSIONS_AVAILABLE,)
    reply(server, req(2, Op.WRITE_FILE, b"AAA"), a)
    reply(server, req(2, Op.WRITE_FILE, b"BB"), b)
    assert (tmp_path / "a.bin").read_bytes() == b"AAA" and (tmp_path / "b.bin").read_bytes() == b"BB"
    assert nak(reply(server, req(3, Op.WRITE_FILE, b"x", session=7), a)) == (FtpError.INVALID_SESSION,)
    assert reply(server, req(4, Op.RESET_SESSIONS), a).opcode == Op.ACK
    assert server.open_sessions == 1  # only the requester's sessions were reset
    assert nak(reply(server, req(5, Op.TERMINATE_SESSION), a)) == (FtpError.INVALID_SESSION,)


def test_writes_are_idempotent_in_any_order(tmp_path: Path):
    server = MavFtpServer(tmp_path)
    data = os.urandom(1000)
    blocks = [(o, data[o:o + 80]) for o in range(0, 1000, 80)]
    reply(server, req(1, Op.CREATE_FILE, b"u.tlib"))
    order = blocks[::-1] + blocks[3:6] + blocks[::2]  # reversed, then retransmissions
    for seq, (offset, block) in enumerate(order, start=2):
        ack = reply(server, req(seq, Op.WRITE_FILE, block, offset=offset))
        assert (ack.opcode, ack.offset, ack.seq, ack.req_opcode) == (Op.ACK, offset, seq + 1, Op.WRITE_FILE)
    assert (tmp_path / "u.tlib").read_bytes() == data


def test_unknown_and_with_time_opcodes(server: MavFtpServer):
    for op in (Op.LIST_DIRECTORY_WITH_TIME, 99, Op.ACK):
        packet = reply(server, req(3, op, b"/"))
        assert nak(packet) == (FtpError.UNKNOWN_COMMAND,) and packet.size == 1 and packet.req_opcode == op


def test_size_field_above_239_is_invalid_data_size(server: MavFtpServer):
    assert nak(reply(server, req(1, Op.CREATE_FILE, b"x", size=240))) == (FtpError.INVALID_DATA_SIZE,)


def test_burst_read_streams_and_ends_with_eof(tmp_path: Path):
    server = MavFtpServer(tmp_path, limits=FtpLimits(burst_packets=4))
    data = os.urandom(3 * 100)  # exactly 3 chunks of 100: the 4th read finds EOF
    (tmp_path / "f.bin").write_bytes(data)
    assert reply(server, req(1, Op.OPEN_FILE_RO, b"f.bin")).opcode == Op.ACK
    packets = [parse_packet(p) for p in server.handle(req(10, Op.BURST_READ_FILE, size=100), CLIENT).replies]
    assert [p.seq for p in packets] == [11, 12, 13, 14]
    assert [p.offset for p in packets] == [0, 100, 200, 300]
    assert b"".join(p.data for p in packets[:3]) == data and [p.burst_complete for p in packets[:3]] == [0, 0, 0]
    assert nak(packets[3]) == (FtpError.EOF,)
    more = [parse_packet(p) for p in server.handle(req(20, Op.BURST_READ_FILE, size=239, offset=50), CLIENT).replies]
    assert [(p.offset, p.size, p.burst_complete) for p in more] == [(50, 239, 0), (289, 11, 1)]
    assert nak(reply(server, req(30, Op.READ_FILE, size=10, offset=300))) == (FtpError.EOF,)


def test_list_directory_entries_and_eof(server: MavFtpServer):
    (server.root / "b.tlib").write_bytes(b"12345")
    (server.root / "sub").mkdir()
    (server.root / "dangling").symlink_to("/nonexistent")
    packet = reply(server, req(1, Op.LIST_DIRECTORY, b"/"))
    assert packet.data == b"Fb.tlib\t5\0Dsub\0"
    assert nak(reply(server, req(2, Op.LIST_DIRECTORY, b"/", offset=2))) == (FtpError.EOF,)


def test_crc_is_deferred_and_matches(server: MavFtpServer):
    data = os.urandom(3_000_000)
    (server.root / "f.bin").write_bytes(data)
    result = server.handle(req(1, Op.CALC_FILE_CRC32, b"f.bin"), CLIENT)
    assert result.replies == () and result.deferred is not None
    packet = parse_packet(result.deferred()[0])
    assert packet.size == 4 and struct.unpack("<I", packet.data)[0] == mavlink_crc32(data) == file_crc32(
        server.root / "f.bin")


def test_rename_mkdir_rmdir_remove(server: MavFtpServer):
    (server.root / "a.tlib").write_bytes(b"a")
    assert reply(server, req(1, Op.RENAME, b"a.tlib\0b.tlib")).opcode == Op.ACK
    assert reply(server, req(2, Op.CREATE_DIRECTORY, b"d")).opcode == Op.ACK
    assert nak(reply(server, req(3, Op.CREATE_DIRECTORY, b"d"))) == (FtpError.FILE_EXISTS,)
    assert reply(server, req(4, Op.REMOVE_DIRECTORY, b"d")).opcode == Op.ACK
    assert reply(server, req(5, Op.REMOVE_FILE, b"b.tlib")).opcode == Op.ACK
    assert nak(reply(server, req(6, Op.REMOVE_FILE, b"b.tlib"))) == (FtpError.FILE_NOT_FOUND,)
    assert nak(reply(server, req(7, Op.RENAME, b"nothing"))) == (FtpError.INVALID_DATA_SIZE,)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(payload=st.one_of(st.binary(max_size=260),
                         st.builds(lambda op, seq, sess, size, off, data: FtpPacket(seq, sess, op, size, 0, 0, off,
                                                                                    data).pack(),
                                   st.integers(0, 255), st.integers(0, 0xFFFF), st.integers(0, 3),
                                   st.integers(0, 255), st.integers(0, 0xFFFFFFFF), st.binary(max_size=MAX_DATA))),
       may_write=st.booleans())
def test_arbitrary_payloads_never_raise(tmp_path: Path, payload: bytes, may_write: bool):
    root = tmp_path / "h"
    root.mkdir(exist_ok=True)
    server = MavFtpServer(root, limits=FtpLimits(max_file_bytes=4096, max_sessions=4))
    result = server.handle(payload, CLIENT, may_write)
    replies = result.replies + (result.deferred() if result.deferred else ())
    for raw in replies:
        p = parse_packet(raw)
        assert len(raw) == PAYLOAD_BYTES and p.opcode in (Op.ACK, Op.NAK)
        if p.opcode == Op.NAK:
            assert p.size == (2 if p.data[0] == FtpError.FAIL_ERRNO else 1)
    assert all(root in Path(os.path.realpath(p)).parents for p in root.rglob("*"))
    server.close()


# --- the real pymavlink client over UDP ---------------------------------------------------------

def test_pymavlink_mavftp_uploads_lists_and_reads_back(tmp_path: Path):
    from pymavlink import mavftp
    cfg = make_cfg(tmp_path)
    data = library_bytes(2, 20)
    src = tmp_path / "up.tlib"
    src.write_bytes(data)
    logging.getLogger().setLevel(logging.WARNING)

    def client(addr):
        conn = connect(addr)
        ftp = mavftp.MAVFTP(conn, 1, 1)  # default settings: 80-byte blocks, 5 in flight
        assert ftp.cmd_put([str(src), "slot0.tlib"]).error_code == 0
        assert ftp.process_ftp_reply("put", timeout=20).error_code == 0
        listing = ftp.cmd_list(["/"])
        back = ftp.read("slot0.tlib", len(data))
        ftp.cmd_get(["slot0.tlib", str(tmp_path / "back.tlib")])
        got = ftp.process_ftp_reply("OpenFileRO", timeout=10)
        missing = ftp.cmd_rm(["nope.tlib"])
        conn.close()
        return listing, back, got, missing

    listing, back, got, missing = run_link(cfg, Daemon(), client)
    assert listing.error_code == 0
    assert [(e.name, e.size_b) for e in listing.directory_listing] == [("slot0.tlib", len(data))]
    assert back == data
    assert got.error_code == 0 and (tmp_path / "back.tlib").read_bytes() == data
    assert missing.error_code == FtpError.FILE_NOT_FOUND
    assert (tmp_path / "library" / "slot0.tlib").read_bytes() == data


@pytest.mark.parametrize("opcode", [Op.OPEN_FILE_RO, Op.OPEN_FILE_WO, Op.CREATE_FILE, Op.CALC_FILE_CRC32])
def test_a_fifo_in_the_library_directory_is_refused_at_once(server: MavFtpServer, opcode: int):
    """Open/Create on a FIFO must neither block the event loop (a plain open waits for the other
    end forever) nor open it: a NAK at once, the server still answering."""
    import threading
    os.mkfifo(server.root / "fifo")
    box: dict = {}
    worker = threading.Thread(target=lambda: box.setdefault("p", reply(server, req(1, opcode, b"/fifo"))), daemon=True)
    worker.start()
    worker.join(5.0)
    if worker.is_alive():     # unblock the stuck open before failing
        os.close(os.open(server.root / "fifo", os.O_RDWR | os.O_NONBLOCK))
        pytest.fail(f"FTP opcode {opcode} blocked on a FIFO")
    code = nak(box["p"])
    assert code in ((FtpError.FAIL_ERRNO, errno.EINVAL), (FtpError.FAIL_ERRNO, errno.ENXIO),
                    (FtpError.FILE_NOT_FOUND,)), code
    assert reply(server, req(2, Op.CREATE_FILE, b"/slot1.tlib", session=1)).opcode == Op.ACK   # still serving
