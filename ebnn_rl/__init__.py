"""ebnn_rl: explanation-based neural network learning (Mitchell & Thrun 1993) for TorchRL."""

__all__: list[str] = []
