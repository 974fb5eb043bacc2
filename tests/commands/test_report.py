"""``armpipe report`` (the DVC stage) on a --data folder it cannot use: one line naming the file, exit 2."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest

from pipeline import cli

PARAMS = Path(__file__).resolve().parents[2] / "params.yaml"


def report_cli(capsys: pytest.CaptureFixture[str], data: Path, out: Path) -> tuple[int, str]:
    with pytest.raises(SystemExit) as done:
        cli.main(["-q", "report", "--data", str(data), "--params", str(PARAMS), "--out", str(out)])
    return int(done.value.code or 0), capsys.readouterr().err


@pytest.mark.parametrize(
    ("content", "reason"),
    [
        (None, "not found; run the stage that writes it"),
        (b"PAR1 this is not a parquet file", "cannot read stage output ("),
        (pd.DataFrame({"stamp_ns": [1, 2]}), "samples lack columns ['recording', 'status', 'trajectory_id'"),
    ],
    ids=["missing", "not-parquet", "other-table"],
)
def test_a_data_folder_without_usable_samples_is_one_line_naming_the_file_and_exit_2(
    capsys, tmp_path, content, reason
) -> None:
    samples = tmp_path / "data" / "samples.parquet"
    samples.parent.mkdir()
    if isinstance(content, bytes):
        samples.write_bytes(content)
    elif content is not None:
        content.to_parquet(samples)
    code, err = report_cli(capsys, samples.parent, tmp_path / "qa")
    lines = err.strip().splitlines()
    assert code == 2, err
    assert len(lines) == 1 and lines[0].startswith(f"armpipe: error: {samples}: "), err
    assert reason in lines[0] and "internal error" not in err
    assert not (tmp_path / "qa").exists()
