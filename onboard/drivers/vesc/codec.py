"""Every public name of the VESC codec in one namespace, for code that says `codec.X`.

The codec itself is in can_frames (CAN IDs, set-point and status frames), comm (COMM
payloads), framing (CRC-16, the CAN rx buffer, UART framing) and scaled (scaled integers);
import from those. This namespace serves device.py, whose imports are edited elsewhere.
"""

from onboard.drivers.vesc.can_frames import *  # noqa: F401,F403
from onboard.drivers.vesc.comm import *  # noqa: F401,F403
from onboard.drivers.vesc.framing import *  # noqa: F401,F403
from onboard.drivers.vesc.scaled import *  # noqa: F401,F403
