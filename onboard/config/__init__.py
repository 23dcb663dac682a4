"""Tailright configuration: YAML files -> frozen, validated dataclasses.

The public API lives here; the parts are `schema` (the checking machinery and ConfigError),
`sections` (one dataclass per YAML mapping) and `loading` (files, references, overrides).
"""

from onboard.config.loading import *  # noqa: F401,F403
from onboard.config.loading import __all__ as _loading_all
from onboard.config.schema import ConfigError, Spec, config_hash
from onboard.config.sections import *  # noqa: F401,F403
from onboard.config.sections import __all__ as _sections_all

__all__ = ["ConfigError", "Spec", "config_hash", *_loading_all, *_sections_all]
