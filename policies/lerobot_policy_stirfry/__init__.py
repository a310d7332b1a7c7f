"""LeRobot plugin: the `structured_transformer` policy and the `stirfry` env."""
