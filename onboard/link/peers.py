"""Who receives the link's telemetry: the ground stations heard recently, a bounded table that
traffic from anyone cannot empty of the stations that matter.

Why: every datagram names its source address, and anyone on the network can send from as many
ports as they like. A table that evicts its oldest entry for every new address lets 64 spoofed
heartbeats push the ground station out (it then sees no telemetry, also on a signed link).
Rules: a live entry is never evicted by an unauthenticated newcomer (the newcomer is refused and
counted; replies to its requests still go to it); an authenticated newcomer (a message that passed
signing verification) takes the slot of the oldest unauthenticated entry, or, if all are
authenticated, of the oldest authenticated one. Entries not heard for `timeout_s` are pruned.
Without signing nobody is authenticated, so the stations heard first keep their slots while
they are heard.
"""
from __future__ import annotations

from dataclasses import dataclass, field

Addr = tuple[str, int]


@dataclass
class PeerTable:
    capacity: int
    timeout_s: float
    evicted: int = 0
    refused: int = 0
    _seen: dict[Addr, float] = field(default_factory=dict)
    _trusted: set[Addr] = field(default_factory=set)

    def heard(self, addr: Addr, now: float, authenticated: bool) -> bool:
        """`addr` sent a valid message at `now`; False if the table had no slot it may take."""
        if addr not in self._seen and len(self._seen) >= self.capacity:
            victim = self._victim() if authenticated else None
            if victim is None:
                self.refused += 1
                return False
            self._drop(victim)
            self.evicted += 1
        self._seen[addr] = now
        if authenticated:
            self._trusted.add(addr)
        return True

    def _victim(self) -> Addr | None:
        untrusted = [a for a in self._seen if a not in self._trusted]
        pool = untrusted or list(self._seen)
        return min(pool, key=self._seen.__getitem__) if pool else None

    def _drop(self, addr: Addr) -> None:
        del self._seen[addr]
        self._trusted.discard(addr)

    def prune(self, now: float) -> None:
        for addr in [a for a, seen in self._seen.items() if now - seen > self.timeout_s]:
            self._drop(addr)

    def addresses(self) -> list[Addr]:
        return list(self._seen)

    def __contains__(self, addr: object) -> bool:
        return addr in self._seen

    def __len__(self) -> int:
        return len(self._seen)
