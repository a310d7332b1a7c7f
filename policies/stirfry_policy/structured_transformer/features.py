"""The policy's view of the 12-D pose vector and its feature keys, written once.

The wok leads and the spatula follows: the leader is the wok's pose (the left arm's tool), the follower the
spatula's (the right arm's). The keys are the datasets' (stirfry_tasks.spec).
"""

from stirfry_tasks.spec import ACTION, ENV_STATE, IMAGE, POSE_DIM, SPATULA, STATE, WOK

LEADER = WOK          # slice of the wok pose in [leader | follower]
FOLLOWER = SPATULA    # slice of the spatula pose
POSES = 2 * POSE_DIM  # the 12-D [leader | follower] vector of actions and observation.state

__all__ = ["ACTION", "ENV_STATE", "FOLLOWER", "IMAGE", "LEADER", "POSES", "POSE_DIM", "STATE"]
