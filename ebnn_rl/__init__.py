"""ebnn_rl: explanation-based neural network learning (Mitchell & Thrun 1993) for TorchRL."""

from ebnn_rl import functional, keys
from ebnn_rl.estimators import TDLambdaSlopeEstimator
from ebnn_rl.instance_q import LocalQuadraticQ
from ebnn_rl.models import ActionModels, AngleEncoding
from ebnn_rl.objectives import EBNNLoss
from ebnn_rl.transforms import AccuracyWeighting, ModelJacobianExplainer

__all__ = [
    "AccuracyWeighting",
    "ActionModels",
    "AngleEncoding",
    "EBNNLoss",
    "LocalQuadraticQ",
    "ModelJacobianExplainer",
    "TDLambdaSlopeEstimator",
    "functional",
    "keys",
]
