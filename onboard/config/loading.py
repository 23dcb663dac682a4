"""Reading the config files: YAML -> sections, the files onboard.yaml references, overrides.

Every failure is a ConfigError naming the file (and line, for YAML syntax), so a robot that will
not start says which file to fix. A key that a cross-file rule rejects is blamed on the file that
holds it, not on onboard.yaml.
"""

from __future__ import annotations

import dataclasses
import difflib
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass, fields, is_dataclass
from pathlib import Path
from typing import Any, TypeVar

import yaml

from onboard.common.regular_file import read_regular
from onboard.config.schema import ConfigError, Section, coerce_section, spec
from onboard.config.daemon import (
    CanConfig, DetectorConfig, LinkConfig, LoopsConfig, OnboardConfig, PathsConfig, PhasesConfig, TimeoutsConfig,
)
from onboard.config.devices import AkConfig, DifferentialConfig, LpmsConfig, VescConfig
from onboard.config.robot import RobotConfig

__all__ = [
    "CONFIG_DIR_ENV", "DEFAULT_CONFIG_DIR", "DEVICE_KINDS", "config_dir", "load_robot", "load_device",
    "load_onboard", "with_overrides",
]

CONFIG_DIR_ENV = "TAILRIGHT_CONFIG_DIR"
_REPO_CONFIG_DIR = Path(__file__).resolve().parents[2] / "firmware_cfg"


def config_dir() -> Path:
    """The config directory: $TAILRIGHT_CONFIG_DIR if set (an installed robot), else the repo's."""
    env = os.environ.get(CONFIG_DIR_ENV)
    return Path(env) if env else _REPO_CONFIG_DIR


#: Value at import time; the loaders call `config_dir()` so a later env change is honoured.
DEFAULT_CONFIG_DIR: Path = config_dir()

# --------------------------------------------------------------------------------------------
# onboard.yaml as written (the robot and devices are file names, resolved by load_onboard)
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class _DeviceFiles(Section):
    imu: str = spec(nonempty=True)
    tail_motors: str = spec(nonempty=True)
    differential: str = spec(nonempty=True)
    vesc: str = spec(nonempty=True)


@dataclass(frozen=True)
class _OnboardFile(Section):
    """onboard.yaml as written: the robot and the devices are file references."""

    robot: str = spec(nonempty=True)
    devices: _DeviceFiles = spec()
    can: CanConfig = spec()
    loops: LoopsConfig = spec()
    detector: DetectorConfig = spec()
    phases: PhasesConfig = spec()
    timeouts: TimeoutsConfig = spec()
    paths: PathsConfig = spec()
    link: LinkConfig = spec()


# --------------------------------------------------------------------------------------------
# YAML reading and the public loaders
# --------------------------------------------------------------------------------------------

