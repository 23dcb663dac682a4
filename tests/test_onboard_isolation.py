"""The robot installs `onboard` alone: every onboard module must import without the host stack.

A fresh interpreter gets a meta-path finder that refuses host_tools, sim_harness, scipy, casadi,
mujoco and matplotlib, then imports `onboard` and every submodule found by pkgutil.walk_packages,
so modules added later are covered without editing this test.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
FORBIDDEN = ("host_tools", "sim_harness", "scipy", "casadi", "mujoco", "matplotlib")

CHECKER = textwrap.dedent("""
    import importlib, importlib.abc, pkgutil, sys, traceback

    FORBIDDEN = set(sys.argv[2].split(","))

    class Refuse(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name.partition(".")[0] in FORBIDDEN:
                raise ImportError(f"{name} is not available on the robot (onboard must not import it)")
            return None

    sys.meta_path.insert(0, Refuse())
    package = importlib.import_module(sys.argv[1])
    failures = []
    def record(name):
        failures.append((name, traceback.format_exc()))
    names = [package.__name__]
    names += [m.name for m in pkgutil.walk_packages(package.__path__, package.__name__ + ".", onerror=record)]
    for name in names:
        try:
            importlib.import_module(name)
        except BaseException:
            record(name)
    for name, trace in failures:
        print(f"FAILED {name}\\n{trace}")
    print("imported", len(names), "modules:", " ".join(names))
    sys.exit(1 if failures else 0)
""")


def run_checker(package: str, *extra_path: Path) -> subprocess.CompletedProcess[str]:
    path = [str(p) for p in (*extra_path, REPO)]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(path))
    return subprocess.run([sys.executable, "-c", CHECKER, package, ",".join(FORBIDDEN)], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=120)


def test_onboard_imports_without_host_packages() -> None:
    result = run_checker("onboard")
    assert result.returncode == 0, result.stdout + result.stderr
    assert "onboard.config.loading" in result.stdout


def test_checker_catches_a_forbidden_import(tmp_path: Path) -> None:
    """The guard must bite: a submodule that imports scipy, two levels down, fails the check."""
    pkg = tmp_path / "fake_onboard"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "sub" / "planner.py").write_text("import scipy.linalg\n")
    (pkg / "ok.py").write_text("import numpy\n")
    result = run_checker("fake_onboard", tmp_path)
    assert result.returncode == 1, result.stdout + result.stderr
    assert "FAILED fake_onboard.sub.planner" in result.stdout
    assert "scipy is not available on the robot" in result.stdout
    assert "FAILED fake_onboard.ok" not in result.stdout
