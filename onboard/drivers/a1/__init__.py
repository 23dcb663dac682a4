"""Unitree A1 legs over the SDK's low-level UDP link: codec, CRC, the guard, the device."""
