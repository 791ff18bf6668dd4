"""Every whole message of a truncated MCAP file: what a crashed or killed recorder leaves.

rosbags' MCAP reader starts from the summary at the end of the file; a recorder that died mid-write
never wrote it, and the whole bag is refused ("File end magic is invalid"). The records themselves are
self-delimiting (opcode, uint64 length, body: the MCAP specification), so this reads them from the start
instead: schemas, channels and messages, also those inside chunks (uncompressed, or zstd / lz4 when the
module for it is installed), and inside the cut chunk up to its last whole record; it stops at the first
record the cut truncated. :class:`RecoveredReader` offers what rtm3d_ros.bags reads of a rosbags Reader
(``connections``, ``messages()``, ``path``, ``close()``).
"""
from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, Iterable, Iterator, List, Optional, Tuple

from rosbags.interfaces import Connection, ConnectionExtRosbag2, MessageDefinition, MessageDefinitionFormat

__all__ = ["RecoveredReader", "recover_mcap"]

MAGIC = b"\x89MCAP0\r\n"
_SCHEMA, _CHANNEL, _MESSAGE, _CHUNK, _FOOTER, _DATA_END = 0x03, 0x04, 0x05, 0x06, 0x02, 0x0F


def _string(body: bytes, pos: int) -> Tuple[str, int]:
    (n,) = struct.unpack_from("<I", body, pos)
    return body[pos + 4: pos + 4 + n].decode("utf-8"), pos + 4 + n


def _bytes(body: bytes, pos: int) -> Tuple[bytes, int]:
    (n,) = struct.unpack_from("<I", body, pos)
    return body[pos + 4: pos + 4 + n], pos + 4 + n


def _decompress(kind: str, data: bytes, size: int) -> Optional[bytes]:
    if kind == "":
        return data
    try:
        if kind == "zstd":
            import zstandard

            return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
        if kind == "lz4":
            import lz4.frame

            return lz4.frame.decompress(data)
    except Exception:  # noqa: BLE001 -- a cut compressed chunk cannot be read: stop there
        return None
    return None


@dataclass
class _Recovery:
    schemas: Dict[int, Tuple[str, str]] = field(default_factory=dict)  # id -> (name, definition text)
    channels: Dict[int, Tuple[str, int]] = field(default_factory=dict)  # id -> (topic, schema id)
    messages: List[Tuple[int, int, bytes]] = field(default_factory=list)  # (channel id, log time, data)
    complete: bool = False  # the data section ended normally (not truncated)
    skipped_chunks: int = 0  # compressed chunks no installed module could open

    def records(self, data: bytes, pos: int, end: int, nested: bool) -> int:
        """Read records of ``data[pos:end]``; returns where the last whole one ended."""
        while pos + 9 <= end:
            op = data[pos]
            (length,) = struct.unpack_from("<Q", data, pos + 1)
            body_end = pos + 9 + length
            if op == _CHUNK and not nested and body_end > end:  # the cut chunk: its whole inner records
                self._chunk(data[pos + 9: end], cut=True)
                return pos
            if body_end > end:
                return pos
            body = data[pos + 9: body_end]
            if op == _SCHEMA:
                (sid,) = struct.unpack_from("<H", body, 0)
                name, p = _string(body, 2)
                _, p = _string(body, p)  # encoding
                text, _ = _bytes(body, p)
                self.schemas[sid] = (name, text.decode("utf-8", "replace"))
            elif op == _CHANNEL:
                cid, sid = struct.unpack_from("<HH", body, 0)
                topic, _ = _string(body, 4)
                self.channels[cid] = (topic, sid)
            elif op == _MESSAGE:
                cid, _, log_time = struct.unpack_from("<HIQ", body, 0)
                self.messages.append((cid, log_time, bytes(body[22:])))
            elif op == _CHUNK:
                self._chunk(body, cut=False)
            elif op in (_DATA_END, _FOOTER) and not nested:
                self.complete = True
                return body_end
            pos = body_end
        return pos

    def _chunk(self, body: bytes, cut: bool) -> None:
        if len(body) < 32:
            return
        (size,) = struct.unpack_from("<Q", body, 16)
        kind, p = _string(body, 28)
        if p + 8 > len(body):
            return
        (n,) = struct.unpack_from("<Q", body, p)
        records = body[p + 8: p + 8 + n]
        if kind != "" and cut:
            return  # a cut compressed stream: nothing whole to read
        inner = _decompress(kind, records, size)
        if inner is None:
            self.skipped_chunks += 1
            return
        self.records(inner, 0, len(inner), nested=True)


def recover_mcap(path: Path) -> _Recovery:
    data = Path(path).read_bytes()
    if not data.startswith(MAGIC):
        raise ValueError(f"{path}: not an MCAP file (no MCAP magic)")
    rec = _Recovery()
    rec.records(data, len(MAGIC), len(data), nested=False)
    return rec


class RecoveredReader:
    """The messages of truncated MCAP files of one bag, as a rosbags Reader would give them."""

    def __init__(self, path: Path, files: Iterable[Path]) -> None:
        self.path = Path(path)
        self.connections: List[Connection] = []
        self._messages: List[Tuple[Connection, int, bytes]] = []
        self.truncated: List[str] = []
        by_topic: Dict[Tuple[str, str], Connection] = {}
        for file in files:
            rec = recover_mcap(file)
            if not rec.complete:
                self.truncated.append(file.name)
            for cid, log_time, raw in rec.messages:
                topic, sid = rec.channels.get(cid, ("", 0))
                name, text = rec.schemas.get(sid, ("", ""))
                if not topic or not name:
                    continue
                key = (topic, name)
                conn = by_topic.get(key)
                if conn is None:
                    conn = Connection(len(by_topic) + 1, topic, name,
                                      MessageDefinition(MessageDefinitionFormat.MSG if text
                                                        else MessageDefinitionFormat.NONE, text),
                                      "", 0, ConnectionExtRosbag2("cdr", []), self)
                    by_topic[key] = conn
                self._messages.append((conn, log_time, raw))
        counts: Dict[int, int] = {}
        for conn, _, _ in self._messages:
            counts[conn.id] = counts.get(conn.id, 0) + 1
        self.connections = [Connection(c.id, c.topic, c.msgtype, c.msgdef, c.digest, counts.get(c.id, 0), c.ext, self)
                            for c in by_topic.values()]
        ids = {c.id: c for c in self.connections}
        self._messages = sorted(((ids[c.id], t, raw) for c, t, raw in self._messages), key=lambda m: m[1])

    def messages(self, connections: Optional[Iterable[Connection]] = None) -> Iterator[Tuple[Connection, int, bytes]]:
        wanted = None if connections is None else {c.id for c in connections}
        for conn, t, raw in self._messages:
            if wanted is None or conn.id in wanted:
                yield conn, t, raw

    def close(self) -> None:
        self._messages = []
