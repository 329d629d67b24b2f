"""One robot's onboard agent: the vehicle-arm controller (TPIK1 slow, TPIK2 fast), the dual-rate
runtime, its config, loop timing and real-time settings."""
