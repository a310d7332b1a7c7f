"""LeRobot plugin: the `structured_transformer` policy and the `stirfry` env.

LeRobot imports this distribution by name at start-up (register_third_party_plugins); importing the config
modules registers them with draccus so `--policy.type=structured_transformer` resolves. The policy factory
then finds `modeling_structured_transformer.StructuredTransformerPolicy` beside the config module.
"""

from stirfry_eval.lerobot_env import StirFryEnvConfig

from .structured_transformer.configuration_structured_transformer import StructuredTransformerConfig

__all__ = ["StructuredTransformerConfig", "StirFryEnvConfig"]
