"""youbot_hil.sim_backend package."""