class _StrictLoader(yaml.SafeLoader):
    """SafeLoader that rejects duplicate keys (a silent override otherwise) and reads 1e-3 as a float."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        seen: set[Any] = set()
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":
                continue
            key = self.construct_object(key_node, deep=True)
            try:
                duplicate = key in seen
                seen.add(key)
            except TypeError:  # unhashable key: the base class reports it
                continue
            if duplicate:
                raise yaml.constructor.ConstructorError(
                    "while constructing a mapping", node.start_mark, f"duplicate key {key!r}", key_node.start_mark)
        return super().construct_mapping(node, deep=deep)


# PyYAML follows YAML 1.1, where "1e-3" (no dot) is a string; people write timeouts that way.
_StrictLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)


MAX_CONFIG_BYTES = 1 << 20     # a configuration file is a few kB


def _read_yaml(path: Path) -> Any:
    try:
        text = read_regular(path, MAX_CONFIG_BYTES).decode("utf-8")
    except (OSError, UnicodeDecodeError, ValueError) as err:
        detail = err.strerror if isinstance(err, OSError) and err.strerror else err
        raise ConfigError(f"cannot read ({detail}; allowed: a regular YAML file of at most "
                          f"{MAX_CONFIG_BYTES} bytes)", file=path) from None
    try:
        data = yaml.load(text, Loader=_StrictLoader)  # noqa: S506 -- a SafeLoader subclass
    except yaml.MarkedYAMLError as err:
        mark = err.problem_mark or err.context_mark
        raise ConfigError(f"YAML syntax error: {err.problem or err.context}",
                          file=path, line=None if mark is None else mark.line + 1) from None
    except (yaml.YAMLError, ValueError, RecursionError) as err:  # e.g. an impossible date
        raise ConfigError(f"YAML error: {err}", file=path) from None
    if data is None:
        raise ConfigError("empty file (allowed: a YAML mapping)", file=path)
    return data


def _load_file(cls: type, path: Path) -> Any:
    try:
        return coerce_section(cls, _read_yaml(path))
    except ConfigError as err:
        raise err if err.file is not None else err.in_file(path) from None


def load_robot(name_or_path: str | os.PathLike[str]) -> RobotConfig:
    """Load a robot by name ("a1_tail" -> <config dir>/robots/a1_tail.yaml) or by path."""
    path = Path(name_or_path)
    if isinstance(name_or_path, str) and path.suffix not in (".yaml", ".yml") and len(path.parts) == 1:
        robots = config_dir() / "robots"
        path = robots / f"{name_or_path}.yaml"
        if not path.is_file():
            known = sorted(p.stem for p in robots.glob("*.yaml"))
            raise ConfigError(f"unknown robot (allowed: {', '.join(known)} in {robots})", value=name_or_path)
    return _load_file(RobotConfig, path)


DEVICE_KINDS: dict[str, type] = {
    "imu": LpmsConfig, "tail_motors": AkConfig, "differential": DifferentialConfig, "vesc": VescConfig,
}


def load_device(kind: str, path: str | os.PathLike[str]) -> Any:  # the DEVICE_KINDS class of `kind`
    """Load one device file: kind "imu" | "tail_motors" | "differential" | "vesc"."""
    if kind not in DEVICE_KINDS:
        raise ConfigError(f"unknown device kind (allowed: {', '.join(DEVICE_KINDS)})", value=kind)
    return _load_file(DEVICE_KINDS[kind], Path(path))


def load_onboard(path: str | os.PathLike[str] | None = None) -> OnboardConfig:
    """Load onboard.yaml and the robot and device files it references (relative to itself)."""
    path = Path(path) if path is not None else config_dir() / "onboard.yaml"
    refs: _OnboardFile = _load_file(_OnboardFile, path)
    written = {"robot": refs.robot} | {kind: getattr(refs.devices, kind) for kind in DEVICE_KINDS}
    files = {kind: path.parent / ref for kind, ref in written.items()}  # absolute refs stay absolute
    for kind, file in files.items():
        if not file.is_file():
            key = "robot" if kind == "robot" else f"devices.{kind}"
            raise ConfigError(f"referenced file {file} does not exist", key=key, value=written[kind], file=path)
    parts = {"robot": load_robot(files["robot"])} | {kind: load_device(kind, files[kind]) for kind in DEVICE_KINDS}
    sections = {f.name: getattr(refs, f.name) for f in fields(refs) if f.name not in ("robot", "devices")}
    try:  # only the cross-file invariants can fail here
        return OnboardConfig(**parts, **sections, source=path.absolute())
    except ConfigError as err:
        raise _blame(err, files, path) from None


def _blame(err: ConfigError, files: dict[str, Path], onboard_path: Path) -> ConfigError:
    """Attribute a cross-file error to the file that holds the offending key."""
    root, _, rest = err.key.partition(".")
    if root in files and rest:
        return err._copy(key=rest, file=files[root])
    return err.in_file(onboard_path)


_S = TypeVar("_S")


def with_overrides(cfg: _S, overrides: Mapping[str, Any]) -> _S:
    """Return `cfg` with dotted keys replaced and revalidated: `with_overrides(robot, {"tail.mass": 1.75})`.

    For planning grids over scaled parameters; a bad key or value raises ConfigError like a file would.
    """
    for dotted, value in overrides.items():
        cfg = _replace_path(cfg, dotted.split("."), value)
    return cfg


def _replace_path(section: Any, parts: list[str], value: Any) -> Any:
    head, rest = parts[0], parts[1:]
    names = [f.name for f in fields(section)]
    if head not in names:
        close = difflib.get_close_matches(head, names, n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise ConfigError(f"unknown key{hint} (allowed: {', '.join(names)})", key=head)
    if rest:
        child = getattr(section, head)
        if not is_dataclass(child):
            raise ConfigError("not a mapping, cannot go deeper", key=head, value=child)
        try:
            value = _replace_path(child, rest, value)
        except ConfigError as err:
            raise err.under(head) from None
    return dataclasses.replace(section, **{head: value})
