"""rosbags typestore for ROS 2 Jazzy with this repo's minebl_msgs, and a check of recorded definitions.

The minebl_msgs types are parsed from the package's own ``msg/*.msg`` files (the source tree when
running from a checkout, else the installed share directory found through ament_index), so a bag
is always read with the definitions of the code that reads it. A bag records the definition of
every type it holds (MCAP schemas, the sqlite3 ``message_definitions`` table, the RIHS01 hash in
metadata.yaml); :func:`check_definition` compares that with ours and raises
:class:`MessageDefinitionError` naming the type and the difference, so a bag from a robot with a
newer message revision fails clearly instead of deserialising into garbage.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Any

from rosbags.interfaces import Connection, MessageDefinitionFormat
from rosbags.typesys import Stores, TypesysError, get_types_from_idl, get_types_from_msg, get_typestore
from rosbags.typesys.base import Nodetype
from rosbags.typesys.store import Typestore

from minebl_ros.core.errors import MineblError

MSG_PACKAGE = "minebl_msgs"
STORE = Stores.ROS2_JAZZY
_IDL_SEPARATOR = "=" * 80 + "\n"


class BagError(MineblError, ValueError):
    """A bag that cannot be read or written; the message is one line naming the bag and the problem."""


class BagTypeError(BagError):
    """Our message definitions cannot be found or parsed, or a bag's type cannot be resolved."""


class MessageDefinitionError(BagTypeError):
    """A bag's recorded definition of a type differs from the one this package reads it with."""

    def __init__(self, msgtype: str, detail: str, topic: str | None = None) -> None:
        self.msgtype = msgtype
        self.topic = topic
        self.detail = detail
        where = f" on topic '{topic}'" if topic else ""
        super().__init__(f"message type {msgtype}{where}: the bag's definition differs from this package's: {detail}")


def msg_dir() -> Path:
    """Directory holding minebl_msgs' ``*.msg`` files: the source tree first, else the installed share."""
    src = Path(__file__).resolve().parents[2] / MSG_PACKAGE / "msg"
    if src.is_dir() and any(src.glob("*.msg")):
        return src
    try:
        from ament_index_python.packages import get_package_share_directory
    except ImportError:
        get_package_share_directory = None
    if get_package_share_directory is not None:
        try:
            share = Path(get_package_share_directory(MSG_PACKAGE)) / "msg"
        except (LookupError, ValueError):
            share = None
        if share is not None and share.is_dir() and any(share.glob("*.msg")):
            return share
    raise BagTypeError(
        f"cannot find the {MSG_PACKAGE} message definitions: neither {src} nor an installed"
        f" share/{MSG_PACKAGE}/msg directory (ament_index) holds *.msg files"
    )


def _parse_msg_dir(directory: Path) -> dict[str, Any]:
    types: dict[str, Any] = {}
    files = sorted(Path(directory).glob("*.msg"))
    if not files:
        raise BagTypeError(f"no *.msg files in {directory}")
    for path in files:
        name = f"{MSG_PACKAGE}/msg/{path.stem}"
        try:
            types.update(get_types_from_msg(path.read_text(encoding="utf-8"), name))
        except Exception as exc:  # rosbags raises its own parse errors
            raise BagTypeError(f"cannot parse {path}: {exc}") from exc
    return types


@lru_cache(maxsize=4)
def _cached_types(directory: str) -> dict[str, Any]:
    return _parse_msg_dir(Path(directory))


def minebl_types(directory: Path | None = None) -> dict[str, Any]:
    """rosbags type dict (name -> (constants, fields)) of minebl_msgs, parsed from ``directory``."""
    d = Path(directory) if directory is not None else msg_dir()
    return dict(_cached_types(str(d.resolve())))


def typestore(directory: Path | None = None) -> Typestore:
    """A fresh Jazzy typestore with minebl_msgs registered (callers may register more types into it)."""
    store = get_typestore(STORE)
    try:
        store.register(minebl_types(directory))
    except TypesysError as exc:
        raise BagTypeError(f"cannot register {MSG_PACKAGE} types: {exc}") from exc
    return store


# ---------------------------------------------------------------------------------------------
# Comparing a recorded definition with ours.


def parse_definition(msgtype: str, text: str, fmt: MessageDefinitionFormat | str) -> dict[str, Any]:
    """Type dict of a recorded definition (ros2msg text with its dependencies, or ros2idl)."""
    fmt_name = fmt.name if isinstance(fmt, MessageDefinitionFormat) else str(fmt).lower()
    try:
        if fmt_name in ("MSG", "ros2msg", "msg"):
            return dict(get_types_from_msg(text, msgtype))
        if fmt_name in ("IDL", "ros2idl", "idl"):
            types: dict[str, Any] = {}
            if text.startswith(_IDL_SEPARATOR + "IDL: "):
                for part in text.split(_IDL_SEPARATOR)[1:]:
                    _, idl = part.split("\n", 1)
                    types.update(get_types_from_idl(idl))
            else:
                types.update(get_types_from_idl(text))
            return types
    except Exception as exc:
        raise MessageDefinitionError(msgtype, f"its recorded definition cannot be parsed ({exc})") from exc
    raise BagTypeError(f"message type {msgtype}: unsupported definition format {fmt!r}")


