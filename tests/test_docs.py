"""Docs and code agree: README's column table is the schema, README's first lines are the two commands."""

from __future__ import annotations

from pathlib import Path

from pipeline.io.tables import load_schema, markdown_table

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_column_table_is_generated_from_the_samples_schema():
    text = README.read_text(encoding="utf-8")
    block = text.split("<!-- samples-schema:begin -->\n", 1)[1].split("\n<!-- samples-schema:end -->", 1)[0]
    assert block == markdown_table("samples")


def test_samples_schema_holds_the_contract_columns():
    names = load_schema("samples").names
    contract = [
        "recording",
        "stamp_ns",
        "status",
        *[f"joint_{i}" for i in range(1, 7)],
        "end_effector_x",
        "end_effector_y",
        "end_effector_z",
        "end_effector_roll",
        "end_effector_pitch",
        "end_effector_yaw",
        "led_u",
        "led_v",
        "depth_3D_x",
        "depth_3D_y",
        "depth_3D_z",
        "rmse",
        "trajectory_id",
        "split",
    ]
    assert [c for c in names if c in contract] == contract


def test_readme_starts_with_the_setup_and_run_and_the_test_commands_ci_uses():
    lines = README.read_text(encoding="utf-8").splitlines()
    commands = lines[lines.index("```bash") + 1 : lines.index("```bash") + 3]
    assert "armpipe run recordings/" in commands[0]
    assert "pytest" in commands[1]
    ci = (README.parent / ".ci" / "run").read_text(encoding="utf-8")
    assert commands[1] in ci
