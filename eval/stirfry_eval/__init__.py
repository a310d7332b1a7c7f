"""Displacement-success evaluation and the LeRobot `stirfry` env config."""
