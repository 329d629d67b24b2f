"""Telemetry to Rerun (and a PNG) that never blocks a control tick.

Use::

    from youbot_hil.tools.telemetry import Obstacle, add_rerun_arguments, telemetry_from_args

    add_rerun_arguments(parser)                      # --rerun-save/-spawn/-connect, --plot
    tel = telemetry_from_args(args, "youbot-hil-demo", agents=("a", "b"))
    try:
        tel.obstacles([Obstacle((1.5, 0.3, 0.0), 0.25, hemisphere=True)])
        tel.goal((3.0, -0.5, 0.4))
        while running:                               # in the control loops, t = clock.now()
            tel.desired_velocity(t, xdot)            # coordinator / mission manager
            tel.cooperative_velocity(t, x_tilde)
            tel.weights(t, {"a": mu_a, "b": mu_b})
            tel.noncooperative_velocity(t, "a", xdot_t_a)   # agent a, base tick
            tel.avoidance(t, "a", activation, reference_rate)
            tel.robot(t, "a", (x, y, yaw), q_arm, gripper_spacing)
            tel.object_pose(t, position, quaternion_xyzw)
            tel.loop_timing(t, "a_base", step_time, misses)
            tel.text_event(t, "ERROR", "agent b: lost coordinator")
    finally:
        tel.close()                                  # flushes, writes the PNG; never raises
    print(tel.stats)                                 # logged, dropped, written, errors, ...

Every producer call returns at once (False when the record was dropped because the queue
is full, or skipped); nothing in it raises for a bad sample: the consumer counts it in
``stats.errors``. Times ``t`` are the simulation time [s] (the loop clock's ``now()``), on
the Rerun timeline ``sim_time``; log-time and log-tick timelines are off, so a lockstep run
records the same data every time. In lockstep, call ``tel.flush()`` between ticks (never
inside one) if the recording must be complete rather than best effort.

Entity paths (``{agent}`` and ``{loop}`` are names without ``/``; vectors are one entity with
one series per component, twists labelled vx vy vz wx wy wz):

=========================================  ===================  ===============================
entity path                                archetype            logged by
=========================================  ===================  ===============================
``world``                                  ViewCoordinates      static, right-handed, z up
``world/robots/{agent}/base``              Boxes3D              ``robot()`` base box (URDF)
``world/robots/{agent}/links``             Capsules3D           ``robot()`` mount, J1..J5, tool
``world/robots/{agent}/joints``            Points3D             ``robot()`` arm joint frames
``world/robots/{agent}/gripper``           Boxes3D              ``robot()`` palm + 2 fingers
``world/object``                           Boxes3D              ``object_pose()``
``world/obstacles``                        Ellipsoids3D         ``obstacles()`` static
``world/goal``                             Points3D             ``goal()`` static unless ``t``
``events``                                 TextLog              ``text_event()``
``ts/object/desired_velocity``             Scalars (6)          ``desired_velocity()`` Fig. 7a
``ts/object/cooperative_velocity``         Scalars (6)          ``cooperative_velocity()`` 7b
``ts/noncoop_velocity/{agent}``            Scalars (6)          ``noncooperative_velocity()``
                                                                Fig. 7c (a), 7d (b)
``ts/avoidance/activation/{agent}``        Scalars (1 or n)     ``avoidance()`` Fig. 7e
``ts/avoidance/reference_rate/{agent}``    Scalars (1 or n)     ``avoidance()`` Fig. 7f
``ts/coordinator/weights``                 Scalars (N agents)   ``weights()``: mu_i / sum mu
``ts/coordinator/projected_share``         Scalars (1)          ``projection()``: eqs. 10-11
``ts/coordinator/admissible_rank``         Scalars (N agents)   ``projection()``: trace H_i
``ts/timing/step_time/{loop}``             Scalars [s]          ``loop_timing()``
``ts/timing/deadline_misses/{loop}``       Scalars [count]      ``loop_timing()``
any path given to ``scalars``/``vector``   Scalars              generic series
=========================================  ===================  ===============================

The blueprint (``blueprint.py``) opens on the 3D view of ``world`` and the event log beside a
grid of the time-series panels of ``paths.panels``; the PNG (``--plot``) draws the same
panels from the series kept in memory (at most ``max_samples`` per series, decimated).
"""

from __future__ import annotations

from youbot_hil.tools.telemetry.api import LEVELS, NullTelemetry, TelemetrySink, TelemetryStats
from youbot_hil.tools.telemetry.args import (
    add_rerun_arguments,
    outputs_from_args,
    telemetry_from_args,
)
from youbot_hil.tools.telemetry.outputs import TelemetryOutputs
from youbot_hil.tools.telemetry.records import Obstacle
from youbot_hil.tools.telemetry.sink import Telemetry

__all__ = [
    "LEVELS",
    "NullTelemetry",
    "Obstacle",
    "Telemetry",
    "TelemetryOutputs",
    "TelemetrySink",
    "TelemetryStats",
    "add_rerun_arguments",
    "outputs_from_args",
    "telemetry_from_args",
]
