"""The robot's MAVLink address as a user writes it, turned into a pymavlink connection string.

    udpout:ROBOT:PORT, ROBOT:PORT, ROBOT   send to the robot (its link.url is udpin:0.0.0.0:PORT);
                                           PORT defaults to ROBOT_PORT (14555)
    udp:HOST:PORT, udpin:HOST:PORT         listen on this machine's HOST:PORT for a robot whose
                                           link.url is udpout:<this machine>:PORT

pymavlink's `udp:` binds the address it is given, so `udp:ROBOT:14550` with the robot's address
fails with "Cannot assign requested address"; that case is recognised before pymavlink sees it
and the error says to write `udpout:`. Every problem is an `AddressError` naming the address
and the forms allowed (the command exits 2: the address is the user's to fix).
"""
from __future__ import annotations

import errno
import socket
from dataclasses import dataclass

ROBOT_PORT = 14555
FORMS = "udpout:ROBOT:PORT, ROBOT[:PORT] (send to the robot), udp:HOST:PORT or udpin:HOST:PORT (listen here)"


class AddressError(ValueError):
    """A --to address that cannot be used; the message says why and what is allowed."""


@dataclass(frozen=True)
class LinkAddress:
    mode: str        # "out" (send to the robot) or "in" (listen for it)
    host: str
    port: int

    @property
    def url(self) -> str:
        """The pymavlink connection string."""
        return f"{'udpout' if self.mode == 'out' else 'udpin'}:{self.host}:{self.port}"


def parse_address(text: str) -> LinkAddress:
    """The address `text` stands for (module docstring); AddressError if it is not one."""
    raw = text.strip()
    scheme, sep, rest = raw.partition(":")
    if sep and scheme in ("udp", "udpin", "udpout"):
        host, _, port = rest.rpartition(":")
        if not host:
            raise AddressError(f"{text!r}: {scheme}: needs HOST:PORT (allowed: {FORMS})")
        address = LinkAddress("out" if scheme == "udpout" else "in", host, _port(text, port))
    elif sep and not rest.isdigit():      # tcp:..., serial:..., HOST:junk
        raise AddressError(f"{text!r}: not a UDP address of the robot (its link is MAVLink on UDP; allowed: {FORMS})")
    else:
        host, _, port = raw.partition(":")
        if not host or " " in host:
            raise AddressError(f"{text!r}: no robot address (allowed: {FORMS})")
        address = LinkAddress("out", host, _port(text, port) if port else ROBOT_PORT)
    _resolve(text, address.host)
    if address.mode == "in":
        _check_bindable(text, address)
    return address


def _port(text: str, port: str) -> int:
    if not port.isdigit() or not 1 <= int(port) <= 65535:
        raise AddressError(f"{text!r}: port {port!r} is not a number in 1..65535 (allowed: {FORMS})")
    return int(port)


def _resolve(text: str, host: str) -> None:
    try:
        socket.getaddrinfo(host, None, family=socket.AF_INET, type=socket.SOCK_DGRAM)
    except (socket.gaierror, UnicodeError) as exc:
        raise AddressError(f"{text!r}: cannot resolve {host!r} ({exc})") from None


def _check_bindable(text: str, address: LinkAddress) -> None:
    """pymavlink would bind it and die with a traceback: try it first and say what went wrong."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((address.host, address.port))
        except OSError as exc:
            if exc.errno == errno.EADDRNOTAVAIL:
                raise AddressError(
                    f"{text!r}: {address.host} is not an address of this machine, so there is nothing to listen on; "
                    f"to send to a robot at {address.host} write udpout:{address.host}:{address.port} "
                    f"(or {address.host}:{address.port})") from None
            if exc.errno == errno.EADDRINUSE:
                raise AddressError(f"{text!r}: port {address.port} is in use on this machine (is a ground station "
                                   "listening on it? stop it, or send to the robot with udpout:ROBOT:PORT)") from None
            raise AddressError(f"{text!r}: cannot listen on {address.host}:{address.port}: {exc.strerror}") from None
