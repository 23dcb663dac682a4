"""Tailright configuration: YAML files -> frozen, validated dataclasses.

The public API lives here; the parts are `schema` (the checking machinery and ConfigError), the
sections, one dataclass per YAML mapping (`robot` for robots/*.yaml, `devices` for devices/*.yaml,
`daemon` for onboard.yaml), and `loading` (files, references, overrides).
"""

from onboard.config.loading import *  # noqa: F401,F403
from onboard.config.loading import __all__ as _loading_all
from onboard.config.schema import ConfigError, Spec, config_hash
from onboard.config.daemon import *  # noqa: F401,F403
from onboard.config.daemon import __all__ as _daemon_all
from onboard.config.devices import *  # noqa: F401,F403
from onboard.config.devices import __all__ as _devices_all
from onboard.config.robot import *  # noqa: F401,F403
from onboard.config.robot import __all__ as _robot_all

__all__ = ["ConfigError", "Spec", "config_hash", *_loading_all, *_robot_all, *_devices_all, *_daemon_all]
