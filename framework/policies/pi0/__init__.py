"""LeRobot's π0 (``policy: pi0``): its config and registration, and its modeling adapter."""
