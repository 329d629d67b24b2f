"""mocap package."""
