"""pipeline.yamlfile: a user's YAML read with its bounds (duplicate keys, alias bombs, self-reference, size) and
one-line errors that name the file, as the error class its caller asks for."""

from __future__ import annotations

import pytest
import yaml

from pipeline.errors import ConfigError, RecordingError
from pipeline.yamlfile import MAX_YAML_NODES, YamlLimitError, load_yaml_text, read_yaml


def test_plain_yaml_loads_as_pyyaml_gives_it():
    assert load_yaml_text("a: 1\nb: [x, 2.5]\nc: {d: null}\n") == {"a": 1, "b": ["x", 2.5], "c": {"d": None}}


def test_exponent_floats_load_as_numbers_as_yaml_1_2_reads_them():
    text = "a: 1e-1\nb: 25e-3\nc: 2.5e3\nd: -1E+2\ne: .5e1\nf: 1.0e-2\ng: 1e5x\nh: /e1\ni: e5\nj: 12\n"
    numbers = {"a": 0.1, "b": 0.025, "c": 2500.0, "d": -100.0, "e": 5.0, "f": 0.01, "j": 12}
    assert load_yaml_text(text) == {**numbers, "g": "1e5x", "h": "/e1", "i": "e5"}
    assert yaml.safe_load("a: 1e-1") == {"a": "1e-1"}  # PyYAML's own loader is left as it is


def test_a_key_named_twice_is_refused_with_both_lines():
    with pytest.raises(YamlLimitError, match="duplicate key 'a' at lines 1 and 3"):
        load_yaml_text("a: 1\nb: 2\na: 3\n")


def test_nested_aliases_that_expand_past_the_node_bound_are_refused_before_expansion():
    levels = ["l0: &l0 [" + ", ".join(["x"] * 10) + "]"]
    levels += [f"l{i}: &l{i} [" + ", ".join([f"*l{i - 1}"] * 10) + "]" for i in range(1, 9)]  # 10^9 nodes
    text = "\n".join(levels) + "\n"
    assert len(text) < 1000
    with pytest.raises(YamlLimitError, match=f"aliases expand to more than {MAX_YAML_NODES} nodes"):
        load_yaml_text(text)
    assert load_yaml_text("a: &a [1, 2]\nb: *a\n") == {"a": [1, 2], "b": [1, 2]}  # a small alias is fine


def test_read_yaml_names_the_file_and_what_it_is_in_one_line(tmp_path):
    with pytest.raises(ConfigError) as missing:
        read_yaml(tmp_path / "nope.yaml", "params file")
    assert str(missing.value) == f"{tmp_path / 'nope.yaml'}: cannot read params file (No such file or directory)"
    (tmp_path / "latin1.yaml").write_bytes("a: caf\xe9\n".encode("latin-1"))
    with pytest.raises(ConfigError, match=r"latin1\.yaml: robot file is not UTF-8 text$"):
        read_yaml(tmp_path / "latin1.yaml", "robot file")


def test_read_yaml_raises_the_callers_error_naming_the_place_it_asks_for(tmp_path):
    bag = tmp_path / "bag"
    bag.mkdir()
    (bag / "metadata.yaml").write_text("a: [1, 2\n", encoding="utf-8")
    with pytest.raises(RecordingError) as info:
        read_yaml(bag / "metadata.yaml", "metadata.yaml", error=RecordingError, where=bag)
    assert str(info.value).startswith(f"{bag}: metadata.yaml is not valid YAML (")
    assert "\n" not in str(info.value)
