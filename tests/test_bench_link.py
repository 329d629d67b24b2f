"""``youbot-hil bench link`` prints its figures (values are machine-dependent: not checked)."""

from __future__ import annotations

from youbot_hil.tools.bench.link import link_costs


def test_link_costs_has_every_figure() -> None:
    figures = link_costs(n=50, repeat=2)
    assert figures["datagram_bytes"] == 44 + 412 + 16  # header + report payload + tag
    for name in ("hmac_sha256_verify", "session_open"):
        assert figures[name]["median_us"] > 0
    ed = figures["ed25519_verify"]
    assert isinstance(ed, str) or ed["median_us"] > 0
