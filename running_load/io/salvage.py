"""Read what a damaged bag still holds: record iteration that stops cleanly where the damage starts.

rosbags' ``AnyReader`` needs an intact bag: an MCAP file whose recorder died (a flat battery) has no
summary and no footer, and rosbags refuses to open it ("File end magic is invalid"). The MCAP
format is a plain sequence of records, so the ``mcap`` library's :class:`StreamReader` can read every
complete chunk before the cut; this module wraps it in the small interface the offline tool uses
(``connections`` and ``messages``). A truncated SQLite bag has no such structure (SQLite reports the
whole file malformed) and is not salvaged.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader

from running_load.io.bags import BagError


@dataclass(frozen=True)
class SalvagedConnection:
    """A channel of a salvaged MCAP file (the fields of a rosbags connection the tool reads)."""

    id: int
    topic: str
    msgtype: str
    msgcount: int


class BagReadError(BagError):
    """The bag's records could not be read past some point (damaged or truncated data)."""


def guarded(messages: Iterator[Any], bag: Path, size: Callable[[Any], int] = lambda item: 1) -> Iterator[Any]:
    """Yield from a reader's message iterator, turning its failures into :class:`BagReadError`.

    Only the reader's own ``next()`` is guarded: damaged bytes make rosbags and the compression
    libraries raise many types (``struct.error``, ``KeyError``, ``zstd.ZstdError`` ...), and none
    of them should look like a bug of the caller, nor hide one. ``size``: the messages an item
    holds (the error counts messages).
    """
    count = 0
    while True:
        try:
            item = next(messages)
        except StopIteration:
            return
        except Exception as exc:  # see the docstring: the reader's failure types are open-ended
            raise BagReadError(f"cannot read bag {bag} after {count} messages: {type(exc).__name__}: {exc}") from exc
        count += size(item)
        yield item


def _records(path: Path) -> Iterator[Any]:
    with open(path, "rb") as fh:
        try:
            yield from StreamReader(fh, skip_magic=False).records
        except Exception:  # the cut: a record that ends early; everything before it was yielded
            return


class SalvagedMcap:
    """The complete records of the MCAP files of a bag folder, in file order.

    The files are read twice: once here for the channels (the topic must be chosen before the
    first message is handled, and a channel may be declared after other channels' messages),
    once by :meth:`messages`.

    Attributes:
        connections: channels seen before the damage, with their complete message counts.

    Raises:
        BagError: the folder holds no MCAP file.
    """

    def __init__(self, bag: Path) -> None:
        files = sorted(bag.glob("*.mcap")) if bag.is_dir() else [bag]
        if not files:
            raise BagError(f"cannot read bag {bag}: no MCAP file to salvage")
        self._files = files
        schemas: dict[int, str] = {}
        channels: dict[int, tuple[str, int]] = {}
        counts: dict[int, int] = {}
        for f in files:
            for rec in _records(f):
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec.name
                elif isinstance(rec, Channel):
                    channels[rec.id] = (rec.topic, rec.schema_id)
                elif isinstance(rec, Message):
                    counts[rec.channel_id] = counts.get(rec.channel_id, 0) + 1
        self.connections = [
            SalvagedConnection(cid, topic, schemas.get(sid, ""), counts.get(cid, 0))
            for cid, (topic, sid) in sorted(channels.items())
        ]

    def messages(self, connections: list[SalvagedConnection]) -> Iterator[tuple[SalvagedConnection, int, bytes]]:
        """``(connection, log time ns, raw CDR)`` of the wanted channels, in file order."""
        wanted = {c.id: c for c in connections}
        for f in self._files:
            for rec in _records(f):
                if isinstance(rec, Message) and rec.channel_id in wanted:
                    yield wanted[rec.channel_id], rec.log_time, rec.data


__all__ = ["BagReadError", "SalvagedConnection", "SalvagedMcap", "guarded"]
