"""servo_bridge package."""
