"""The TorchRL recovery controller (ppo-attn) and its baseline (ppo)."""

ALGOS = ("ppo-attn", "ppo")  # the trainable algorithms: the one list pz-train, pz-eval and pz-study use
