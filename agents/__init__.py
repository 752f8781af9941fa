"""The TorchRL recovery controller (ppo-attn) and its baseline (ppo)."""
