"""Stage 4, agents: SAC (Stable-Baselines3) on the model or the plant, policy files, warm starts."""
