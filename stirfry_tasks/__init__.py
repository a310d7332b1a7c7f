"""stirfry ManiSkill task suite. Importing it registers `StirFry-v1` with ManiSkill and gymnasium."""

from . import agents  # noqa: F401  registers the panda_wok / panda_spatula agents
from .envs.stir_fry import CONTROL_FREQ, SIM_FREQ, StirFryEnv  # noqa: F401  registers StirFry-v1

__all__ = ["StirFryEnv", "SIM_FREQ", "CONTROL_FREQ"]
