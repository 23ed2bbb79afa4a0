"""Benches: lockstep software-in-the-loop (and later real-time hardware-in-the-loop), scenarios,
metrics and reports. The only package that wires onboard, firmware_sim and fleet_manager together."""
