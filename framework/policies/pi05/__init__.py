"""LeRobot's π0.5 (``policy: pi05``): its config and registration, and its modeling adapter."""
