"""The report's QA thresholds (the qa: section of params.yaml)."""

from __future__ import annotations

import pytest
import yaml
from report_fakes import ROOT

from pipeline.errors import ConfigError
from pipeline.report import QaParams


def test_qa_params_validate_and_match_params_yaml() -> None:
    for bad in (
        {"min_accepted_share": 1.5},
        {"gate_margin_m": 0.0},
        {"min_split_frames": -1},
        {"min_split_frames": 2.5},
        {"allow_camera_from_params": "yes"},
        {"offset_min_ratio": -1.0},
    ):
        with pytest.raises(ConfigError, match="qa\\."):
            QaParams(**bad)
    with pytest.raises(ConfigError, match=r"unknown key qa\.min_acepted_share"):
        QaParams.from_mapping({"min_acepted_share": 0.5})
    section = yaml.safe_load((ROOT / "params.yaml").read_text())["qa"]
    assert QaParams.from_mapping(section) == QaParams()  # params.yaml states the defaults, every key known
    assert set(section) == set(QaParams().as_dict())
