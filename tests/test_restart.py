"""Issue 10: an agent process killed and started again is taken back without a lockout.

Process mode on 127.0.0.1 (coordinator, MoCap server, agents and the relay as processes;
tools/demo/processes/run.py, ``restart_agent``), and the relay's replay of a datagram of
the killed session; the same in the rehearsal (namespaces) where permitted. Times of the
coordinator are put on the parent's axis only through the offsets the parent itself set
(rehearsal: the time namespaces); the acceptance delay is on the coordinator's clock alone.
Bounds come from the configured periods and timeouts only; the restart spawn itself
(seconds on a loaded machine) is not bounded: the acceptance is measured from the new
session's first packet, in the coordinator's own ticks.
"""

from __future__ import annotations

import dataclasses
import json
import math
import socket
from typing import Any

import pytest

from youbot_hil.tools.demo.processes.relay import Relay
from youbot_hil.tools.demo.processes.run import (
    RESTART_DELAY_S,
    ProcessDemo,
)
from youbot_hil.tools.demo.scenario import FaultSpec, load_scenario
from youbot_hil.tools.rehearse import netns
from youbot_hil.tools.rehearse.run import Rehearsal

HANDSHAKE_TICKS = 2  # docs/link-protocol.md: accepted one round trip after its first packet
PACKETS_PER_TICK = 2  # an agent in INIT sends REGISTER and REPORT every base tick
KILL_AT_S = 1.0  # early: the robot is still within the pre-motion check's 0.2 m of its start
SKEW_S = 3600.0  # rehearsal: the hosts' clocks spread over an hour (none is compared)


def _permitted() -> str | None:
    try:
        netns.check_permitted()
    except netns.NotPermittedError as exc:
        return str(exc)
    return None


@pytest.fixture(scope="module", params=["processes", "rehearse"])
def restart_run(request: pytest.FixtureRequest) -> tuple[dict[str, Any], ProcessDemo]:
    """One run per mode: process mode on 127.0.0.1, and the rehearsal (each host its own
    network and time namespace; the relay on the robot's host), skipped with the reason
    where namespaces are not permitted."""
    scenario = dataclasses.replace(
        load_scenario(), duration_s=8.0, faults=(FaultSpec("restart_agent", KILL_AT_S, "b"),)
    )
    lan: netns.Lan | None = None
    if request.param == "rehearse":
        reason = _permitted()
        if reason is not None:
            pytest.skip(f"namespaces not permitted here: {reason}")
        lan = netns.Lan()
    demo: ProcessDemo | None = None
    try:
        if lan is not None:
            lan.open()
            demo = Rehearsal(scenario, lan, skew_s=SKEW_S, seed=1, max_consecutive_misses=100)
        else:
            demo = ProcessDemo(scenario, seed=1, max_consecutive_misses=100)  # shared CPUs
        demo.start()
        demo.run()
        results = demo.results()
    finally:
        if demo is not None:
            demo.close()
        if lan is not None:
            lan.close()
    return results, demo


def _restart(results: dict[str, Any]) -> dict[str, Any]:
    rows = results["restarts"]
    assert [r["agent"] for r in rows] == ["b"]
    row: dict[str, Any] = rows[0]
    return row


def test_the_group_stops_safely_on_the_loss(
    restart_run: tuple[dict[str, Any], ProcessDemo],
) -> None:
    results, _ = restart_run
    assert [i["kind"] for i in results["injected"]] == ["restart_agent"]
    row = _restart(results)
    coordinator = [f for f in results["faults"] if f["source"] == "coordinator"]
    first = coordinator[0]
    assert (first["code"], first["agent"]) == ("LOST_AGENT", "b")
    assert first["time_s"] >= row["kill_s"]  # after the kill, from the watchdog
    a = results["stops"]["a"]
    assert a["state"] == "stopped"
    assert "coordinator stop" in a["records"][0]["reason"]
    assert "agent 2: lost" in a["records"][0]["reason"]
    assert results["run"]["coordinator_action"] == "STOP"
    assert not results["run"]["process_failures"]


