"""The laser as controllers meet it: its parameters drifting, its sensors, the plant, and the twin calibrated on measured FROG pulses."""
