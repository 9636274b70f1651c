"""Running scenarios: the co-simulation loop and the crash-isolating process runner."""
