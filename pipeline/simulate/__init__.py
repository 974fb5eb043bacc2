"""Synthetic lab sessions with ground truth: rendering, arm motion, and writers for every recording format."""

from pipeline.simulate.render import Distractor, led_blob_centroid, render_color, render_depth

__all__ = ["Distractor", "led_blob_centroid", "render_color", "render_depth"]
