"""Message types for decoding: rosbags typestores built from a recording's own definitions.

A recording normally embeds its message definitions (MCAP schemas, ROS 1 connection headers, rosbag2
``message_definitions``); those are the truth for that file. Standard types missing from a file (old
rosbag2 sqlite3 files store none, or truncated ones) come from a built-in store: ROS 2 Humble for CDR
data, ROS 1 Noetic (plus tf2_msgs/TFMessage, which rosbags' Noetic store lacks) for ROS 1 data.
All deserialisation is rosbags' own (``deserialize_cdr`` / ``deserialize_ros1``); passing a memoryview
keeps large arrays (image data) as views into the serialized buffer.

The built-in stores are loaded only when a recording lacks a type: importing rosbags' ROS 2 store (it
imports every older distribution's module in turn) costs about 0.2 s of every process's start-up, and a
recording that embeds its definitions (every MCAP armpipe or ROS 2 writes) never needs it.

rosbags generates the code of a type the first time it is used, all of it at once: thirteen functions per type
(CDR and ROS 1, both byte orders, serialisers, conversions), each compiled from Python source. Reading needs
one of them (CDR little-endian or ROS 1 deserialisation) and the sizes it asks of nested types. The stores
here (:class:`_LazyTypestore`) generate each function when it is first asked for, with rosbags' own
generators: the same functions, so the same messages, for about 25-50 ms less CPU in every process that reads
a recording (measured on the bench's 1 s MCAP: its six types).
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from functools import cache, lru_cache
from typing import Any

from rosbags.serde import SerdeError
from rosbags.typesys import Stores, TypesysError, get_types_from_idl, get_types_from_msg, get_typestore
from rosbags.typesys.base import Nodetype
from rosbags.typesys.msg import normalize_msgtype
from rosbags.typesys.store import Typestore

ROS1 = "ros1"
CDR = "cdr"

TF_MESSAGE = "tf2_msgs/msg/TFMessage"
TF_MESSAGE_MSG = "geometry_msgs/TransformStamped[] transforms\n"
HEADER = "std_msgs/msg/Header"

Decode = Callable[[bytes | memoryview], Any]


def _generators() -> dict[str, Callable[[Any, str], Any]] | None:
    """Per field of rosbags' ``Msgdef``, how to generate it from (lazy msgdef, typename) with rosbags' own
    generators (as ``Typestore.get_msgdef`` does); None when this rosbags' ``Msgdef`` has other fields (the
    stores are then rosbags' own, generating everything at once)."""
    import dataclasses

    from rosbags.interfaces import Msgdef
    from rosbags.serde import cdr, ros1

    def sized(generate: Callable[..., tuple[Any, int]], func: str, size: str) -> Callable[[Any, str], Any]:
        def make(msgdef: Any, typename: str) -> None:
            made, n = generate(msgdef.fields, msgdef.store)
            msgdef.__dict__[func], msgdef.__dict__[size] = made, n

        return make

    def one(field_name: str, generate: Callable[..., Any], *args: Any, named: bool = False, **kwargs: Any):
        def make(msgdef: Any, typename: str) -> None:
            head = (msgdef.fields, typename) if named else (msgdef.fields,)
            msgdef.__dict__[field_name] = generate(*head, msgdef.store, *args, **kwargs)

        return make

    table: dict[str, Callable[[Any, str], Any]] = {
        "size_cdr": sized(cdr.generate_getsize_cdr, "getsize_cdr", "size_cdr"),
        "getsize_cdr": sized(cdr.generate_getsize_cdr, "getsize_cdr", "size_cdr"),
        "serialize_cdr_le": one("serialize_cdr_le", cdr.generate_serialize_cdr, "le"),
        "serialize_cdr_be": one("serialize_cdr_be", cdr.generate_serialize_cdr, "be"),
        "deserialize_cdr_le": one("deserialize_cdr_le", cdr.generate_deserialize_cdr, "le"),
        "deserialize_cdr_be": one("deserialize_cdr_be", cdr.generate_deserialize_cdr, "be"),
        "size_ros1": sized(ros1.generate_getsize_ros1, "getsize_ros1", "size_ros1"),
        "getsize_ros1": sized(ros1.generate_getsize_ros1, "getsize_ros1", "size_ros1"),
        "serialize_ros1": one("serialize_ros1", ros1.generate_serialize_ros1),
        "deserialize_ros1": one("deserialize_ros1", ros1.generate_deserialize_ros1),
        "getsize_ros1_to_cdr": one("getsize_ros1_to_cdr", ros1.generate_ros1_to_cdr, named=True, copy=False),
        "ros1_to_cdr": one("ros1_to_cdr", ros1.generate_ros1_to_cdr, named=True, copy=True),
        "getsize_cdr_to_ros1": one("getsize_cdr_to_ros1", ros1.generate_cdr_to_ros1, named=True, copy=False),
        "cdr_to_ros1": one("cdr_to_ros1", ros1.generate_cdr_to_ros1, named=True, copy=True),
    }
    expected = {"name", "fields", "cls", *table}
    return table if {f.name for f in dataclasses.fields(Msgdef)} == expected else None


