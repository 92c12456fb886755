"""Read rosbag2 bags (MCAP or sqlite3) with rosbags, and recover truncated ones.

:class:`BagReader` opens a bag directory (``metadata.yaml`` plus storage files), a bag
directory whose ``metadata.yaml`` is missing (a recording that was killed), or a bare
``.mcap`` / ``.db3`` file, and yields raw messages in log-time order.  It never raises a
traceback-worthy error for bad input: everything is a :class:`bathy_fix.errors.BagError`
with a sentence that names the path.

Truncated bags (a recording cut short, a copy that stopped) cannot be opened by rosbags: an
MCAP file has no footer / summary, an sqlite3 database's header claims more pages than the file
holds.  The reader then falls back to recovery:

* MCAP: a sequential scan of the records from the start (schemas, channels, messages, chunks
  decompressed with zstd or lz4) up to the first incomplete record; the messages of each chunk
  are sorted by log time.
* sqlite3: the topics table read from a copy whose header page count matches the file, and
  the message rows recovered by scanning the surviving B-tree leaf pages (SQLite moves a
  growing table's interior pages to the end of the file, so truncation cuts the path to them).

Either way :attr:`BagReader.truncated` says what happened, and the messages read before the
damage are yielded.  An error met while iterating a bag that did open (a corrupt page deep
inside) is handled the same way: iteration stops, :attr:`BagReader.truncated` explains.
"""

from __future__ import annotations

import shutil
import sqlite3
import struct
import tempfile
from pathlib import Path
from typing import Any, Iterable, Iterator, NamedTuple

from rosbags.rosbag2 import Reader, ReaderError

from ..errors import BagError
from .types import typestore

__all__ = ["BagReader", "RawMessage", "Topic"]


class Topic(NamedTuple):
    """A topic of a bag: name, ROS type (``pkg/msg/Name``), message count (None when not
    known: recovered bags), message definition text and type hash (may be empty)."""

    name: str
    msgtype: str
    count: int | None
    msgdef: str
    rihs01: str


class RawMessage(NamedTuple):
    """One serialised message: topic, ROS type, log time (ns), CDR bytes."""

    topic: str
    msgtype: str
    log_ns: int
    data: bytes


_MCAP_MAGIC = b"\x89MCAP0\r\n"
_SQLITE_MAGIC = b"SQLite format 3\x00"
_ITER_ERRORS = (ReaderError, sqlite3.Error, struct.error, EOFError, OSError, ValueError,
                KeyError, IndexError, RuntimeError)


