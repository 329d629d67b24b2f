"""Public switch and warm-up of the compiled control kernels (see :mod:`control._kernels`).

Call :func:`warmup` once at start-up, before enabling motors: the first use of each compiled
kernel otherwise compiles it (about 15 s on a desktop core, several times that on the Atom) or
loads it from numba's disk cache (about 0.5 s) inside a control tick. With numba missing or
``YOUBOT_HIL_NO_JIT=1`` in the environment the controller runs its pure-numpy reference code
(same results, about 3x slower) and :func:`warmup` returns at once.
"""

from __future__ import annotations

from control._kernels import JIT_ENABLED, warmup

__all__ = ["enabled", "warmup"]


def enabled() -> bool:
    """True when the compiled kernels are in use."""
    return JIT_ENABLED
