"""youbot_hil.driver package."""