def describe_type(desc: tuple) -> str:
    """A rosbags field type as .msg syntax: float64, string<=8, geometry_msgs/msg/Point, uint8[9], T[]."""
    node, arg = desc
    if node == Nodetype.BASE:
        name, bound = arg
        return f"{name}<={bound}" if bound else name
    if node == Nodetype.NAME:
        return arg
    inner, count = arg
    if node == Nodetype.ARRAY:
        return f"{describe_type(inner)}[{count}]"
    return f"{describe_type(inner)}[<={count}]" if count else f"{describe_type(inner)}[]"


def _fields(entry: tuple) -> list[tuple[str, tuple]]:
    return [(name.lower(), desc) for name, desc in entry[1]]


def compare_fields(ours: tuple, theirs: tuple) -> str | None:
    """None when two (constants, fields) entries serialise alike, else what differs, in words."""
    a, b = _fields(ours), _fields(theirs)
    if a == b:
        return None
    da, db = dict(a), dict(b)
    parts = []
    missing = [n for n, _ in a if n not in db]
    extra = [n for n, _ in b if n not in da]
    if missing:
        parts.append("the bag lacks field(s) " + ", ".join(f"'{n}' ({describe_type(da[n])})" for n in missing))
    if extra:
        parts.append("the bag has extra field(s) " + ", ".join(f"'{n}' ({describe_type(db[n])})" for n in extra))
    for n, desc in a:
        if n in db and db[n] != desc:
            parts.append(f"field '{n}' is {describe_type(db[n])} in the bag, {describe_type(desc)} here")
    if not parts:
        parts.append(f"fields are in a different order: bag {[n for n, _ in b]}, here {[n for n, _ in a]}")
    return "; ".join(parts)


def check_definition(
    msgtype: str,
    definition: str,
    fmt: MessageDefinitionFormat | str = MessageDefinitionFormat.MSG,
    *,
    digest: str | None = None,
    store: Typestore | None = None,
    topic: str | None = None,
    packages: tuple[str, ...] | None = None,
) -> None:
    """Raise :class:`MessageDefinitionError` when a recorded definition of ``msgtype`` differs from ours.

    ``definition`` is the schema text a bag recorded for ``msgtype`` (MCAP schema data, the
    sqlite3 message_definitions entry), ``fmt`` its encoding (ros2msg or ros2idl). Every type in
    that text that ``store`` also defines is compared field by field (names and types, which is
    what the CDR layout depends on), nested types included. ``packages`` limits the comparison to
    types of those packages (default: all). With no definition text, the RIHS01 ``digest`` from the
    bag's metadata is compared with ours instead; with neither there is nothing to check.
    """
    store = store if store is not None else typestore()
    wanted = (lambda name: name.split("/", 1)[0] in packages) if packages else (lambda name: True)
    if definition.strip():
        recorded = parse_definition(msgtype, definition, fmt)
        if msgtype not in recorded:
            raise MessageDefinitionError(msgtype, "the recorded definition does not define the type", topic)
        if msgtype.startswith(MSG_PACKAGE + "/") and msgtype not in store.fielddefs:
            raise MessageDefinitionError(msgtype, f"this package has no such type in {MSG_PACKAGE}", topic)
        # The topic's own type first, then its dependencies in the order they were recorded.
        for name in [msgtype, *(n for n in recorded if n != msgtype)]:
            if not wanted(name):
                continue
            ours = store.fielddefs.get(name)
            if ours is None:
                if name.startswith(MSG_PACKAGE + "/"):
                    raise MessageDefinitionError(
                        msgtype, f"it uses {name}, which this package's {MSG_PACKAGE} does not define", topic
                    )
                continue
            diff = compare_fields(ours, recorded[name])
            if diff is not None:
                nested = "" if name == msgtype else f"nested type {name}: "
                raise MessageDefinitionError(msgtype, nested + diff, topic)
        return
    if digest and msgtype in store.fielddefs and wanted(msgtype):
        ours_hash = store.hash_rihs01(msgtype)
        if digest != ours_hash:
            raise MessageDefinitionError(
                msgtype,
                f"type hash {digest} in the bag, {ours_hash} here (no definition text recorded)",
                topic,
            )


def check_connection(
    connection: Connection, store: Typestore | None = None, packages: tuple[str, ...] | None = None
) -> None:
    """:func:`check_definition` for one rosbags Connection (its recorded msgdef and digest)."""
    check_definition(
        connection.msgtype,
        connection.msgdef.data if connection.msgdef.format != MessageDefinitionFormat.NONE else "",
        connection.msgdef.format
        if connection.msgdef.format != MessageDefinitionFormat.NONE
        else MessageDefinitionFormat.MSG,
        digest=connection.digest or None,
        store=store,
        topic=connection.topic,
        packages=packages,
    )


def register_missing(store: Typestore, connections: list[Connection] | tuple[Connection, ...]) -> list[str]:
    """Register types the store lacks from the bags' recorded definitions; returns their names.

    Types of minebl_msgs are never taken from a bag (they come from our .msg files and are checked).
    """
    added: list[str] = []
    for conn in connections:
        if conn.msgtype in store.fielddefs or conn.msgtype.startswith(MSG_PACKAGE + "/"):
            continue
        if conn.msgdef.format == MessageDefinitionFormat.NONE or not conn.msgdef.data.strip():
            continue
        recorded = parse_definition(conn.msgtype, conn.msgdef.data, conn.msgdef.format)
        new = {k: v for k, v in recorded.items() if k not in store.fielddefs}
        if new:
            try:
                store.register(new)
            except TypesysError as exc:
                raise BagTypeError(f"cannot register {conn.msgtype} from the bag: {exc}") from exc
            added.extend(sorted(new))
    return added
