"""The stir-fry policy: a DMP leader for the wok and the Structured-Transformer follower for the spatula.

`structured_transformer/` is the LeRobot policy (configuration, network, incremental inference, the policy,
the closed loop, processors); beside it the parts it is built from: the DMP leader (`dmp`), the camera
measure (`vision`), the closed loop's update rule (`feedback`), the loss (`soft_dtw`), the metrics
(`metrics`), the pose normaliser (`normalise`), the follower trainer of the benchmarks (`training`) and its
baselines (`baselines`). LeRobot discovers it through the `lerobot_policy_stirfry` plugin module.
"""
