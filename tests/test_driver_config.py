"""The [driver] table of robot configs, and the transport it opens."""

from __future__ import annotations

from pathlib import Path

import pytest
from ethercat_standin import StandinMaster, foreign_chain, youbot_chain

from youbot_hil.common.errors import ConfigError, EtherCATError, MailboxTimeout
from youbot_hil.driver.can_transport import CanTransport
from youbot_hil.driver.config import DriverConfig, load_driver_config, open_transport
from youbot_hil.driver.devices import Base, DeviceState
from youbot_hil.driver.ethercat import EthercatTransport
from youbot_hil.driver.tmcl import TmclParam, get_param

DEPLOY = Path(__file__).resolve().parents[1] / "deploy"


def test_defaults_are_a_can_robot_with_arm_and_base() -> None:
    cfg = DriverConfig()
    assert cfg.transport == "can" and cfg.layout().nodes == (1, 2, 3, 4, 5, 6, 7, 8, 9)
    dev = cfg.device_config()
    assert dev.app_timeout == 0.05 and dev.controller_timeout == 0.1


def test_deploy_files_parse(tmp_path: Path) -> None:
    a = load_driver_config(DEPLOY / "robot_a.toml")
    b = load_driver_config(DEPLOY / "robot_b.toml")
    assert a == b
    assert (a.transport, a.interface, a.controller_timeout_ms, a.rt_priority) == (
        "ethercat", "eth1", 100, 80,
    )  # fmt: skip
    both = tmp_path / "bench.toml"  # several robots on one page: [robots.NAME.driver]
    both.write_text(
        "".join(f'[robots.{r}.driver]\ntransport = "ethercat"\ninterface = "eth1"\n' for r in "ab")
    )
    for robot in ("a", "b"):
        cfg = load_driver_config(both, robot=robot)
        assert cfg.transport == "ethercat" and cfg.layout().nodes == a.layout().nodes
    with pytest.raises(ConfigError, match=r"no robot 'c' \(robots: \['a', 'b'\]\)"):
        load_driver_config(both, robot="c")


def test_arm_alone_and_custom_nodes() -> None:
    cfg = DriverConfig.from_mapping({"base": False, "arm_nodes": [11, 12, 13, 14, 15]})
    assert cfg.layout().nodes == (11, 12, 13, 14, 15)
    assert [s.node for s in cfg.arm_specs()] == [11, 12, 13, 14, 15]
    assert cfg.base_specs()[0].name == "wheel_lf"


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ({"transprt": "can"}, r"unknown key 'transprt'"),
        ({"transport": "profinet"}, "expected one of"),
        ({"transport": "ethercat"}, "needs interface"),
        ({"arm": 1}, "arm = 1: expected true or false"),
        ({"cycle_hz": "fast"}, "cycle_hz = 'fast': expected a number"),
        ({"controller_timeout_ms": 100.5}, "expected an integer"),
        ({"arm_nodes": [5, 6, 7]}, "expected 5 entries, got 3"),
        ({"base_nodes": [1, 2, 3, 5]}, "node numbers repeat"),
        ({"arm_nodes": "5-9"}, "arm_nodes = '5-9': expected a list"),
        ({"arm": False, "base": False}, "neither base nor arm"),
        ({"cycle_hz": 0.0}, "cycle_hz"),
        ({"controller_timeout_ms": 40}, "must exceed watchdog_timeout_ms"),
        ({"rt_priority": 120}, "rt_priority"),
    ],
)
def test_bad_tables_are_refused_clearly(table: dict[str, object], message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        DriverConfig.from_mapping(table)


def test_bad_files_are_refused_clearly(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read"):
        load_driver_config(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[driver\ntransport = 'can'\n")
    with pytest.raises(ConfigError, match="bad TOML"):
        load_driver_config(bad)
    empty = tmp_path / "empty.toml"
    empty.write_text("[robot]\nname = 'a'\n")
    with pytest.raises(ConfigError, match=r"\[driver\]: table missing"):
        load_driver_config(empty)


def test_open_can_transport() -> None:
    t = open_transport(DriverConfig(transport="can", bus="virtual:cfg_test"))
    assert isinstance(t, CanTransport)
    t.close()


def test_base_bus_puts_the_wheels_on_their_own_can_bus() -> None:
    """``base_bus``: the base's transport opens that bus, the arm's ``bus``; without it both
    open ``bus``. Frames a transport sends reach only its own bus."""
    import can

    cfg = DriverConfig(transport="can", bus="virtual:cfg-arm", base_bus="virtual:cfg-base")
    assert cfg.bus_of("arm") == "virtual:cfg-arm" and cfg.bus_of("base") == "virtual:cfg-base"
    assert DriverConfig(bus="virtual:one").bus_of("base") == "virtual:one"
    with pytest.raises(ConfigError, match="device 'gripper'"):
        cfg.bus_of("gripper")
    with pytest.raises(ConfigError, match=r"\[driver\] base_bus: bus 'can1'"):
        DriverConfig(bus="socketcan:can0", base_bus="can1")  # no INTERFACE: refused early
    arm_end = can.Bus(interface="virtual", channel="cfg-arm")
    base_end = can.Bus(interface="virtual", channel="cfg-base")
    arm, base = open_transport(cfg), open_transport(cfg, device="base")
    try:
        request = get_param(TmclParam.MOTOR_CONTROLLER_TIMEOUT)
        with pytest.raises(MailboxTimeout):
            base.mailbox(1, request, 0.01)  # no controller answers: only the frame matters
        sent = base_end.recv(timeout=1.0)
        assert sent is not None and sent.arbitration_id & 0x7F == 1
        assert arm_end.recv(timeout=0.05) is None  # not on the arm's bus
    finally:
        arm.close()
        base.close()
        arm_end.shutdown()
        base_end.shutdown()


def test_open_ethercat_transport_and_refusal() -> None:
    cfg = DriverConfig(transport="ethercat", interface="eth1", cycle_hz=500.0)
    t = open_transport(cfg, master=StandinMaster(youbot_chain()))  # type: ignore[arg-type]
    assert isinstance(t, EthercatTransport) and t.cycle_stats.nominal_period == 0.002
    assert t.running
    t.close()
    with pytest.raises(EtherCATError, match="EK1100"):
        open_transport(cfg, master=StandinMaster(foreign_chain()))  # type: ignore[arg-type]


def test_base_device_drives_over_ethercat() -> None:
    """The Base device (written against the Transport seam) over the EtherCAT stand-in."""
    cfg = DriverConfig(transport="ethercat", interface="eth1", arm=False)
    master = StandinMaster(youbot_chain(arm=False))
    t = open_transport(cfg, master=master, start=False)  # type: ignore[arg-type]
    assert isinstance(t, EthercatTransport)
    base = Base(t)
    base.configure()  # firmware, param 90, SAP 158 through the raw mailbox
    assert all(s.controller is not None and s.controller.timeout_ms == 100 for s in master.chain)
    now = 0.0
    t.cycle()
    base.cycle(now)
    base.enable()
    for _ in range(50):
        base.set_twist(0.1, 0.0, 0.0)
        now += 0.02
        base.write(now)
        for _ in range(20):  # 20 EtherCAT cycles of 1 ms per 50 Hz base tick
            t.cycle()
        base.read(now)
    assert base.state is DeviceState.ENABLED
    assert base.twist.vx == pytest.approx(0.1, abs=0.01)
    rf = master.chain[1].controller
    lf = master.chain[0].controller
    assert rf is not None and lf is not None and rf.velocity > 0 > lf.velocity
    base.close()
    t.close()
