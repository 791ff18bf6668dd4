"""rosbag2 bags without ``ros2 bag``: rosbags handles the container, rclpy the messages.

Division of labour (why this shape):

* ``rosbags`` (pure Python) reads and writes the rosbag2 *container* -- the bag folder with its
  ``metadata.yaml`` and one sqlite3 (``.db3``) or MCAP storage file -- exactly like ``ros2 bag``
  lays it out, so bags made here open in ``ros2 bag info/play`` and rviz/Foxglove, and bags
  recorded on a robot open here.
* Messages stay **raw CDR** in the container. We (de)serialise them with
  ``rclpy.serialization`` and the real generated message classes, so the bytes in a bag are the
  bytes rclpy would put on the wire -- no second, hand-written conversion between rclpy message
  objects and rosbags dataclasses to keep in step with every message definition.
* rosbags' *typestore* is used only for what a writer must store next to each topic: the message
  definition text and its RIHS01 type hash. It knows the Jazzy core types; ``vision_msgs`` is
  registered from its ``.msg`` files (:func:`typestore`).

Timestamps are integer nanoseconds everywhere (bag log time, as rosbag2 stores them).
"""
from __future__ import annotations

import contextlib
import functools
import importlib
import logging
import shutil
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, Iterable, Iterator, List, Optional, Sequence, Tuple, Union

import yaml
from rosbags.interfaces import (Connection, ConnectionExtRosbag2, MessageDefinitionFormat, Qos, QosDurability,
                                QosHistory, QosLiveliness, QosReliability, QosTime)
from rosbags.rosbag2 import Reader, ReaderError, StoragePlugin, Writer, WriterError
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from rtm3d_core.cli.signals import deferred

__all__ = [
    "BagError", "BagMessage", "BagTopic", "BagWriter", "DEFAULT_QOS", "KITTI_IDS_KEY", "KITTI_SEQUENCE_FRAMES_KEY",
    "KITTI_SEQUENCE_KEY", "STORAGES", "bag_custom_data",
    "bag_storage",
    "deserialize", "list_topics", "message_class", "ns_to_stamp", "open_bag", "read_messages", "remove_bag",
    "rtm3d_msgs_definition_dir", "serialize", "stamp_to_ns", "topics_of_type", "typestore",
    "vision_msgs_definition_dir",
]

#: Storage plugins ``ros2 bag`` ships with in Jazzy (``-s sqlite3|mcap``), in its spelling.
STORAGES: Tuple[str, ...] = ("sqlite3", "mcap")
_PLUGINS = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}
# Jazzy's rosbag2 (0.26) writes and reads metadata version 9 (QoS profiles as a YAML list).
_BAG_VERSION = 9
# Bag metadata key (custom_data) under which rtm3d-make-bag records the KITTI frame id of each image,
# so rtm3d-replay --kitti-out can name its prediction files after the frames.
KITTI_IDS_KEY = "rtm3d.kitti_frame_ids"
# A bag of one drive of a KITTI tracking folder (rtm3d-make-bag --sequence): the sequence's name (SSSS)
# and each image's frame number in it (NNNNNN), for rtm3d-replay's tracking result files.
KITTI_SEQUENCE_KEY = "rtm3d.kitti_sequence"
KITTI_SEQUENCE_FRAMES_KEY = "rtm3d.kitti_sequence_frames"
_REPO = Path(__file__).resolve().parents[1]


class BagError(Exception):
    """A bag that cannot be read or written; ``str()`` is one line naming the path and the problem."""

    def __init__(self, path: Union[str, Path], problem: str) -> None:
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{path}: {problem}")


# ------------------------------------------------------------------------------ types
def _msg_definition_dir(package: str) -> Optional[Path]:
    """Folder of ``package/msg/*.msg``: the copy in this repository's interfaces/, else a ROS install's
    share (an installed package without the repository around it)."""
    folder = _REPO / "interfaces" / package / "msg"
    if any(folder.glob("*.msg")):
        return folder
    try:
        from ament_index_python.packages import get_package_share_directory

        folder = Path(get_package_share_directory(package)) / "msg"
    except Exception:  # noqa: BLE001 -- no ament index (no AMENT_PREFIX_PATH) or no such package in it
        return None
    return folder if any(folder.glob("*.msg")) else None


def vision_msgs_definition_dir() -> Optional[Path]:
    """Folder of ``vision_msgs/msg/*.msg``."""
    return _msg_definition_dir("vision_msgs")


def rtm3d_msgs_definition_dir() -> Optional[Path]:
    """Folder of ``rtm3d_msgs/msg/*.msg`` (the tracks with velocities)."""
    return _msg_definition_dir("rtm3d_msgs")


