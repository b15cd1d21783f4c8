"""ebnn_rl: explanation-based neural network learning (Mitchell & Thrun 1993) for TorchRL.

The names below are imported when first used, so that a tool needing only the torch-free
helpers (the reports, the study's steps) does not pay for importing torch and TorchRL."""

import importlib

_WHERE = {
    "AccuracyWeighting": "ebnn_rl.transforms",
    "ActionModels": "ebnn_rl.models",
    "AngleEncoding": "ebnn_rl.models",
    "EBNNLoss": "ebnn_rl.objectives",
    "EBNNDDPGLoss": "ebnn_rl.td3",
    "EBNNTD3Loss": "ebnn_rl.td3",
    "LocalQuadraticQ": "ebnn_rl.instance_q",
    "LocalQuadraticReplay": "ebnn_rl.instance_q",
    "ModelJacobianExplainer": "ebnn_rl.transforms",
    "StateActionExplainer": "ebnn_rl.transforms",
    "StateActionModel": "ebnn_rl.state_action_model",
    "TDLambdaSlopeEstimator": "ebnn_rl.estimators",
    "WholeEpisodes": "ebnn_rl.transforms",
    "functional": "ebnn_rl.functional",
    "keys": "ebnn_rl.keys",
}
__all__ = sorted(_WHERE)


def __getattr__(name: str):
    if name not in _WHERE:
        raise AttributeError(f"module 'ebnn_rl' has no attribute {name!r}")
    module = importlib.import_module(_WHERE[name])
    value = module if module.__name__ == f"ebnn_rl.{name}" else getattr(module, name)
    globals()[name] = value  # once: later lookups find it directly
    return value


def __dir__() -> list[str]:
    return __all__
