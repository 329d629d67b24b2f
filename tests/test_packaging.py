"""The distribution installs one import name, ``youbot_hil``: the folders at the top of the
repository are mapped under it by setuptools' ``package-dir`` (pyproject.toml), and both the
editable install and a built wheel import the same names.
"""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
import tomllib

ROOT = Path(__file__).resolve().parents[1]
CFG = tomllib.loads((ROOT / "pyproject.toml").read_text())
PACKAGE_DIR: dict[str, str] = CFG["tool"]["setuptools"]["package-dir"]
PACKAGES: list[str] = CFG["tool"]["setuptools"]["packages"]
OLD_NAMES = ("control", "tools", "mocap", "sim_backend", "youbot_driver", "youbot_common")
DATA = ("youbot_hil/driver/youbot.dbc", "youbot_hil/control/model/youbot.urdf",
        "youbot_hil/tools/scenarios/default.toml", "youbot_hil/control/py.typed")  # fmt: skip


def _on_disk() -> set[str]:
    found: set[str] = set()
    for name, folder in PACKAGE_DIR.items():
        base = ROOT / folder
        for init in base.rglob("__init__.py"):
            rel = init.parent.relative_to(base)
            found.add(".".join([name, *rel.parts]))
        for data in base.rglob("*.toml"):  # data-only folders (the packaged scenarios)
            if not (data.parent / "__init__.py").exists():
                found.add(".".join([name, *data.parent.relative_to(base).parts]))
    return found


def test_every_package_on_disk_is_listed_in_pyproject() -> None:
    assert sorted(PACKAGES) == sorted(_on_disk())


def test_every_listed_name_is_under_youbot_hil() -> None:
    assert all(p.startswith("youbot_hil.") for p in PACKAGES)
    assert all(k.startswith("youbot_hil.") for k in PACKAGE_DIR)


def test_typecheck_tree_mirrors_package_dir() -> None:
    """mypy reads the sources through .typecheck/youbot_hil/<name> -> ../../<folder>."""
    tree = ROOT / ".typecheck" / "youbot_hil"
    links = {p.name: p for p in tree.iterdir()}
    expected = {k.split(".", 1)[1]: v for k, v in PACKAGE_DIR.items()}
    assert set(links) == set(expected)
    for name, folder in expected.items():
        assert links[name].is_symlink()
        assert os.readlink(links[name]) == f"../../{folder}"


def _run(code: str, cwd: Path, env: dict[str, str] | None = None) -> str:
    out = subprocess.run([sys.executable, "-c", code], cwd=cwd, env=env, check=True,
                         capture_output=True, text=True, timeout=120)  # fmt: skip
    return out.stdout.strip()


def test_installed_names_outside_the_checkout(tmp_path: Path) -> None:
    """From any directory: youbot_hil.* imports, none of the folder names does."""
    code = (
        "import importlib.util as u, youbot_hil.control, youbot_hil.mocap, youbot_hil.tools.cli;"
        f"print([n for n in {OLD_NAMES!r} if u.find_spec(n) is not None])"
    )
    assert _run(code, tmp_path) == "[]"


@pytest.mark.slow
def test_wheel_holds_only_youbot_hil(tmp_path: Path) -> None:
    """Build the wheel (no isolation: setuptools from this environment), check its top-level
    names and data files, and import it from a plain folder in place of the editable install."""
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                    "-q", "-w", str(tmp_path), str(ROOT)], check=True, timeout=300,
                   capture_output=True)  # fmt: skip
    (wheel,) = tmp_path.glob("youbot_hil-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    tops = {n.split("/", 1)[0] for n in names}
    assert {t for t in tops if not t.endswith(".dist-info")} == {"youbot_hil"}
    assert "youbot_hil/__init__.py" not in names  # an implicit namespace package
    for data in DATA:
        assert data in names
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    env = {**os.environ, "PYTHONPATH": str(site), "PYTHONNOUSERSITE": "1"}
    code = (
        "import youbot_hil.control.model.youbot as m, youbot_hil.tools.demo.scenario as s;"
        "print(m.__file__, m.default_urdf_path().exists(), s.default_scenario_path().exists())"
    )
    out = _run(code, tmp_path, env).split()
    assert Path(out[0]).is_relative_to(site)
    assert out[1:] == ["True", "True"]
