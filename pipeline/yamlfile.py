"""Reading a user's YAML file (params, robot) with one-line errors that name the file."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from pipeline.errors import ConfigError


def read_yaml(path: str | Path, what: str) -> Any:
    """Parsed YAML of ``path``; ConfigError naming the file and ``what`` it should be when unreadable."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as err:
        raise ConfigError(f"cannot read {what} file ({err.strerror or err})", path=path) from err
    try:
        return load_yaml_text(text)
    except yaml.YAMLError as err:
        raise ConfigError(f"{what} file is not valid YAML ({str(err).splitlines()[0]})", path=path) from err


def load_yaml_text(text: str) -> Any:
    """``yaml.safe_load`` through libyaml when it is built (about 8x faster); a text libyaml refuses is parsed
    again by PyYAML's own parser, so a bad file's message is PyYAML's, whichever parser is installed."""
    fast = getattr(yaml, "CSafeLoader", None)
    if fast is not None:
        try:
            return yaml.load(text, Loader=fast)
        except yaml.YAMLError:
            pass
    return yaml.safe_load(text)
