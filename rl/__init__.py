"""rl: the compact DeepMimic imitation stage (PyBullet environment, PPO in PyTorch)."""
