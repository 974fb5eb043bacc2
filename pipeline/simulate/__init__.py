"""Synthetic lab sessions with ground truth: rendering, arm motion, and writers for every recording format."""

from pipeline.simulate.effects import SceneEffects
from pipeline.simulate.render import Distractor, led_blob_centroid, render_color, render_depth
from pipeline.simulate.session import SimConfig, SimResult, plan_session, simulate_session, truth_path_for
from pipeline.simulate.writers import FORMATS

__all__ = [
    "FORMATS",
    "Distractor",
    "SceneEffects",
    "SimConfig",
    "SimResult",
    "led_blob_centroid",
    "plan_session",
    "render_color",
    "render_depth",
    "simulate_session",
    "truth_path_for",
]
