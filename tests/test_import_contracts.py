"""The layering of the top-level packages, as import-linter checks it ([tool.importlinter] in
pyproject.toml): host_tools > sim_harness > onboard, and onboard without the host stack.

Imports inside functions count too (import-linter reads the source, it does not run it), so a
lazy import cannot hide a dependency the way it hides one from test_onboard_isolation.py.
The second test shows the check has teeth: a copy of the packages with one forbidden import
added fails, naming the contract it breaks.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
PACKAGES = ("onboard", "sim_harness", "host_tools")
LINT_IMPORTS = Path(sys.executable).with_name("lint-imports")


CONTRACTS = [c["name"] for c in tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["importlinter"]["contracts"]]
TOP, HOST_STACK, INSIDE = "host_tools > sim_harness", "onboard runs without", "onboard: app >"


def contract_name(prefix: str) -> str:
    """The full name pyproject.toml gives the one contract whose name starts with `prefix`."""
    names = [name for name in CONTRACTS if name.startswith(prefix)]
    assert len(names) == 1, f"expected one contract named {prefix}..., got {names}"
    return names[0]


def lint_imports(root: Path) -> subprocess.CompletedProcess[str]:
    """`lint-imports` on the packages and pyproject.toml in `root` (its own packages, not the
    installed ones: lint-imports puts the working directory first on sys.path)."""
    assert LINT_IMPORTS.is_file(), f"{LINT_IMPORTS} missing: pip install -e '.[dev]' (import-linter)"
    env = dict(os.environ, PYTHONPATH=str(root))
    return subprocess.run([str(LINT_IMPORTS), "--no-cache"], cwd=root, env=env, capture_output=True,
                          text=True, timeout=120)


def test_the_repository_keeps_its_import_contracts() -> None:
    result = lint_imports(REPO)
    assert result.returncode == 0, result.stdout + result.stderr
    for name in CONTRACTS:
        assert f"{name} KEPT" in " ".join(result.stdout.split()), result.stdout


@pytest.mark.parametrize(("module", "injected", "broken"), [
    ("onboard/common/so3.py", "import host_tools", (HOST_STACK, TOP)),
    ("sim_harness/plant.py", "import host_tools.cli", (TOP,)),
    ("onboard/core/phases.py", "import onboard.app.daemon", (INSIDE,)),         # only app wires
    ("onboard/drivers/lpms/device.py", "import onboard.core.phases", (INSIDE,)),  # a driver decides nothing
])
def test_a_forbidden_import_breaks_its_contract(tmp_path: Path, module: str, injected: str,
                                                broken: tuple[str, ...]) -> None:
    for package in PACKAGES:
        shutil.copytree(REPO / package, tmp_path / package, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copyfile(REPO / "pyproject.toml", tmp_path / "pyproject.toml")
    target = tmp_path / module
    target.write_text(target.read_text() + f"\n{injected}  # injected by the test\n")
    result = lint_imports(tmp_path)
    out = result.stdout + result.stderr
    assert result.returncode != 0, out
    for prefix in broken:
        assert f"{contract_name(prefix)} BROKEN" in " ".join(out.split()), out
