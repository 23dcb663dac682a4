"""Compile CasADi Functions to native code once, cache the shared object, fall back to the VM.

CasADi's own `jit=True` recompiles in a temporary directory every time a Function is built
(seconds to tens of seconds for the step Jacobians). Here the generated C source is hashed
(source + compiler + flags + CasADi version), compiled with the system C compiler into
`<cache>/<hash>.so` and loaded with `casadi.external`; the next process loads it in
milliseconds. Any failure (no compiler, read-only cache, a compile error) returns the
interpreted Function unchanged, so the model always works, only slower.
"""
from __future__ import annotations

import fcntl
import hashlib
import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca

# -O1: measured on the 2-DoF step Jacobians (N = 200), -O1 runs as fast as -O3 (1.96 vs 1.99 ms)
# and compiles in 7 s instead of 17 s (-O0: 2.5 s but 8.2 ms). No -march=native: a cache
# directory may be shared between machines.
DEFAULT_FLAGS = ("-O1", "-fPIC", "-shared")


def default_cache_dir() -> Path:
    """$TAILRIGHT_CACHE or $XDG_CACHE_HOME/tailright or ~/.cache/tailright."""
    env = os.environ.get("TAILRIGHT_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "tailright"


@dataclass
class Compiler:
    """Native compilation policy: which compiler, flags and cache; records what happened."""

    enabled: bool = True
    cc: str | None = None  # None: $CC, else gcc, else cc on PATH
    flags: tuple[str, ...] = DEFAULT_FLAGS
    cache_dir: Path = field(default_factory=default_cache_dir)
    log: list[str] = field(default_factory=list)

    def compiler_path(self) -> str | None:
        for name in (self.cc, os.environ.get("CC"), "gcc", "cc"):
            if name and shutil.which(name):
                return shutil.which(name)
        return None

    def compile(self, fn: ca.Function) -> ca.Function:
        """Native version of fn, or fn itself (with the reason in self.log) if that fails."""
        if not self.enabled:
            return fn
        cc = self.compiler_path()
        if cc is None:
            self.log.append(f"{fn.name()}: no C compiler found (CC, gcc, cc); using the CasADi VM")
            return fn
        try:
            return self._compile(fn, cc)
        except (OSError, subprocess.SubprocessError, RuntimeError) as exc:
            self.log.append(f"{fn.name()}: native compile failed ({exc}); using the CasADi VM")
            return fn

    def _compile(self, fn: ca.Function, cc: str) -> ca.Function:
        with tempfile.TemporaryDirectory(prefix="tailright_cg_") as tmp:
            c_name = f"{fn.name()}.c"
            gen = ca.CodeGenerator(c_name, {"with_header": False})
            gen.add(fn)
            gen.generate(tmp + os.sep)
            so, built = cached_build(Path(tmp, c_name), fn.name(), cc, self.flags, self.cache_dir, ca.__version__)
            if built:
                self.log.append(f"{fn.name()}: compiled {so}")
        return ca.external(fn.name(), str(so))


def cached_build(source: Path, name: str, cc: str, flags: tuple[str, ...], cache_dir: Path,
                 salt: str = "") -> tuple[Path, bool]:
    """`<cache_dir>/<name>_<hash>.so` of a C source (hash of source, compiler, flags, salt),
    compiled unless it is there; returns the path and whether this call compiled it.
    Raises OSError, subprocess.SubprocessError or RuntimeError (with the compiler's message)."""
    key = hashlib.sha256(source.read_bytes() + " ".join((cc, *flags, salt)).encode()).hexdigest()[:24]
    so = cache_dir / f"{name}_{key}.so"
    if so.exists():
        return so, False
    cache_dir.mkdir(parents=True, exist_ok=True)
    # one compiler per artefact: parallel test workers wait, then load
    with open(so.with_suffix(".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if so.exists():
            return so, False
        part = so.with_suffix(f".{os.getpid()}.part")
        cmd = [cc, *flags, str(source), "-o", str(part), "-lm"]
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
        if res.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)}: {res.stderr.strip()[:400]}")
        os.replace(part, so)  # atomic: a reader never loads half a file
    return so, True
