"""Codec throughput: the struct hot path against cantools with the DBC, on the same frames."""

from __future__ import annotations

import random
import time
from collections.abc import Callable
from typing import Any

from youbot_hil.common.optional import require
from youbot_hil.driver import can_codec as cc
from youbot_hil.driver.dbc import dbc_path
from youbot_hil.driver.process_image import ControllerMode, JointCommand, JointStatus


def sample_frames(n: int, seed: int = 1) -> list[tuple[int, bytes]]:
    """``n`` frames of the mix one cycle produces: COMMAND, FLAGS and STATUS per node."""
    rng = random.Random(seed)
    frames: list[tuple[int, bytes]] = []
    while len(frames) < n:
        node = rng.randint(1, 9)
        value = rng.randint(-(2**20), 2**20)
        frames.append(cc.encode_command(node, JointCommand(ControllerMode.VELOCITY, value)))
        frames.append(cc.encode_flags(node, rng.getrandbits(18)))
        status = JointStatus(value * 7, rng.randint(-3000, 3000), rng.randint(-4000, 4000), 0)
        frames.append(cc.encode_status(node, status))
    return frames[:n]


def _rate(fn: Callable[[], None], n_frames: int, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return n_frames / best


def codec_throughput(n_frames: int = 20000, repeat: int = 3) -> dict[str, Any]:
    """Decode + re-encode frames/s for the struct codec and for cantools, and their ratio."""
    frames = sample_frames(n_frames)
    cantools = require("cantools", "bench driver (the cantools baseline)")
    db: Any = cantools.database.load_file(str(dbc_path()))

    def struct_codec() -> None:
        for arb, data in frames:
            f = cc.decode_frame(arb, data)
            if isinstance(f, cc.StatusFrame):
                cc.encode_status(f.node, JointStatus(f.position, f.current, f.velocity, 0))
            elif isinstance(f, cc.FlagsFrame):
                cc.encode_flags(f.node, f.flags)
            elif isinstance(f, cc.CommandFrame):
                cc.encode_command(f.node, f.command)

    def cantools_codec() -> None:
        for arb, data in frames:
            db.encode_message(arb, db.decode_message(arb, data, decode_choices=False))

    ours = _rate(struct_codec, n_frames, repeat)
    theirs = _rate(cantools_codec, n_frames, repeat)
    return {
        "frames": n_frames,
        "struct_frames_per_s": ours,
        "cantools_frames_per_s": theirs,
        "ratio_struct_vs_cantools": ours / theirs,
    }
