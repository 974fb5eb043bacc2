"""Reading a user's YAML file (params, robot, a rosbag2 metadata.yaml) with one-line errors that name the file.

Every YAML armpipe reads may come from anyone, so what it may expand to is bounded before anything walks it:
the file's size (:data:`MAX_YAML_BYTES`), the nodes its aliases expand to (:data:`MAX_YAML_NODES`: a "billion
laughs" of nested aliases is a few kB that expand to billions of nodes), recursive aliases and nesting depth.
A mapping that names one key twice is refused (naming the key and both lines): YAML keeps the last silently.
Messages quote at most :data:`MAX_QUOTED` characters of anything taken from the file.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import yaml
from yaml.nodes import MappingNode, Node, SequenceNode

from pipeline.errors import ConfigError, PipelineError
from pipeline.textsafe import safe_text

MAX_YAML_BYTES = 8 * 1024 * 1024  # a params, robot or metadata.yaml file is kilobytes; 8 MiB is far past any
MAX_YAML_NODES = 1_000_000  # nodes once every alias is expanded (a large rosbag2 metadata.yaml: ~10^4)
MAX_YAML_DEPTH = 200  # nested collections
MAX_QUOTED = 80  # characters of a file's own text in a message

_MERGE_TAG = "tag:yaml.org,2002:merge"


class YamlLimitError(yaml.YAMLError):
    """The YAML would expand past a bound, or names a key twice: refused before it is used."""


def short(value: object, limit: int = MAX_QUOTED) -> str:
    """``value`` as printable text of at most ``limit`` characters (cut with an ellipsis)."""
    text = safe_text(value)
    return text if len(text) <= limit else text[: limit - 1] + "…"


def yaml_reason(err: yaml.YAMLError) -> str:
    """The first line of a YAML error, bounded: the problem, never a whole value from the file."""
    if isinstance(err, yaml.MarkedYAMLError) and err.problem:
        reason = err.problem
        if err.problem_mark is not None:
            reason += f" at line {err.problem_mark.line + 1}"
    else:
        lines = str(err).splitlines()
        reason = lines[0] if lines else type(err).__name__
    return short(reason, 200)


def read_yaml(
    path: str | Path, what: str, *, error: type[PipelineError] = ConfigError, where: str | Path | None = None
) -> Any:
    """Parsed YAML of ``path``; when it cannot be read, ``error`` naming ``where`` (default: the file) and
    ``what`` the file is ("params file", "metadata.yaml")."""
    path = Path(path)
    where = path if where is None else where
    try:
        return load_yaml_file(path)
    except OSError as err:
        raise error(f"cannot read {what} ({err.strerror or err})", path=where) from err
    except UnicodeDecodeError:
        raise error(f"{what} is not UTF-8 text", path=where) from None
    except yaml.YAMLError as err:
        raise error(f"{what} is not valid YAML ({yaml_reason(err)})", path=where) from None


def load_yaml_file(path: str | Path) -> Any:
    """:func:`load_yaml_text` of a file no larger than :data:`MAX_YAML_BYTES`. OSError, UnicodeDecodeError or
    yaml.YAMLError (:class:`YamlLimitError` for a bound) as reading or parsing fails."""
    path = Path(path)
    with path.open("rb") as handle:
        data = handle.read(MAX_YAML_BYTES + 1)
    if len(data) > MAX_YAML_BYTES:
        raise YamlLimitError(f"larger than {MAX_YAML_BYTES // (1024 * 1024)} MiB")
    return load_yaml_text(data.decode("utf-8"))


def _checked_constructor(base: type) -> type:
    class Loader(base):  # type: ignore[misc, valid-type]
        def construct_mapping(self, node: Node, deep: bool = False) -> Any:
            if isinstance(node, MappingNode):
                seen: dict[Any, int] = {}
                for key_node, _ in node.value:
                    if key_node.tag == _MERGE_TAG or isinstance(key_node, (MappingNode, SequenceNode)):
                        continue
                    key = self.construct_object(key_node)
                    line = key_node.start_mark.line + 1
                    try:
                        first = seen.get(key)
                        seen.setdefault(key, line)
                    except TypeError:
                        continue  # an unhashable key: the constructor's own error says so
                    if first is not None:
                        raise YamlLimitError(f"duplicate key {short(key)!r} at lines {first} and {line}")
            return super().construct_mapping(node, deep=deep)

    return Loader


_SafeLoader = _checked_constructor(yaml.SafeLoader)
_FastLoader = _checked_constructor(yaml.CSafeLoader) if hasattr(yaml, "CSafeLoader") else None

# Exponent floats that YAML 1.2 (and JSON, DVC's ruamel, yaml-cpp) read as numbers but PyYAML's YAML 1.1
# resolver leaves as strings: no dot (1e-1, 25e-3) or an unsigned exponent (2.5e3). PyYAML's own float forms
# still resolve first; this only adds what it lacks.
_YAML12_EXPONENT_FLOAT = re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$")
for _loader in (_SafeLoader, _FastLoader):
    if _loader is not None:
        _loader.add_implicit_resolver("tag:yaml.org,2002:float", _YAML12_EXPONENT_FLOAT, list("-+0123456789."))


def _check_expansion(root: Node | None) -> None:
    """Refuse a node graph whose aliases expand past MAX_YAML_NODES, that refers to itself, or nests deeper
    than MAX_YAML_DEPTH (walked without recursion, each distinct node once)."""
    if root is None:
        return
    sizes: dict[int, int] = {}
    open_nodes: set[int] = set()
    stack: list[tuple[Node, int, bool]] = [(root, 1, False)]
    while stack:
        node, depth, done = stack.pop()
        key = id(node)
        if not isinstance(node, (MappingNode, SequenceNode)):
            sizes[key] = 1
            continue
        if done:
            open_nodes.discard(key)
            children = [n for pair in node.value for n in pair] if isinstance(node, MappingNode) else node.value
            total = 1 + sum(sizes[id(c)] for c in children)
            if total > MAX_YAML_NODES:
                raise YamlLimitError(
                    f"aliases expand to more than {MAX_YAML_NODES} nodes (line {node.start_mark.line + 1})"
                )
            sizes[key] = total
            continue
        if key in sizes:
            continue
        if key in open_nodes:
            raise YamlLimitError(f"an alias refers to its own node (line {node.start_mark.line + 1})")
        if depth > MAX_YAML_DEPTH:
            raise YamlLimitError(f"nested deeper than {MAX_YAML_DEPTH} levels (line {node.start_mark.line + 1})")
        open_nodes.add(key)
        stack.append((node, depth, True))
        children = [n for pair in node.value for n in pair] if isinstance(node, MappingNode) else node.value
        for child in children:
            if id(child) in open_nodes:
                raise YamlLimitError(f"an alias refers to its own node (line {child.start_mark.line + 1})")
            if id(child) not in sizes:
                stack.append((child, depth + 1, False))


def _load(loader_class: type, text: str) -> Any:
    loader = loader_class(text)
    try:
        node = loader.get_single_node()
        _check_expansion(node)
        return None if node is None else loader.construct_document(node)
    finally:
        loader.dispose()


def load_yaml_text(text: str) -> Any:
    """Bounded, duplicate-refusing ``yaml.safe_load`` through libyaml when it is built (about 8x faster); a
    text libyaml refuses is parsed again by PyYAML's own parser, so a bad file's message is PyYAML's,
    whichever parser is installed."""
    try:
        if _FastLoader is not None:
            try:
                return _load(_FastLoader, text)
            except YamlLimitError:
                raise
            except yaml.YAMLError:
                pass
        return _load(_SafeLoader, text)
    except RecursionError:
        raise YamlLimitError(f"nested deeper than {MAX_YAML_DEPTH} levels") from None