_GENERATE = _generators()


class _LazyMsgdef:
    """rosbags' ``Msgdef`` of one type (the same attributes), each generated function made on first access."""

    def __init__(self, store: Typestore, typename: str) -> None:
        from rosbags.typesys.base import normalize_fieldname

        self.name = typename
        self.fields = [(normalize_fieldname(name), desc) for name, desc in store.fielddefs[typename][1]]
        self.cls = store.types[typename]
        self.store = store

    def __getattr__(self, attr: str) -> Any:  # only for attributes not made yet
        make = (_GENERATE or {}).get(attr)
        if make is None:
            raise AttributeError(attr)
        make(self, self.name)
        return self.__dict__[attr]


class _LazyTypestore(Typestore):
    """A rosbags ``Typestore`` whose message definitions generate their code lazily (see the module's
    docstring); everything else is rosbags'."""

    def get_msgdef(self, typename: str) -> Any:
        msgdef = self.cache.get(typename)
        if msgdef is None:
            msgdef = self.cache[typename] = _LazyMsgdef(self, typename)
        return msgdef


def _lazy(store: Typestore) -> Typestore:
    """``store`` (a fresh one, nothing generated yet) with lazy code generation, where this rosbags allows it."""
    if _GENERATE is not None and type(store) is Typestore and not store.cache:
        store.__class__ = _LazyTypestore
    return store


@cache
def builtin_typestore(serialization: str) -> Typestore:
    """The fallback store for ``serialization`` ('cdr' or 'ros1'); built once per process."""
    if serialization == ROS1:
        store = _lazy(get_typestore(Stores.ROS1_NOETIC))
        store.register(get_types_from_msg(TF_MESSAGE_MSG, TF_MESSAGE))
        return store
    return _lazy(get_typestore(Stores.ROS2_HUMBLE))


def normalized_msgtype(msgtype: str) -> str:
    """'sensor_msgs/Image' (ROS 1) -> 'sensor_msgs/msg/Image'; ROS 2 names are returned as they are."""
    return normalize_msgtype(msgtype) if msgtype.count("/") == 1 else msgtype


@dataclass(frozen=True)
class Definition:
    """A message definition as a recording stores it."""

    msgtype: str  # normalised
    text: str
    fmt: str  # "msg", "idl" or "" (none stored)


def _parse(definition: Definition) -> dict[str, Any]:
    """The types a definition declares; a fresh dict over a cached parse (rosbags' parser takes ~20 ms
    for a long .msg text, and a batch opens the same few definitions in every recording)."""
    return dict(_parsed(definition))


@cache
def _parsed(definition: Definition) -> dict[str, Any]:
    if definition.fmt == "idl":
        sep = "=" * 80 + "\n"
        types: dict[str, Any] = {}
        if definition.text.startswith(f"{sep}IDL: "):
            for block in definition.text.split(sep)[1:]:
                types.update(get_types_from_idl(block.split("\n", 1)[1]))
        else:
            types.update(get_types_from_idl(definition.text))
        return types
    return dict(get_types_from_msg(definition.text, definition.msgtype))


def _names_used(store: Typestore, msgtype: str, seen: set[str]) -> None:
    """Collect ``msgtype`` and every type it refers to (KeyError when one is missing)."""
    if msgtype in seen:
        return
    seen.add(msgtype)
    _, fields = store.fielddefs[msgtype]
    for _, desc in fields:
        node = desc
        while node[0] in (Nodetype.ARRAY, Nodetype.SEQUENCE):
            node = node[1][0]
        if node[0] == Nodetype.NAME:
            _names_used(store, node[1], seen)


_STORE_LOCK = threading.Lock()


