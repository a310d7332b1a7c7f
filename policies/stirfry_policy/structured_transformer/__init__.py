"""The `structured_transformer` LeRobot policy: DMP leader + Structured-Transformer follower."""

from .configuration_structured_transformer import StructuredTransformerConfig

__all__ = ["StructuredTransformerConfig"]
