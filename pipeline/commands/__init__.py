"""The commands above the stages: one module per DVC stage command (hand-offs on disk), and ``inspect``."""
