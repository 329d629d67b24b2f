"""The systemd unit's situation: a read-only install (ProtectSystem=strict), a writable cache.

Each case runs the installed ``youbot-hil`` in a private mount namespace (``unshare
--mount``, root only) in which the repository (the editable install's sources and its venv)
and the home directory are bind-mounted read-only, as the service sees /opt/youbot-hil.
"""

from __future__ import annotations

import configparser
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
UNIT = ROOT / "deploy" / "youbot-hil-agent.service"
YOUBOT_HIL = Path(sys.executable).parent / "youbot-hil"

needs_root_unshare = pytest.mark.skipif(
    os.geteuid() != 0 or shutil.which("unshare") is None,
    reason="needs root and unshare(1) for a private mount namespace",
)


def _read_only(*argv: str, cache_dir: Path | None) -> subprocess.CompletedProcess[str]:
    """``youbot-hil ARGV`` with the repository read-only and HOME inside it."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("NUMBA_", "YOUBOT_HIL_"))}
    env["HOME"] = str(ROOT / "no-such-home")  # numba's user-wide cache: not writable either
    env.pop("XDG_CACHE_HOME", None)
    if cache_dir is not None:
        env["NUMBA_CACHE_DIR"] = str(cache_dir)
    script = 'mount --bind "$1" "$1" && mount -o remount,bind,ro "$1" && shift && exec "$@"'
    cmd = ["unshare", "--mount", "--propagation", "private", "sh", "-c", script, "sh",
           str(ROOT), str(YOUBOT_HIL), *argv]  # fmt: skip
    return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=280, check=False)


@needs_root_unshare
def test_read_only_install_runs_every_help_without_a_cache() -> None:
    for argv in (["--help"], ["agent", "--help"], ["coordinator", "--help"]):
        r = _read_only(*argv, cache_dir=None)
        assert r.returncode == 0, (argv, r.stderr)
        assert "no locator available" not in r.stderr
        assert "Traceback" not in r.stderr


@needs_root_unshare
@pytest.mark.slow
def test_warmup_builds_the_cache_in_the_state_directory_then_loads_it(tmp_path: Path) -> None:
    cache = tmp_path / "numba"
    first = _read_only("warmup", cache_dir=cache)
    assert first.returncode == 0, first.stderr
    assert "compiled kernel cache cold" in first.stdout
    assert "1 to 2 min" in first.stdout  # the expected time is said before it is paid
    assert any(cache.rglob("*.nbi")), "no cache index written to NUMBA_CACHE_DIR"
    second = _read_only("warmup", cache_dir=cache)
    assert second.returncode == 0, second.stderr
    assert "compiled kernel cache warm" in second.stdout.splitlines()[0]


def test_unit_points_numba_at_its_cache_directory_and_at_the_docs() -> None:
    unit = configparser.ConfigParser(strict=False, interpolation=None)
    unit.optionxform = str  # type: ignore[assignment,method-assign]
    unit.read(UNIT, encoding="utf-8")
    service = unit["Service"]
    assert service["ProtectSystem"] == "strict"
    assert service["CacheDirectory"] == "youbot-hil"
    assert service["StateDirectory"] == "youbot-hil"
    assert service["Environment"] == "NUMBA_CACHE_DIR=/var/cache/youbot-hil/numba"
    doc = unit["Unit"]["Documentation"]
    assert doc == "file:///opt/youbot-hil/src/docs/onboard-install.md"
    # the clone lives in /opt/youbot-hil/src (docs/onboard-install.md): the path exists there
    assert (ROOT / doc.removeprefix("file:///opt/youbot-hil/src/")).is_file()
    assert "youbot-hil warmup" in UNIT.read_text(encoding="utf-8")


def test_a_cold_cache_is_announced_with_the_expected_time(monkeypatch: pytest.MonkeyPatch) -> None:
    import io

    from youbot_hil.control import jit
    from youbot_hil.control.solvers import kernels

    if not kernels.JIT_ENABLED:
        pytest.skip("numba not available or disabled")
    jit.warmup(announce=None)  # compiled in this process: the announcement below costs nothing
    out = io.StringIO()
    monkeypatch.setattr(kernels, "cache_is_warm", lambda: False)
    jit.warmup(announce=out)
    lines = out.getvalue().splitlines()
    assert len(lines) == 1
    assert "compiling the control kernels" in lines[0]
    assert jit.EXPECTED_COMPILE in lines[0]
    monkeypatch.setattr(kernels, "cache_is_warm", lambda: True)
    quiet = io.StringIO()
    jit.warmup(announce=quiet)
    assert quiet.getvalue() == ""
