"""The cooperative policy: the coordinator and its config, the fusion of the agents' velocities
(seed eqs. 9-12) and the mission (object goal, desired velocity)."""