@lru_cache(maxsize=16)
def _embedded_store(serialization: str, definitions: tuple[Definition, ...]) -> tuple[Typestore, tuple[str, ...]]:
    """A typestore of ``definitions`` and the problems met parsing them. Cached: the recordings of one
    lab embed the same definitions, and a store compiles each type's deserialiser once (rosbags generates
    its code on first use: ~5-50 ms per type), so every further recording decodes at once. The store only
    grows by standard types that ``MessageTypes._complete`` adds from the built-in store, the same for
    every recording that shares it."""
    del serialization  # part of the key: the same text is a different type in ROS 1 and ROS 2 data
    store = _lazy(get_typestore(Stores.EMPTY))
    problems: list[str] = []
    for definition in definitions:
        if not definition.fmt or not definition.text.strip() or definition.msgtype in store.types:
            continue
        try:
            types = _parse(definition)
            fresh = {name: typ for name, typ in types.items() if name not in store.fielddefs}
            store.register(fresh)
        except (TypesysError, ValueError, KeyError, IndexError) as err:
            first = str(err).splitlines()[0] if str(err) else type(err).__name__
            problems.append(f"message definition of {definition.msgtype} cannot be parsed ({first})")
    return store, tuple(problems)


class MessageTypes:
    """Decoders for the message types of one recording (one serialization: all CDR or all ROS 1)."""

    def __init__(self, serialization: str, definitions: Iterable[Definition]) -> None:
        self.serialization = serialization
        self.embedded, problems = _embedded_store(serialization, tuple(definitions))
        self.problems: list[str] = list(problems)
        self._decoders: dict[str, Decode | None] = {}

    @property
    def fallback(self) -> Typestore:
        """The built-in store, loaded on first use (see the module's docstring)."""
        return builtin_typestore(self.serialization)

    def _store_for(self, msgtype: str) -> Typestore | None:
        """The embedded store when it defines ``msgtype`` (dependencies it lacks are filled in from the
        built-in store), else the built-in store when it knows the type, else None."""
        if msgtype in self.embedded.fielddefs and self._complete(msgtype):
            return self.embedded
        if msgtype in self.fallback.fielddefs:
            return self.fallback
        return None

    def _complete(self, msgtype: str) -> bool:
        with _STORE_LOCK:  # the embedded store may be shared with other recordings (``_embedded_store``)
            return self._complete_locked(msgtype)

    def _complete_locked(self, msgtype: str) -> bool:
        while True:
            try:
                _names_used(self.embedded, msgtype, set())
                return True
            except KeyError as err:
                missing = err.args[0]
                if missing not in self.fallback.fielddefs:
                    return False
                try:
                    self.embedded.register({missing: self.fallback.fielddefs[missing]})
                except TypesysError:
                    return False

    def decoder(self, msgtype: str) -> Decode | None:
        """A function raw bytes -> message object for ``msgtype``, or None when the type is unknown."""
        if msgtype in self._decoders:
            return self._decoders[msgtype]
        store = self._store_for(msgtype)
        decode: Decode | None = None
        if store is not None:
            decode = self._make_decoder(store, msgtype)
        self._decoders[msgtype] = decode
        return decode

    def _make_decoder(self, store: Typestore, msgtype: str) -> Decode:
        deserialize = store.deserialize_ros1 if self.serialization == ROS1 else store.deserialize_cdr
        embedded = store is self.embedded
        alternative: Typestore | None = None

        def decode(raw: bytes | memoryview) -> Any:
            nonlocal deserialize, alternative, embedded
            view = raw if isinstance(raw, memoryview) else memoryview(raw)
            try:
                return deserialize(view, msgtype)
            except SerdeError:
                # An embedded definition that does not match the data (seen in old rosbag2 files): try the
                # standard definition once and keep it if it works (the built-in store is loaded only now).
                if embedded and msgtype in self.fallback.types:
                    alternative = self.fallback
                embedded = False
                if alternative is None:
                    raise
                other = alternative.deserialize_ros1 if self.serialization == ROS1 else alternative.deserialize_cdr
                message = other(view, msgtype)
                deserialize, alternative = other, None
                return message

        return decode

    def has_header(self, msgtype: str) -> bool:
        """Whether ``msgtype`` starts with a std_msgs/Header field named ``header``."""
        store = self._store_for(msgtype)
        if store is None:
            return False
        fields = store.fielddefs[msgtype][1]
        return bool(fields) and fields[0][0] == "header" and fields[0][1] == (Nodetype.NAME, HEADER)