@functools.lru_cache(maxsize=1)
def typestore() -> Typestore:
    """rosbags' Jazzy typestore plus ``vision_msgs`` and ``rtm3d_msgs`` (built once; registering parses
    ~18 files). vision_msgs first: rtm3d_msgs is made of its types."""
    store = get_typestore(Stores.ROS2_JAZZY)
    for package, folder in (("vision_msgs", vision_msgs_definition_dir()), ("rtm3d_msgs", rtm3d_msgs_definition_dir())):
        if folder is None:
            continue
        types: Dict[str, object] = {}
        for path in sorted(folder.glob("*.msg")):
            types.update(get_types_from_msg(path.read_text(), f"{package}/msg/{path.stem}"))
        store.register(types)
    return store


def message_class(msgtype: str) -> type:
    """The rclpy message class of ``pkg/msg/Name`` (also accepts ROS 1 style ``pkg/Name``).

    Raises :class:`LookupError` (message names the type) when the package is not installed.
    """
    parts = msgtype.split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3 or not all(parts):
        raise LookupError(f"not a ROS 2 message type name: {msgtype!r}")
    pkg, kind, name = parts
    try:
        return getattr(importlib.import_module(f"{pkg}.{kind}"), name)
    except (ImportError, AttributeError):
        raise LookupError(f"message type {msgtype} is not installed (no Python module {pkg}.{kind}.{name})") from None


def serialize(msg: object) -> bytes:
    """CDR bytes of an rclpy message, as rclpy publishes them and rosbag2 stores them."""
    from rclpy.serialization import serialize_message

    return serialize_message(msg)


def deserialize(data: Union[bytes, memoryview], msgtype: Union[str, type]) -> object:
    """An rclpy message object from CDR bytes (``msgtype`` a type name or the class)."""
    from rclpy.serialization import deserialize_message

    cls = message_class(msgtype) if isinstance(msgtype, str) else msgtype
    return deserialize_message(bytes(data), cls)


