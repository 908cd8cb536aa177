"""LeRobot's SmolVLA (``policy: smolvla``): its config and registration, and its modeling adapter."""
