"""The daemon's counters: what was refused, missed or limited, for status, health and tests."""
from __future__ import annotations

from dataclasses import dataclass, field

from onboard.core.safety import Limited

LIMIT_NAMES = Limited.NAMES


@dataclass
class DaemonCounters:
    ticks: int = 0
    sample_ticks: int = 0
    deadline_ticks: int = 0       # guard fired: the IMU sample was missing (a miss)
    coalesced_samples: int = 0    # samples that arrived before their tick ran (one tick for all)
    early_samples: int = 0        # samples faster than the control rate (decimated)
    tick_errors: int = 0
    motor_errors: int = 0         # ticks that saw a motor error code
    limited: dict[str, int] = field(default_factory=lambda: {name: 0 for name in LIMIT_NAMES.values()})
    command_failures: int = 0     # an MIT/VESC send the transport refused
    bad_commands: int = 0         # link / operator input refused
    library_errors: int = 0
    log_drops: int = 0
    logger_failures: int = 0      # the logger process died or stalled (reported by name)
    leg_errors: int = 0
    link_errors: int = 0
    loop_errors: int = 0
    watchdog: int = 0
    reenables: int = 0

    def count_limits(self, flags: int) -> None:
        for f, name in LIMIT_NAMES.items():
            if flags & f:
                self.limited[name] += 1
