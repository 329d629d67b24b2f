"""The demo as separate processes over UDP: the parent (``run``), one agent process per robot, the
simulated Motive, their results and telemetry parts."""
