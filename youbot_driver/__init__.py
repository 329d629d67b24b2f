"""youbot_driver package."""
