"""Controllers, PPO training and safety-vs-throughput curves for CHICO-HRC-v0."""
