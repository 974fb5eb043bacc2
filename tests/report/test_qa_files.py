"""qa/'s files as the stages write them."""

from __future__ import annotations

from report_fakes import ROOT, fake_evidence, fake_samples, fake_summary

from pipeline.io.tables import STATUSES
from pipeline.report import CONTACT_SHEET_PER_STATUS


def test_the_stages_hand_the_sheet_as_many_frames_per_status_as_it_shows_and_the_docs_say(tmp_path) -> None:
    from pipeline.io.summary import as_summary
    from pipeline.params import load_params
    from pipeline.report.qa_files import write_qa

    samples = fake_samples({"one": 400, "two": 300}, seed=9)
    every = fake_evidence(samples, list(zip(samples["recording"], samples["frame_index"], strict=True)))
    write_qa(tmp_path, samples, as_summary(fake_summary(samples)), every, load_params(ROOT / "params.yaml"), None, [])
    page = (tmp_path / "report.html").read_text(encoding="utf-8")
    for s in STATUSES:
        total = int((samples["status"] == s).sum())
        assert f"({min(CONTACT_SHEET_PER_STATUS, total)} shown of {total})" in page
    assert CONTACT_SHEET_PER_STATUS == 14
    docs = (ROOT / "docs" / "report.md").read_text(encoding="utf-8")
    assert f"(at most {CONTACT_SHEET_PER_STATUS}," in docs
