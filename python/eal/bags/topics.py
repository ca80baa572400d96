"""Reading a bag with ``rosbags``: opening it (ROS 1 file or ROS 2 folder), the topics it
holds, choosing one (or listing them all when the choice is not clear), and its messages
deserialised in time order."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from pathlib import Path

from eal.bags.options import BagImportError

__all__ = ["bag_topics", "listing", "messages", "open_reader", "pick_topic", "reader_errors"]


def open_reader(bag: Path):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    if not bag.exists():
        raise BagImportError(f"import-bag: {str(bag)!r} does not exist")
    if bag.is_symlink():
        raise BagImportError(f"import-bag: {str(bag)!r} is a symbolic link; give the bag itself")
    return AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE))


def reader_errors() -> tuple[type[BaseException], ...]:
    """The exceptions a damaged bag raises inside rosbags (and its storage libraries)."""
    import struct

    from rosbags.highlevel import AnyReaderError
    from rosbags.rosbag1 import ReaderError as Reader1Error
    from rosbags.rosbag2 import ReaderError as Reader2Error
    from rosbags.serde import SerdeError

    errors: list[type[BaseException]] = [AnyReaderError, Reader1Error, Reader2Error,
                                         SerdeError, struct.error, EOFError, OSError,
                                         KeyError, IndexError, UnicodeDecodeError]
    try:
        import apsw

        errors.append(apsw.Error)
    except ImportError:
        pass
    import sqlite3

    errors.append(sqlite3.Error)
    return tuple(errors)


def bag_topics(bag: str | Path) -> dict[str, tuple[str, int]]:
    """``{topic: (message type, message count)}`` of a bag (ROS 1 file or ROS 2 folder)."""
    bag = Path(bag)
    try:
        with open_reader(bag) as reader:
            return {c.topic: (c.msgtype, int(c.msgcount)) for c in reader.connections}
    except BagImportError:
        raise
    except reader_errors() as err:
        raise BagImportError(f"import-bag: {str(bag)!r} cannot be read as a ROS bag "
                             f"({type(err).__name__}: {err})") from err


def listing(topics: dict[str, tuple[str, int]]) -> str:
    return "; the bag holds " + (", ".join(f"{t} ({m}, {n} messages)"
                                           for t, (m, n) in sorted(topics.items()))
                                 or "no topics")


def pick_topic(topics: dict[str, tuple[str, int]], wanted: str | None, types: Sequence[str],
          what: str, flag: str, required: bool = True, exclude: Sequence[str] = ()) -> str | None:
    """The topic named by ``wanted`` (checked against ``types``), or the bag's only one."""
    if wanted is not None:
        if wanted not in topics:
            raise BagImportError(f"import-bag: {what} topic {wanted!r} is not in the bag"
                                 + listing(topics))
        if topics[wanted][0] not in types:
            raise BagImportError(f"import-bag: {wanted!r} holds {topics[wanted][0]}, not "
                                 f"{' or '.join(types)}" + listing(topics))
        return wanted
    found = sorted(t for t, (m, _) in topics.items() if m in types and t not in exclude)
    if len(found) == 1:
        return found[0]
    if not found and not required:
        return None
    reason = "no" if not found else f"{len(found)} ({found})"
    raise BagImportError(f"import-bag: the bag has {reason} {what} topics; name one with "
                         f"{flag}" + listing(topics))


def messages(reader, topics: Sequence[str]) -> Iterator[tuple[str, str, int, object]]:
    connections = [c for c in reader.connections if c.topic in topics]
    for connection, t_ns, raw in reader.messages(connections=connections):
        yield connection.topic, connection.msgtype, int(t_ns), \
            reader.deserialize(raw, connection.msgtype)
