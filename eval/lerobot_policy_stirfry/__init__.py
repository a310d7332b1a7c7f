"""LeRobot's entry into stirfry: the one module that gathers the `structured_transformer` policy and the
`stirfry` env config for discovery.

LeRobot imports every installed distribution whose name starts with `lerobot_policy_` (and equals an
importable module) at start-up (`register_third_party_plugins`). This module is that import: it sits above
the whole suite (tasks <- datasets <- policy <- eval <- this), so no package below it imports another
against the one-way order. Importing the two config modules registers them with draccus, so
`--policy.type=structured_transformer` and `--env.type=stirfry` resolve; the policy factory then finds
`modeling_structured_transformer.StructuredTransformerPolicy` beside the config module.
"""

from stirfry_eval.lerobot_env import StirFryEnvConfig
from stirfry_policy.structured_transformer.configuration_structured_transformer import StructuredTransformerConfig

__all__ = ["StructuredTransformerConfig", "StirFryEnvConfig"]
