"""Onboard controller of one AGV: CAN master, wheel control, estimation, navigation and motion."""