def stamp_to_ns(stamp: object) -> int:
    """``builtin_interfaces/Time`` -> integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)  # type: ignore[attr-defined]


def ns_to_stamp(ns: int) -> object:
    """Integer nanoseconds -> ``builtin_interfaces/Time``."""
    from builtin_interfaces.msg import Time

    sec, nanosec = divmod(int(ns), 1_000_000_000)
    return Time(sec=sec, nanosec=nanosec)


# ------------------------------------------------------------------------------ reading
@dataclass(frozen=True)
class BagTopic:
    """One topic of a bag as ``ros2 bag info`` lists it."""

    name: str
    msgtype: str
    count: int
    qos: Tuple[Qos, ...] = ()
    #: definition text and RIHS01 hash as stored in the bag ("" when the bag has none, e.g. old bags)
    msgdef: str = ""
    digest: str = ""

    def describe(self) -> str:
        return f"{self.name} [{self.msgtype}] ({self.count} messages)"


@dataclass(frozen=True)
class BagMessage:
    """One stored message: topic, type, log time (ns) and the raw CDR bytes."""

    topic: str
    msgtype: str
    log_time: int
    data: bytes


def bag_storage(path: Union[str, Path]) -> str:
    """``sqlite3`` or ``mcap``: the storage a bag folder's ``metadata.yaml`` names.

    Raises :class:`BagError` for a missing path, a folder without metadata or an unsupported storage.
    """
    path = Path(path)
    meta = path / "metadata.yaml"
    if not path.exists():
        raise BagError(path, "no such bag (expected a rosbag2 folder with metadata.yaml)")
    if not path.is_dir():
        raise BagError(path, "not a bag folder (expected a rosbag2 folder with metadata.yaml, as ros2 bag writes)")
    try:
        info = yaml.safe_load(meta.read_text())["rosbag2_bagfile_information"]
        storage = str(info["storage_identifier"])
    except FileNotFoundError:
        raise BagError(path, "not a rosbag2 bag: no metadata.yaml in the folder") from None
    except (OSError, yaml.YAMLError, KeyError, TypeError) as err:
        raise BagError(meta, f"unreadable rosbag2 metadata ({type(err).__name__}: {err})".replace("\n", " ")) from None
    if storage not in STORAGES:
        raise BagError(path, f"storage {storage!r} is not supported (only {', '.join(STORAGES)})")
    return storage


def bag_custom_data(path: Union[str, Path]) -> Dict[str, str]:
    """The ``custom_data`` key/value strings of a bag's metadata.yaml (rosbag2 metadata v6+); {} if none."""
    try:
        info = yaml.safe_load((Path(path) / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    except (OSError, yaml.YAMLError, KeyError, TypeError):
        return {}
    custom = info.get("custom_data") if isinstance(info, dict) else None
    return {str(k): str(v) for k, v in custom.items()} if isinstance(custom, dict) else {}


@contextlib.contextmanager
def open_bag(path: Union[str, Path]) -> Iterator[Reader]:
    """``with open_bag(path) as reader``: an open rosbags Reader; problems raise a one-line :class:`BagError`."""
    path = Path(path)
    storage = bag_storage(path)  # friendlier messages than the reader's for the common mistakes
    reader = Reader(path)
    try:
        reader.open()
    except Exception as err:  # noqa: BLE001 -- storage back-ends raise their own types (sqlite3.DatabaseError, ...)
        reason = (f"{err}" if isinstance(err, (ReaderError, OSError, ValueError, KeyError))
                  else f"{type(err).__name__}: {err}")
        reader = _recovered(path, storage, reason)
        if reader is None:
            raise BagError(path, f"cannot open bag: {reason}".replace("\n", " ")) from None
    try:
        yield reader
    finally:
        reader.close()


def _recovered(path: Path, storage: str, reason: str):
    """A truncated MCAP bag (a recorder that died before writing the summary) read record by record:
    every whole message before the cut (rtm3d_ros.mcap_recovery), with one warning; None when that
    is not the problem or nothing can be recovered."""
    if storage != "mcap":
        return None
    from .mcap_recovery import RecoveredReader

    try:
        reader = RecoveredReader(path, sorted(path.glob("*.mcap")))
    except (OSError, ValueError, struct.error):
        return None
    count = sum(c.msgcount for c in reader.connections)
    if not count:
        return None
    logging.getLogger(__name__).warning(
        "%s: %s; read as a truncated MCAP (%s): recovered %d whole messages before the cut", path,
        reason.replace("\n", " "), ", ".join(reader.truncated) or "no file cut", count)
    return reader


def _topics(reader: Reader) -> Dict[str, BagTopic]:
    out: Dict[str, BagTopic] = {}
    for conn in reader.connections:
        ext = conn.ext
        qos = tuple(ext.offered_qos_profiles) if isinstance(ext, ConnectionExtRosbag2) else ()
        msgdef = conn.msgdef.data if conn.msgdef.format == MessageDefinitionFormat.MSG else ""
        prev = out.get(conn.topic)
        if prev is not None:  # several connections (e.g. publishers) on one topic: one entry, summed
            out[conn.topic] = BagTopic(prev.name, prev.msgtype, prev.count + conn.msgcount, prev.qos + qos,
                                       prev.msgdef or msgdef, prev.digest or conn.digest)
        else:
            out[conn.topic] = BagTopic(conn.topic, conn.msgtype, conn.msgcount, qos, msgdef, conn.digest)
    return out


def list_topics(path_or_reader: Union[str, Path, Reader]) -> Dict[str, BagTopic]:
    """Topics of a bag by name, in the bag's order."""
    if not isinstance(path_or_reader, (str, Path)):  # a Reader (or mcap_recovery's RecoveredReader)
        return _topics(path_or_reader)
    with open_bag(path_or_reader) as reader:
        return _topics(reader)


def topics_of_type(topics: Dict[str, BagTopic], msgtypes: Iterable[str]) -> List[BagTopic]:
    wanted = set(msgtypes)
    return [t for t in topics.values() if t.msgtype in wanted]


def read_messages(reader: Reader, topics: Optional[Iterable[str]] = None) -> Iterator[BagMessage]:
    """Raw messages of the given topics (all when None), in log-time order per storage file.

    rosbag2 splits are time-ordered, so reading the files one after another keeps bag order.
    """
    names = None if topics is None else set(topics)
    connections = [c for c in reader.connections if names is None or c.topic in names]
    if not connections:
        return
    try:
        for conn, timestamp, data in reader.messages(connections=connections):
            yield BagMessage(conn.topic, conn.msgtype, int(timestamp), bytes(data))
    except (ReaderError, OSError) as err:
        raise BagError(reader.path, f"cannot read messages: {err}".replace("\n", " ")) from None


# ------------------------------------------------------------------------------ writing
def _qos(reliability: QosReliability = QosReliability.RELIABLE, depth: int = 10,
         durability: QosDurability = QosDurability.VOLATILE) -> Qos:
    zero = QosTime(0, 0)
    return Qos(QosHistory.KEEP_LAST, depth, reliability, durability, zero, zero, QosLiveliness.AUTOMATIC, zero,
               False)


#: What rclpy's default publisher offers (reliable, volatile, keep last 10); the node's outputs use it.
DEFAULT_QOS: Qos = _qos()


# What a bag writer killed before writing metadata.yaml (SIGKILL, power loss) leaves behind:
# storage files and sqlite's side files only.
_STORAGE_LEFTOVERS = (".db3", ".db3-journal", ".db3-wal", ".db3-shm", ".mcap")


def _unfinished_bag(path: Path) -> bool:
    files = list(path.iterdir())
    return bool(files) and all(f.is_file() and f.name.endswith(_STORAGE_LEFTOVERS) for f in files)


def remove_bag(path: Union[str, Path]) -> None:
    """Delete an existing bag folder (for ``--overwrite``); refuses folders that are not bags, so a
    mistyped ``--out`` cannot wipe a source tree. A folder holding only storage files (a writer
    killed before it wrote metadata.yaml) counts as a bag."""
    path = Path(path)
    if not path.exists():
        return
    if path.is_dir() and ((path / "metadata.yaml").is_file() or not any(path.iterdir()) or _unfinished_bag(path)):
        shutil.rmtree(path)
        return
    raise BagError(path, "exists and is not a rosbag2 bag folder; not removing it (choose another output)")


class BagWriter:
    """A rosbag2 bag being written (context manager); messages are rclpy objects or CDR bytes.

    ``topic -> connection`` is kept here so callers write by topic name. The bag is closed (and its
    ``metadata.yaml`` written) on exit even when the body raised, so an interrupted run leaves a
    valid bag with what was written so far -- as ``ros2 bag record`` does on Ctrl-C.
    """

    def __init__(self, path: Union[str, Path], storage: str = "sqlite3", overwrite: bool = False) -> None:
        self.path = Path(path)
        if storage not in _PLUGINS:
            raise BagError(self.path, f"unknown storage {storage!r} (choose {' or '.join(STORAGES)})")
        if self.path.exists():
            if not overwrite:
                raise BagError(self.path, "output bag exists already (pass --overwrite to replace it)")
            remove_bag(self.path)
        if not self.path.parent.is_dir():
            raise BagError(self.path, f"parent folder {self.path.parent} does not exist")
        self.storage = storage
        self._writer = Writer(self.path, version=_BAG_VERSION, storage_plugin=_PLUGINS[storage])
        self._connections: Dict[str, Connection] = {}
        self.counts: Dict[str, int] = {}
        self._open = False

    def __enter__(self) -> "BagWriter":
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def open(self) -> None:
        try:
            self._writer.open()
        except (WriterError, OSError) as err:
            raise BagError(self.path, f"cannot create bag: {err}") from None
        self._open = True

    def close(self) -> None:
        if self._open:
            self._open = False
            # Closing writes the index and metadata.yaml: a signal arriving now is raised once the
            # bag is whole, instead of leaving a storage file no reader can open.
            with deferred():
                self._writer.close()

    def add_topic(self, topic: str, msgtype: str, qos: Sequence[Qos] = (DEFAULT_QOS,), msgdef: str = "",
                  digest: str = "") -> None:
        """Declare a topic. Definition and hash come from the typestore unless given (``--copy-input``
        passes the input bag's own, so copies stay byte-identical in their metadata too)."""
        if topic in self._connections:
            raise BagError(self.path, f"topic {topic} added twice")
        try:
            if msgdef and digest:
                conn = self._writer.add_connection(topic, msgtype, msgdef=msgdef, rihs01=digest,
                                                   offered_qos_profiles=list(qos))
            else:
                conn = self._writer.add_connection(topic, msgtype, typestore=typestore(),
                                                   offered_qos_profiles=list(qos))
        except (WriterError, KeyError) as err:
            raise BagError(self.path, f"cannot add topic {topic} [{msgtype}]: {err}") from None
        self._connections[topic] = conn
        self.counts[topic] = 0

    def set_custom_data(self, key: str, value: str) -> None:
        """A key/value string stored in metadata.yaml's ``custom_data`` (kept by ros2 bag convert)."""
        self._writer.set_custom_data(key, value)

    def has_topic(self, topic: str) -> bool:
        return topic in self._connections

    def write(self, topic: str, log_time: int, msg: Union[bytes, object]) -> None:
        """Write one message (rclpy object or CDR bytes) at bag log time ``log_time`` (ns)."""
        data = msg if isinstance(msg, (bytes, bytearray, memoryview)) else serialize(msg)
        self._writer.write(self._connections[topic], int(log_time), data)
        self.counts[topic] += 1

