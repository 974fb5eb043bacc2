"""Ingest: one pass over a recording, each image decoded once, and what is kept of each frame (evidence)."""
