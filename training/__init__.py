"""Offline work: PPO training of SGNav and the baselines (``training.ppo``), and the lite grounding
model's dataset and training (``training.lite``). Nothing at runtime imports this package."""
