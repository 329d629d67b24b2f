"""Fault injection for the emulated EtherCAT chain, in the spirit of
``youbot_hil.sim_backend.faults``.

:class:`EthercatFaults` says what goes wrong; the chain applies it frame by frame with its
own seeded RNG. The text form (``youbot-hil sim --ethercat IFACE --fault SPEC``, and the
``fault SPEC`` control line) is ``key=value`` items joined by commas:

- ``drop=P``: a frame is lost with probability P (never answered: the master times out);
- ``cut=N``: the cable is cut after chain position N: slaves beyond never see a frame and
  slave N closes the loop (``cut=0``: the cable at the master, nothing comes back);
- ``silent=5+6``: these controllers (project node numbers) pass frames on untouched (their
  ESC neither answers nor counts: a hung slave);
- ``safeop=7``: these controllers refuse SAFE-OP -> OP (SAFE-OP + ERROR, AL code 0x0001);
- ``wkc=K``: K is added to the working counter of every process-data datagram (LRD/LWR/LRW)
  that some slave served (a miscounting slave; negative K: too low).

``none`` (or an empty text) is no fault.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from youbot_hil.common.errors import ConfigError


@dataclass(frozen=True)
class EthercatFaults:
    """What goes wrong on the emulated chain.

    Attributes:
        drop: probability that a frame is lost (0..1).
        cut_after: chain position after which the cable is cut (None: intact).
        silent_nodes: controllers (node numbers) whose ESC passes frames untouched.
        stuck_safeop: controllers (node numbers) that refuse SAFE-OP -> OP.
        wkc_offset: added to the WKC of served process-data datagrams.
    """

    drop: float = 0.0
    cut_after: int | None = None
    silent_nodes: frozenset[int] = field(default_factory=frozenset)
    stuck_safeop: frozenset[int] = field(default_factory=frozenset)
    wkc_offset: int = 0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.drop) and 0.0 <= self.drop <= 1.0):
            raise ConfigError(f"EtherCAT fault drop={self.drop!r}: a probability in 0..1")
        if self.cut_after is not None and not 0 <= self.cut_after <= 1000:
            raise ConfigError(f"EtherCAT fault cut={self.cut_after!r}: a chain position >= 0")
        for name in ("silent_nodes", "stuck_safeop"):
            if not all(1 <= n <= 127 for n in getattr(self, name)):
                raise ConfigError(f"EtherCAT fault {name}: node numbers 1..127")
        if not -100 <= self.wkc_offset <= 100:
            raise ConfigError(f"EtherCAT fault wkc={self.wkc_offset}: -100..100")

    def describe(self) -> str:
        """The text form, ``"none"`` when nothing is injected."""
        parts = []
        if self.drop:
            parts.append(f"drop={self.drop:g}")
        if self.cut_after is not None:
            parts.append(f"cut={self.cut_after}")
        if self.silent_nodes:
            parts.append("silent=" + "+".join(str(n) for n in sorted(self.silent_nodes)))
        if self.stuck_safeop:
            parts.append("safeop=" + "+".join(str(n) for n in sorted(self.stuck_safeop)))
        if self.wkc_offset:
            parts.append(f"wkc={self.wkc_offset}")
        return ",".join(parts) if parts else "none"

    @classmethod
    def parse(cls, text: str) -> EthercatFaults:
        """Parse the text form; ConfigError on an unknown key or a bad value."""
        if text.strip().lower() in ("", "none"):
            return cls()
        kwargs: dict[str, object] = {}
        for item in filter(None, (s.strip() for s in text.split(","))):
            key, eq, value = item.partition("=")
            key, value = key.strip(), value.strip()
            try:
                if not eq:
                    raise ValueError(item)
                if key == "drop":
                    kwargs["drop"] = float(value)
                elif key == "cut":
                    kwargs["cut_after"] = int(value)
                elif key in ("silent", "safeop"):
                    nodes = frozenset(int(n) for n in value.split("+") if n)
                    kwargs["silent_nodes" if key == "silent" else "stuck_safeop"] = nodes
                elif key == "wkc":
                    kwargs["wkc_offset"] = int(value)
                else:
                    raise ConfigError(f"EtherCAT fault {item!r}: keys are drop, cut, silent, "
                                      "safeop, wkc")  # fmt: skip
            except ValueError:
                raise ConfigError(f"EtherCAT fault {item!r}: cannot parse the value") from None
        return cls(**kwargs)  # type: ignore[arg-type]
