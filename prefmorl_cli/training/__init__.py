"""The training loop `train(config)` and greedy evaluation on fixed seeded episodes."""