class BagReader:
    """A rosbag2 opened for sequential reading (see the module docstring).

    Parameters
    ----------
    path : bag directory, or a ``.mcap`` / ``.db3`` file

    Attributes
    ----------
    path : Path
    storage : "mcap" or "sqlite3"
    topics : dict name -> Topic
    start_ns, end_ns : int or None, log-time span from the metadata (None if unknown)
    truncated : str or None, why reading stopped early (or why recovery was needed)
    recovered : bool, opened by the recovery scanner rather than rosbags
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.truncated: str | None = None
        self.recovered = False
        self._tmp: tempfile.TemporaryDirectory | None = None
        self._reader: Reader | None = None
        self._scan: _McapScan | _SqliteScan | None = None
        self.start_ns: int | None = None
        self.end_ns: int | None = None
        if not self.path.exists():
            raise BagError(f"{self.path} does not exist")
        files = self._storage_files()
        try:
            self._open_rosbags()
        except (ReaderError, FileNotFoundError, sqlite3.Error, OSError, KeyError,
                ValueError) as exc:
            if not files:
                raise BagError(self._not_a_bag(f"rosbags: {exc}")) from None
            self._open_recovery(files, exc)

    # ------------------------------------------------------------------ opening
    def _storage_files(self) -> list[Path]:
        """Storage files of the bag (by suffix or magic), sorted by name."""
        cands = [self.path] if self.path.is_file() else sorted(self.path.iterdir())
        out = []
        for p in cands:
            if not p.is_file():
                continue
            try:
                with p.open("rb") as f:
                    head = f.read(16)
            except OSError:
                continue
            if head.startswith(_MCAP_MAGIC) or head == _SQLITE_MAGIC:
                out.append(p)
        return out

    def _not_a_bag(self, why: str) -> str:
        if self.path.is_dir():
            listing = sorted(p.name for p in self.path.iterdir())[:8]
            return (f"{self.path} is not a rosbag2: it has no metadata.yaml with readable "
                    f"storage and no .mcap / .db3 file (contains: "
                    f"{', '.join(listing) or 'nothing'}); {why}")
        return (f"{self.path} is not a rosbag2 storage file (.mcap or sqlite3 .db3, or a bag "
                f"directory); {why}")

    def _open_rosbags(self) -> None:
        r = Reader(self.path)
        r.open()
        self._reader = r
        conns = r.connections
        self.storage = _storage_name(self.path, conns)
        self.topics = {}
        for c in conns:
            old = self.topics.get(c.topic)
            count = c.msgcount + (old.count or 0 if old else 0)
            self.topics[c.topic] = Topic(c.topic, c.msgtype, count, c.msgdef.data or "",
                                         c.digest or "")
        self._conns = conns
        if r.message_count:
            self.start_ns, self.end_ns = int(r.start_time), int(r.end_time)

    def _open_recovery(self, files: list[Path], exc: Exception) -> None:
        first = files[0]
        with first.open("rb") as f:
            head = f.read(16)
        try:
            if head.startswith(_MCAP_MAGIC):
                self.storage = "mcap"
                self._scan = _McapScan(files)
            else:
                self.storage = "sqlite3"
                self._tmp = tempfile.TemporaryDirectory(prefix="bathy_fix_bag_")
                self._scan = _SqliteScan(files, Path(self._tmp.name))
        except _ITER_ERRORS as exc2:
            self.close()
            raise BagError(f"{self.path}: the bag cannot be read ({exc}) and recovery failed "
                           f"({type(exc2).__name__}: {exc2})") from None
        self.recovered = True
        self.truncated = (f"the bag could not be opened normally ({exc}); it looks truncated, "
                          f"so it was read sequentially up to the damage")
        self.topics = self._scan.topics

    # ------------------------------------------------------------------ reading
    def messages(self, topics: Iterable[str] | None = None) -> Iterator[RawMessage]:
        """Raw messages in log-time order (all topics, or only ``topics``).

        Stops quietly at damage, setting :attr:`truncated`.
        """
        want = None if topics is None else set(topics)
        try:
            if self._reader is not None:
                conns = [c for c in self._conns if want is None or c.topic in want]
                if not conns:
                    return
                for c, ns, data in self._reader.messages(conns):
                    yield RawMessage(c.topic, c.msgtype, int(ns), bytes(data))
            elif self._scan is not None:
                for msg in self._scan.messages():
                    if want is None or msg.topic in want:
                        yield msg
        except _ITER_ERRORS as exc:
            self.truncated = (f"reading stopped at damaged data ({type(exc).__name__}: {exc}); "
                              "the bag looks truncated or corrupt")
        except Exception as exc:  # decompression errors of zstd / lz4 have their own types
            if type(exc).__module__.split(".")[0] in ("zstd", "backports", "compression",
                                                      "lz4", "_lz4"):
                self.truncated = f"reading stopped at damaged data (decompression: {exc})"
            else:
                raise

    @staticmethod
    def deserialize(data: bytes, msgtype: str) -> Any:
        """A rosbags message object from CDR bytes (Jazzy typestore)."""
        return typestore().deserialize_cdr(data, msgtype)

    def describe_topics(self) -> str:
        """'name (type, n msgs), ...' for messages."""
        if not self.topics:
            return "no topics"
        return ", ".join(f"{t.name} ({t.msgtype}"
                         + (f", {t.count} msgs)" if t.count is not None else ")")
                         for t in sorted(self.topics.values()))

    def close(self) -> None:
        if self._reader is not None:
            try:
                self._reader.close()
            except Exception:  # noqa: BLE001 - closing a damaged bag must not mask the cause
                pass
            self._reader = None
        if self._tmp is not None:
            if isinstance(self._scan, _SqliteScan):
                self._scan.close()
            self._tmp.cleanup()
            self._tmp = None

    def __enter__(self) -> "BagReader":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _storage_name(path: Path, conns) -> str:
    files = [path] if path.is_file() else list(path.iterdir())
    if any(p.suffix == ".mcap" for p in files):
        return "mcap"
    return "sqlite3"


# ============================================================================ MCAP recovery
class _Buf:
    __slots__ = ("b", "i")

    def __init__(self, b: bytes) -> None:
        self.b, self.i = b, 0

    def take(self, n: int) -> bytes:
        if self.i + n > len(self.b):
            raise EOFError("record runs past the end of the data")
        out = self.b[self.i:self.i + n]
        self.i += n
        return out

    def u16(self) -> int:
        return struct.unpack("<H", self.take(2))[0]

    def u32(self) -> int:
        return struct.unpack("<I", self.take(4))[0]

    def u64(self) -> int:
        return struct.unpack("<Q", self.take(8))[0]

    def string(self) -> str:
        return self.take(self.u32()).decode("utf-8")

    def left(self) -> int:
        return len(self.b) - self.i


def _decompress(data: bytes, compression: str, size: int) -> bytes:
    if compression == "":
        return data
    if compression == "zstd":
        try:
            from compression import zstd  # type: ignore[import-not-found]
        except ImportError:
            from backports import zstd  # type: ignore[no-redef]
        return zstd.decompress(data)
    if compression == "lz4":
        from lz4.frame import decompress

        return decompress(data)
    raise ValueError(f"unknown MCAP chunk compression {compression!r}")


class _McapScan:
    """Sequential MCAP record scan (no summary needed)."""

    def __init__(self, files: list[Path]) -> None:
        self.files = files
        self.schemas: dict[int, tuple[str, str]] = {}
        self.channels: dict[int, tuple[str, int]] = {}
        self.topics: dict[str, Topic] = {}
        # Topics are known only once their channel record is read; read ahead to the first
        # message so that topic checks work before iterating.
        self._pending: list[RawMessage] = []
        self._gen = self._records()
        for msg in self._gen:
            self._pending.append(msg)
            if len(self._pending) > 2000:
                break

    def messages(self) -> Iterator[RawMessage]:
        pending, self._pending = self._pending, []
        yield from pending
        yield from self._gen

    def _records(self) -> Iterator[RawMessage]:
        for path in self.files:
            data = path.read_bytes()
            if not data.startswith(_MCAP_MAGIC):
                raise ValueError(f"{path} is not an MCAP file")
            buf = _Buf(data)
            buf.i = len(_MCAP_MAGIC)
            while buf.left() >= 9:
                op = buf.take(1)[0]
                n = buf.u64()
                if n > buf.left():
                    return  # incomplete final record: the truncation point
                rec = _Buf(buf.take(n))
                if op == 0x06:  # chunk
                    rec.u64(), rec.u64()
                    size = rec.u64()
                    rec.u32()
                    comp = rec.string()
                    clen = rec.u64()
                    inner = _Buf(_decompress(rec.take(clen), comp, size))
                    msgs = list(self._inner(inner))
                    msgs.sort(key=lambda x: x.log_ns)
                    yield from msgs
                elif op == 0x02:  # footer: end of data
                    return
                else:
                    yield from self._one(op, rec)

    def _inner(self, buf: _Buf) -> Iterator[RawMessage]:
        while buf.left() >= 9:
            op = buf.take(1)[0]
            n = buf.u64()
            yield from self._one(op, _Buf(buf.take(n)))

    def _one(self, op: int, rec: _Buf) -> Iterator[RawMessage]:
        if op == 0x03:  # schema
            sid = rec.u16()
            name = rec.string()
            rec.string()  # encoding
            text = rec.take(rec.u32()).decode("utf-8", "replace")
            self.schemas[sid] = (name, text)
        elif op == 0x04:  # channel
            cid = rec.u16()
            sid = rec.u16()
            topic = rec.string()
            name, text = self.schemas.get(sid, ("", ""))
            self.channels[cid] = (topic, sid)
            if topic not in self.topics:
                self.topics[topic] = Topic(topic, name, None, text, "")
        elif op == 0x05:  # message
            cid = rec.u16()
            rec.u32()
            log_ns = rec.u64()
            rec.u64()
            ch = self.channels.get(cid)
            if ch is None:
                return
            topic = ch[0]
            yield RawMessage(topic, self.topics[topic].msgtype, log_ns, rec.b[rec.i:])


# ========================================================================== sqlite recovery
class _SqliteScan:
    """Recover the messages of a truncated rosbag2 sqlite3 database.

    The small tables (topics, message definitions) are read with SQL from a copy whose header
    page count matches the file.  The messages table cannot be walked that way: when its
    B-tree grows a level, SQLite moves the root's content to new pages at the end of the file,
    so a truncated file loses the interior pages that lead to the surviving leaves.  The
    leaves themselves are scanned instead: every table-leaf page whose records look like
    ``messages`` rows (rowid, topic_id, timestamp, data) is decoded, following overflow pages
    while they exist; rows are then sorted by (timestamp, rowid).
    """

    def __init__(self, files: list[Path], tmp: Path) -> None:
        self.topics: dict[str, Topic] = {}
        self._files: list[tuple[Path, dict[int, Topic]]] = []
        for path in files:
            dst = tmp / path.name
            shutil.copyfile(path, dst)
            _fix_sqlite_header(dst)
            db = sqlite3.connect(f"file:{dst}?mode=ro", uri=True)
            try:
                defs: dict[str, tuple[str, str]] = {}
                try:
                    for ttype, text, h in db.execute(
                            "SELECT topic_type, encoded_message_definition, "
                            "type_description_hash FROM message_definitions"):
                        defs[ttype] = (text or "", h or "")
                except sqlite3.Error:
                    pass
                ids: dict[int, Topic] = {}
                for tid, name, ttype in db.execute("SELECT id, name, type FROM topics"):
                    text, h = defs.get(ttype, ("", ""))
                    ids[tid] = self.topics.setdefault(name, Topic(name, ttype, None, text, h))
            finally:
                db.close()
            self._files.append((path, ids))

    def messages(self) -> Iterator[RawMessage]:
        for path, ids in self._files:
            rows = sorted(_sqlite_message_rows(path.read_bytes(), set(ids)),
                          key=lambda r: (r[2], r[0]))
            for _, tid, ns, data in rows:
                t = ids[tid]
                yield RawMessage(t.name, t.msgtype, int(ns), data)

    def close(self) -> None:
        pass


def _varint(b: bytes, i: int) -> tuple[int, int]:
    v = 0
    for k in range(9):
        c = b[i + k]
        if k == 8:
            return (v << 8) | c, i + 9
        v = (v << 7) | (c & 0x7F)
        if c < 0x80:
            return v, i + k + 1
    raise ValueError("bad varint")  # pragma: no cover


_INT_SIZES = {1: 1, 2: 2, 3: 3, 4: 4, 5: 6, 6: 8}


def _sqlite_message_rows(db: bytes, topic_ids: set[int]) -> Iterator[tuple[int, int, int, bytes]]:
    """(rowid, topic_id, timestamp, data) of every readable messages row in the raw file."""
    page = struct.unpack(">H", db[16:18])[0]
    page = 65536 if page == 1 else page
    usable = page - db[20]
    n_pages = len(db) // page
    max_local = usable - 35
    min_local = (usable - 12) * 32 // 255 - 23

    def pg(n: int) -> bytes | None:
        return db[(n - 1) * page:n * page] if 1 <= n <= n_pages else None

    for n in range(2, n_pages + 1):
        b = pg(n)
        if b is None or b[0] != 0x0D:  # table b-tree leaf
            continue
        ncell = struct.unpack(">H", b[3:5])[0]
        for c in range(ncell):
            try:
                off = struct.unpack(">H", b[8 + 2 * c:10 + 2 * c])[0]
                size, i = _varint(b, off)
                rowid, i = _varint(b, i)
                if size <= max_local:
                    payload = b[i:i + size]
                else:
                    k = min_local + (size - min_local) % (usable - 4)
                    local = k if k <= max_local else min_local
                    parts = [b[i:i + local]]
                    nxt = struct.unpack(">I", b[i + local:i + local + 4])[0]
                    got = local
                    while got < size and nxt:
                        ob = pg(nxt)
                        if ob is None:
                            break
                        take = min(usable - 4, size - got)
                        parts.append(ob[4:4 + take])
                        got += take
                        nxt = struct.unpack(">I", ob[:4])[0]
                    if got < size:
                        continue  # overflow chain lost to the truncation
                    payload = b"".join(parts)
                row = _messages_record(payload)
                if row is not None and row[0] in topic_ids:
                    yield (rowid,) + row
            except (IndexError, struct.error, ValueError):
                continue


def _messages_record(p: bytes) -> tuple[int, int, bytes] | None:
    """(topic_id, timestamp, data) if ``p`` is a record (NULL, int, int, blob), else None."""
    hsize, i = _varint(p, 0)
    types = []
    while i < hsize:
        t, i = _varint(p, i)
        types.append(t)
    if len(types) != 4 or types[0] != 0 or types[3] < 12 or types[3] % 2:
        return None
    vals = []
    j = hsize
    for t in types[1:3]:
        if t in (8, 9):
            vals.append(t - 8)
            continue
        w = _INT_SIZES.get(t)
        if w is None:
            return None
        vals.append(int.from_bytes(p[j:j + w], "big", signed=True))
        j += w
    n = (types[3] - 12) // 2
    data = p[j:j + n]
    if len(data) != n:
        return None
    return vals[0], vals[1], bytes(data)


def _fix_sqlite_header(path: Path) -> None:
    """Make the in-header page count match the file (SQLite checks it against the size)."""
    with path.open("r+b") as f:
        head = f.read(100)
        if len(head) < 100 or not head.startswith(_SQLITE_MAGIC):
            raise ValueError(f"{path} is not an SQLite database")
        page = struct.unpack(">H", head[16:18])[0]
        page = 65536 if page == 1 else page
        f.seek(0, 2)
        n_pages = f.tell() // page
        if n_pages < 1:
            raise ValueError(f"{path} holds less than one database page")
        f.truncate(n_pages * page)
        f.seek(28)
        f.write(struct.pack(">I", n_pages))
