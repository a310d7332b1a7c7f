"""stirfry ManiSkill task suite. Importing it registers `StirFry-v1` with ManiSkill and gymnasium.

`stirfry_tasks.spec` holds the constants every layer shares (rates, pose layout, feature keys).
"""

from . import agents  # noqa: F401  registers the panda_wok / panda_spatula agents
from .envs.stir_fry import StirFryEnv  # noqa: F401  registers StirFry-v1
from .spec import CONTROL_FREQ, SIM_FREQ

__all__ = ["StirFryEnv", "SIM_FREQ", "CONTROL_FREQ"]
