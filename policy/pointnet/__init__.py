"""PointNet++ point-wise suction affordance: ops, network, checkpoints."""

from policy.pointnet.model import (
    CONFIGS,
    PAPER,
    SMALL,
    PointNetConfig,
    PointNetSeg,
    SetAbstractionConfig,
    build_model,
    get_config,
    normalize_inputs,
    score_loss,
)

__all__ = [
    "CONFIGS",
    "PAPER",
    "SMALL",
    "PointNetConfig",
    "PointNetSeg",
    "SetAbstractionConfig",
    "build_model",
    "get_config",
    "normalize_inputs",
    "score_loss",
]
