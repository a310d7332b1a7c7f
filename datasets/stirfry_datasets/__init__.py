"""Stir-fry demonstrations -> LeRobot v3 datasets (`stirfry-data`)."""
