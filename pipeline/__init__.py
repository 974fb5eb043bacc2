"""armpipe: offline robot-arm recordings -> gated LED/FK datasets -> FK/IK models."""

__version__ = "0.1.0"
__all__ = ["__version__"]
