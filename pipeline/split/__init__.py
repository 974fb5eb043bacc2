"""Trajectories and train/val/test splits (whole trajectories by a seeded hash), and the dataset files."""
