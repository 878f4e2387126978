"""PPO policies (SGNav and baselines), training, and the runtime control client."""
