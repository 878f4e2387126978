"""PPO training of the four methods: environments with their target-state sources, runs, callbacks."""
