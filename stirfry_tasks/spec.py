"""What every layer of stirfry agrees on, defined once: rates, the pose layout, the feature keys, the episode
and success defaults. Plain Python, no simulator: the task, the datasets, the policy and the evaluation all
read their constants from here.

Pose layout. Every 12-D pose vector (actions, `observation.state`) is [wok | spatula], each (x, y, z, roll,
pitch, yaw) in the world frame, R = Rz(yaw) Ry(pitch) Rx(roll). The wok is held by the left arm, the spatula
by the right. The policy calls the wok the *leader* and the spatula the *follower*
(stirfry_policy.structured_transformer.features); the task and the datasets speak of wok and spatula.
"""

from __future__ import annotations

# ---- rates
SIM_FREQ = 100      # Hz physics: a particle's capped travel per step (15 mm) stays below the 20 mm wok wall
CONTROL_FREQ = 50   # Hz: demonstrations, datasets, policies and the env's control step
CAMERA_HZ = 10      # Hz: the top camera (the paper's); held in between control steps
CAMERA_SIZE = 96    # px, square: the top camera of the datasets, the policy and the evaluation
VIDEO_EVERY = 2     # control steps per frame of the evaluations' human-view videos (25 fps): a frame costs 2x a step

# ---- control
# The default control mode: 12-D world-frame tool poses, the spatula arm compliant (it tracks in free space and
# yields against the wok and the food; stirfry_tasks.controllers). "pd_ee_pose" is the same with a stiff arm.
DEFAULT_CONTROL_MODE = "pd_ee_pose_compliant"

# ---- pose layout
POSE_DIM = 6
POSE_AXES = ("x", "y", "z", "roll", "pitch", "yaw")
WOK = slice(0, POSE_DIM)                 # the left arm's tool in a 12-D pose vector
SPATULA = slice(POSE_DIM, 2 * POSE_DIM)  # the right arm's tool
ARM_OF_TOOL = {"wok": "left", "spatula": "right"}
POSE_NAMES = tuple(f"{arm}_{axis}" for arm in ("left", "right") for axis in POSE_AXES)

# ---- LeRobot feature keys (datasets and the policy)
ACTION = "action"
STATE = "observation.state"
IMAGE = "observation.images.top"
ENV_STATE = "observation.environment_state"
ENV_STATE_NAMES = ("displacement", "centroid_x", "centroid_y", "centroid_z", "spill_fraction")

# ---- the suite's tasks (stirfry_tasks.TASKS holds their classes)
DEFAULT_TASK = "StirFry-v1"   # what every CLI and loop runs unless told otherwise

# ---- episodes and success
# Every task's episode success, one rule: the task's condition holds at the episode's last step (reached and
# held until the end, as a cook's dish is). `terminated` is only the task's `fail` (the goal became
# unreachable); the time limit ends an episode. RolloutSeries, stirfry-eval and lerobot-eval all read it so.
SUCCESS_RULE = "the task's success condition holds at the episode's last control step"
EPISODE_LENGTH = 650          # StirFry-v1's control steps: the static phase and 12 cycles, room for several feedback rounds
TARGET_DISPLACEMENT = 0.35    # the env's default target when none is given
DISPLACEMENT_TOLERANCE = 0.08  # a cycle's peak counts as on target within this
SUCCESS_CYCLES = 2             # the last this many completed cycles must be on target

# ---- phase labelling of a wok motion (the env's cycle tracker, motions.cycles_of_wok_motion and the importers)
CYCLE_START = 0.015   # [m] a cycle starts when the wok passes this far forward of its rest position ...
CYCLE_REARM = 0.0075  # [m] ... having come back within this of it since the last start

# The task's cooking-quality measures beside displacement (StirFryEnv.cooking_quality), as info and results keys.
QUALITY_KEYS = ("heat_exposure_cv", "heat_touched_recent", "heat_longest_contact_s", "mixing_index")