def test_the_restarted_agent_is_accepted_within_two_ticks_of_its_first_packet(
    restart_run: tuple[dict[str, Any], ProcessDemo],
) -> None:
    results, demo = restart_run
    row = _restart(results)
    assert row["restart_s"] >= row["kill_s"] + RESTART_DELAY_S
    assert row["sessions_seen"] == 2  # first contact and the restart
    assert len(set(row["session_ids"])) == 2
    assert row["first_packet_s"] >= row["restart_s"]  # the new process's own packet
    assert row["accepted_s"] is not None and row["accepted_s"] >= row["first_packet_s"]
    # One round trip: the coordinator took the new session with the packets of the agent's
    # second base tick (INIT: REGISTER and REPORT each tick), none lost, no lockout ...
    assert row["first_counter"] == 1
    # Each base tick of waiting for the coordinator's answer adds its packets: on a quiet
    # machine the answer comes within the tick (<= 2 ticks' packets); on a loaded one the
    # coordinator's tick may come later, measured on its own clock (one of five whole-suite
    # runs beside two busy loops accepted the 5th packet).
    waited = math.ceil((row["accepted_s"] - row["first_packet_s"]) / row["period_s"])
    assert row["accepted_counter"] <= PACKETS_PER_TICK * (2 + waited)
    # ... and within 2 coordinator ticks of the first packet, plus however many base periods
    # the restarted process itself was stalled (its own loop timer: arm ticks skipped in a
    # row on a loaded machine; 0 on a quiet one).
    arm = results["timing"]["b_arm"]
    stall = math.ceil(arm["max_consecutive_misses"] * arm["period_us"] * 1e-6 / row["period_s"])
    assert 0 <= row["accept_delay_ticks"] <= HANDSHAKE_TICKS + stall
    # the restarted agent heard the coordinator's stop (both directions accepted)
    b = results["stops"]["b"]
    assert b["state"] == "stopped", b["records"]
    assert any("coordinator stop" in r["reason"] for r in b["records"])
    assert results["wire"]["coordinator"]["sessions"] == 3  # a, b, b again
    assert {"coordinator", "mocap", "a", "b", "relay-b"} <= set(demo.children)
    assert all(c.proc.poll() is not None for c in demo.children.values())


def test_a_replayed_packet_of_the_old_session_is_refused_and_changes_nothing(
    restart_run: tuple[dict[str, Any], ProcessDemo],
) -> None:
    results, _ = restart_run
    row = _restart(results)
    assert row["captured"]["frozen"] > 0  # a signed datagram of the killed session
    assert row["replay"]["replayed"] == row["captured"]["frozen"]
    assert row["replay"]["session"] == row["session_ids"][0]  # the old session's packet
    assert row["replay_s"] > row["accepted_s"]  # after the new session was taken
    refused = row["retired_refused"]
    assert sum(refused.values()) == 1 and set(refused) <= {"old_session", "stale", "replayed"}
    assert row["sessions_seen"] == 2  # no session taken or lost by it
    later = [f for f in results["faults"] if f["time_s"] >= row["replay_s"]]
    assert later == []  # and no fault, no state change
    assert results["run"]["coordinator_action"] == "STOP"


def test_relay_forwards_both_ways_and_replays_the_frozen_datagram() -> None:
    with (
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as upstream,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as agent,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as ctl,
    ):
        for s in (upstream, agent, ctl):
            s.bind(("127.0.0.1", 0))
            s.settimeout(2.0)
        relay = Relay("127.0.0.1", upstream.getsockname())
        packet = bytes(12) + (0x1234).to_bytes(8, "little") + bytes(20)
        agent.sendto(packet, relay.down.getsockname())
        relay.serve_once()
        data, via = upstream.recvfrom(2048)
        assert data == packet
        upstream.sendto(b"answer", via)
        relay.serve_once()
        assert agent.recv(2048) == b"answer"
        ctl.sendto(b"freeze", relay.ctl.getsockname())
        relay.serve_once()
        assert json.loads(ctl.recv(2048)) == {"frozen": len(packet)}
        agent.sendto(b"newer", relay.down.getsockname())  # forwarded, not kept
        relay.serve_once()
        assert upstream.recv(2048) == b"newer"
        ctl.sendto(b"replay", relay.ctl.getsockname())
        relay.serve_once()
        assert json.loads(ctl.recv(2048)) == {"replayed": len(packet), "session": f"{0x1234:#018x}"}
        assert upstream.recv(2048) == packet
        for s in (relay.down, relay.up, relay.ctl):
            s.close()
