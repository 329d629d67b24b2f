"""The exit codes of every ``youbot-hil`` command (also in ``--help`` and the README)."""

from __future__ import annotations

OK = 0
"""Success: the command did its work; a run reached its goal with no fault."""
GOAL_NOT_REACHED = 1
"""A run ended (time limit, or the group stopped on request) without reaching its goal."""
USAGE = 2
"""Bad input: an argument, a config or key file, a capture file, a missing interface or
optional package. The message names what and where; nothing moved."""
FAULT = 3
"""A safety fault stopped the robots (a device fault, a lost node, MoCap timeout); the
record says which."""
COLLISION = 4
"""A run in which a robot body or the carried object went into an obstacle (a negative
ground-truth clearance), whatever else happened; ``results["failure"]`` says where."""
INTERRUPTED = 130
"""Interrupted (Ctrl-C / SIGINT): motors stopped, what was done is kept (partial results)."""

EPILOG = f"""exit codes:
  {OK:<4} success (the goal reached, or the command done)
  {GOAL_NOT_REACHED:<4} the run ended without reaching its goal
  {USAGE:<4} bad input or usage (the message says what and where)
  {FAULT:<4} a safety fault stopped the robots (the record says which)
  {COLLISION:<4} a body or the carried object went into an obstacle (negative clearance)
  {INTERRUPTED:<4} interrupted (Ctrl-C): motors stopped, partial results kept"""
"""The exit-code table printed under every ``--help``."""
