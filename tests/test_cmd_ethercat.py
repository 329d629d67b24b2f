"""``--ethercat IFACE`` on jog and home opens the EtherCAT transport, never a virtual bus."""

from __future__ import annotations

import sys

import pytest
from conftest import exit_code

from youbot_hil.common.errors import BusError
from youbot_hil.driver.config import DriverConfig
from youbot_hil.tools.cli import hardware

NO_SUCH_IFACE = "ybnoiface0"


@pytest.mark.parametrize(
    "argv",
    [
        ["jog", "--ethercat", NO_SUCH_IFACE, "joint", "1", "0.1", "--duration", "0.1"],
        ["home", "--ethercat", NO_SUCH_IFACE],
    ],
)
def test_missing_interface_is_bad_input(
    argv: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    assert exit_code(argv) == 2
    err = capsys.readouterr().err
    assert f"--ethercat {NO_SUCH_IFACE!r}: no such network interface" in err
    assert "virtual" not in err
    assert "Traceback" not in err


def test_missing_pysoem_is_bad_input(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setitem(sys.modules, "pysoem", None)  # import pysoem -> ImportError
    assert exit_code(["home", "--ethercat", "lo"]) == 2
    err = capsys.readouterr().err
    assert "needs the Python package 'pysoem'" in err
    assert "pip install 'youbot-hil[ethercat]'" in err


@pytest.mark.parametrize("command", [["home"], ["jog", "joint", "1", "0.1"]])
def test_ethercat_transport_is_what_gets_opened(
    command: list[str], monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    opened: list[DriverConfig] = []

    def fake_open(cfg: DriverConfig) -> object:
        opened.append(cfg)
        raise BusError("stand-in: EtherCAT open refused")

    monkeypatch.setattr(hardware, "open_transport", fake_open)
    monkeypatch.setattr(hardware, "open_bus", lambda url: pytest.fail(f"opened CAN {url}"))
    argv = [command[0], "--ethercat", "lo", *command[1:]]
    assert exit_code(argv) == 2
    assert [(c.transport, c.interface) for c in opened] == [("ethercat", "lo")]
    assert "stand-in: EtherCAT open refused" in capsys.readouterr().err


def test_ethercat_and_bus_together_refused(capsys: pytest.CaptureFixture[str]) -> None:
    assert exit_code(["home", "--ethercat", "lo", "--bus", "virtual:x"]) == 2
    assert "give one of --bus, --ethercat, --config" in capsys.readouterr().err
