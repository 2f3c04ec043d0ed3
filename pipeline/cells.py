"""The cell store: each finished cell's result, stored durably the moment its task ends.

A cell is the unit of work of a sweep (one noisy path, one ramp path). Its key is the hash of
everything that determines its numbers: the study and its numerics version, the cell's own values
(model parameters, omega, Delta, seed, base_seed, ...), the integrator keys and the observable keys
its kernel reads. Nothing else: not the rest of the grid, nor keys that only figures or the dataset
read. So a resumed, extended or shrunk sweep recomputes only the cells it has not got.

Storage is SQLite through the standard library's sqlite3: a committed transaction is atomic and
survives a crash of the process at any instant (no half-written entry), several processes can share
the file (WAL mode, with a busy timeout), and it needs no dependency. The cells of one commit are a
chunk: one row holding their keys, their results (numpy's .npy format: one header for the chunk and
one structured record per cell, read back without unpickling anything; records.py) and their `what`
texts, under one checksum; a small table maps each key to its chunk and place. A cell in a chunk that
fails its checksum is never served.
"""
from __future__ import annotations

import functools
import hashlib
import itertools
import json
import os
import sqlite3
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path


from .errors import Fault, fault_reason, write_fault
from .gcpause import paused
from .records import CHUNK_COLUMNS, read_chunk, record_groups, served, unpack_texts, write_chunk

FILE = Path(".cache") / "cells.sqlite"   # under the results folder
# Of the tables and the encoding; a store of another version is emptied (with a line saying so), not misread.
# 3: a row per cell, with its checksum. 4: a row per chunk of cells: a cell's own row held its .npy header
# (448 of its 560 bytes, for a noisy cell) and its `what` (282 more), and storing was writing those bytes;
# the index of keys holds 64-bit integers, a B-tree a third the size of one of 32-character texts.
SCHEMA_VERSION = 4
SCHEMA = ("""
CREATE TABLE IF NOT EXISTS chunks (
    id       INTEGER PRIMARY KEY,
    study    TEXT NOT NULL,
    numerics TEXT NOT NULL,
    n        INTEGER NOT NULL,   -- cells in the chunk
    header   BLOB NOT NULL,      -- the .npy header of the cells' record type, once
    records  BLOB NOT NULL,      -- the cells' records end to end: header + a record is the cell's .npy file
    keys     BLOB NOT NULL,      -- the cells' keys, packed (pack_texts)
    what     BLOB NOT NULL,      -- zlib of their canonical JSON texts, packed: everything that determines them
    checksum TEXT NOT NULL,      -- blake2b of study, numerics, header, records, keys and what
    created  REAL NOT NULL
)""", """
CREATE TABLE IF NOT EXISTS cells (
    id       INTEGER PRIMARY KEY,   -- key_id(key): the key's first 64 bits; the whole key is in the chunk
    chunk    INTEGER NOT NULL,      -- the id of the chunk that holds it
    slot     INTEGER NOT NULL       -- its place there
)""")
TIMEOUT = 60.0   # seconds a process waits for another one's lock on the store
KEYS_PER_QUERY = 500   # SQLite's default limit on host parameters is 999
# A commit writes every page it touched, and random keys touch an index page per cell: with 16 KiB pages
# and a 64 MiB page cache a commit of 8192 cells costs 5.6 us a cell in SQLite, against 8.8 us with
# SQLite's defaults (4 KiB, 2 MiB), measured on 200,000 cells (docs/benchmarks.md).
PAGE_SIZE = 16384
CACHE_KIB = 65536
REMEDY = "drumflow clean --aside moves it aside and starts a fresh one"


def location(results, store=None) -> Path:
    """The store's file: RESULTS/.cache/cells.sqlite, or cells.sqlite in the folder `store` (--store DIR, or the
    environment's DRUMFLOW_STORE through the CLI): a store kept on the client's local disk while the
    results folder is on a shared one (docs/cluster.md)."""
    return Path(store) / FILE.name if store else Path(results) / FILE


# Filesystems on which SQLite's locking, or the shared memory of its write-ahead log, cannot be trusted
# (SQLite's own FAQ and WAL documentation; corruption reported on NFS and Lustre): by the fstype of
# /proc/self/mountinfo.
NETWORK_FILESYSTEMS = {"nfs": "NFS", "nfs4": "NFS", "lustre": "Lustre", "gpfs": "GPFS", "ceph": "CephFS",
                       "fuse.ceph": "CephFS", "fuse.cephfs": "CephFS", "cifs": "SMB", "smb3": "SMB", "smbfs": "SMB",
                       "fuse.sshfs": "SSHFS", "beegfs": "BeeGFS", "9p": "9p"}
MOUNTS = Path("/proc/self/mountinfo")


def filesystem_type(path, mountinfo: str) -> str | None:
    """The fstype of the mount holding `path` (resolved), from the text of a /proc/PID/mountinfo."""
    path, best, fstype = str(Path(path).resolve()), -1, None
    for line in mountinfo.splitlines():
        left, sep, right = line.partition(" - ")
        fields = left.split()
        if not sep or len(fields) < 5 or not right.split():
            continue
        point = fields[4].replace("\\040", " ").replace("\\011", "\t").replace("\\134", "\\")
        inside = path == point or path.startswith(point.rstrip("/") + "/")
        if inside and len(point) > best:   # the longest mount point that holds it: the last one mounted there wins ties
            best, fstype = len(point), right.split()[0]
        elif inside and len(point) == best:
            fstype = right.split()[0]
    return fstype


def refuse_network_filesystem(path):
    """A StoreFault (exit code 2, before any computing) for a store on a network filesystem."""
    try:
        fstype = filesystem_type(path.parent, MOUNTS.read_text())
    except OSError:   # no /proc (not Linux): nothing to tell
        return
    name = NETWORK_FILESYSTEMS.get(fstype or "")
    if name:
        raise StoreFault(path, f"the cell store would be on a {name} filesystem ({fstype}), where SQLite's locks "
                         f"are unsafe; keep it on the local disk with --store DIR (e.g. --store $TMPDIR/drumflow), "
                         f"or run with --no-cache")


class StoreFault(Fault):
    """The store cannot be used: damaged, full, or unwritable. `exit_code` 2 before any computing, 1 after."""

    def __init__(self, path, what: str, exit_code: int = 2):
        super().__init__(f"{path}: {what}", exit_code)


def canonical(what: dict) -> str:
    return json.dumps(what, sort_keys=True)


def cell_key(what: dict) -> str:
    return key_of(canonical(what))


def key_of(what_text: str) -> str:
    return hashlib.sha256(what_text.encode()).hexdigest()[:32]


def key_id(key: str) -> int:
    """A key's place in the store's index: its first 16 hex digits as a signed 64-bit integer (any other text
    hashed first). Two keys of one id (about 1 in 4e7 for a million cells) cost a recomputation, never a wrong
    cell: a cell is served only when its chunk holds its whole key at its place."""
    try:
        value = int(key[:16], 16) if len(key) >= 16 else None
    except ValueError:
        value = None
    if value is None:
        value = int.from_bytes(hashlib.blake2b(key.encode(), digest_size=8).digest(), "big")
    return value - (1 << 63)


def canonical_columns(constant: dict, columns: dict) -> list[str]:
    """canonical({**constant, name: column[i] for each column}) for every i, written from one template:
    the constant part is encoded once, and each column on its own. The texts, and so the keys, are exactly
    canonical()'s (tests/test_cells.py); planning 1e6 cells spent most of its time in json.dumps of
    near-identical dicts.

    columns: name -> a sequence of JSON-typed values (tuples for lists), all of one length."""
    names = list(columns)
    marks = {n: json.dumps(f"\x00{i}\x00") for i, n in enumerate(names)}
    text = canonical({**constant, **{n: json.loads(m) for n, m in marks.items()}})
    if any(text.count(m) != 1 for m in marks.values()):   # a constant that looks like a mark: no template
        return [canonical({**constant, **dict(zip(names, row))}) for row in zip(*columns.values())]
    order = sorted(names, key=lambda n: text.index(marks[n]))
    template = text.replace("%", "%%")
    for n in order:
        template = template.replace(marks[n], "%s")
    encoded = [_encode_column(columns[n]) for n in order]
    return [template % values for values in zip(*encoded)]


def _encode_column(values) -> list[str]:
    """json.dumps of each value, once per distinct object: a sweep's cells share the few objects of its grid's
    axes (1000 omegas for 1e6 cells), and json's shortest repr of a float was a third of planning."""
    values = list(values)
    ids = list(map(id, values))   # every value is alive in `values`, so an id names one object
    encoded = {i: json.dumps(v) for i, v in dict(zip(ids, values)).items()}
    return list(map(encoded.__getitem__, ids))


class CellStore:
    """Cells of one results folder: get the cached ones, put finished ones (each put is one transaction, a
    chunk per study and record type).

    Safe to share between threads (one connection, its calls serialised by a lock: two drumflow.run calls
    in one notebook may share a store). Every chunk read is verified (read_chunk); a cell of a failing
    chunk, or whose key is not the one at its place, is never served: `get` drops it, counts it in
    `rejected`, and the caller recomputes it. Whatever SQLite itself cannot read or write becomes a
    StoreFault: one line, with the remedy.
    """

    def __init__(self, results, readonly=False, store=None):
        self.path = location(results, store)
        self.rejected = 0   # stored cells that failed their check, so far
        self.other_layout = None   # a read-only store written in another SCHEMA_VERSION: read as empty
        self._lock = threading.RLock()
        with self._faults(opening=True):
            if readonly:   # a dry run: nothing is created or written
                # Without a write-ahead log every cell is in the main file, and 'immutable' opens it without
                # creating the -shm file that a read of a WAL database otherwise makes.
                wal = self.path.with_name(self.path.name + "-wal").exists()
                self.db = sqlite3.connect(f"file:{self.path}?{'mode=ro' if wal else 'immutable=1'}", uri=True,
                                          timeout=TIMEOUT, check_same_thread=False)
                version = self.db.execute("PRAGMA user_version").fetchone()[0]   # a file that is no database
                if version != SCHEMA_VERSION:
                    self.other_layout = version
                return
            self.path.parent.mkdir(parents=True, exist_ok=True)
            refuse_network_filesystem(self.path)
            new = not self.path.exists()
            if new:   # SQLite creates its files 0644; drumflow's files take the umask
                os.close(os.open(self.path, os.O_CREAT | os.O_WRONLY, 0o666))
            self.db = sqlite3.connect(self.path, timeout=TIMEOUT, check_same_thread=False)
            if new:
                self.db.execute(f"PRAGMA page_size={PAGE_SIZE}")   # before the first table; an old store keeps its own
            self.db.execute(f"PRAGMA cache_size=-{CACHE_KIB}")
            self._initialise()

    @contextmanager
    def _faults(self, opening=False, exit_code=2):
        """SQLite's and the OS's errors as one StoreFault line: what happened, and what to do."""
        try:
            with self._lock:
                yield
        except StoreFault:
            raise
        except sqlite3.DatabaseError as e:
            text = " ".join(str(e).split())[:160]   # SQLite may quote a schema across lines: one line, and short
            if "locked" in text or "busy" in text:
                raise StoreFault(self.path, f"the cell store is locked by another process ({text})", exit_code) \
                    from None
            for words, reason in (("disk is full", None), ("disk I/O", "an I/O error"),
                                  ("readonly", "read-only"), ("unable to open", "cannot be opened")):
                if words in text:
                    reason = reason or write_fault(e, self.path)
                    raise StoreFault(self.path, f"the cell store cannot be written ({reason}); the cells stored "
                                     f"before are kept: fix that and run again, or use --no-cache", exit_code) from None
            raise StoreFault(self.path, f"the cell store is damaged ({text}); {REMEDY} "
                             f"(or remove {self.path}* by hand)", exit_code) from None
        except OSError as e:
            raise StoreFault(self.path, f"the cell store cannot be {'opened' if opening else 'written'} "
                             f"({fault_reason(e)}); use --no-cache to run without it", exit_code) from None

    def _initialise(self):
        """WAL mode and the tables, retried while another process holds the lock. SQLite answers
        'database is locked' at once, without waiting out the busy timeout, when two connections set up
        a new file together (the journal-mode switch, or a read that would have to become a write), so
        the busy timeout alone lost 5 races in 100 between two `make`s started at the same instant."""
        deadline = time.monotonic() + TIMEOUT
        while True:
            try:
                self.db.execute("PRAGMA journal_mode=WAL")
                self.db.execute("PRAGMA synchronous=NORMAL")   # in WAL mode: durable against a crash of the process
                self.db.isolation_level = None
                self.db.execute("BEGIN IMMEDIATE")   # the write lock first, so the check and the reset are one step
                try:
                    version = self.db.execute("PRAGMA user_version").fetchone()[0]
                    if version != SCHEMA_VERSION:
                        dropped = self._drop_tables()
                        self.db.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
                    for table in SCHEMA:
                        self.db.execute(table)
                    self.db.execute("COMMIT")
                except BaseException:
                    self.db.execute("ROLLBACK")
                    raise
                if version != SCHEMA_VERSION and dropped:
                    print(f"drumflow: note: {self.path}: the cell store was written in layout {version} and this "
                          f"drumflow writes layout {SCHEMA_VERSION}: its {dropped} cells are dropped, and computed "
                          f"again where a run needs them", file=sys.stderr)
                return
            except sqlite3.OperationalError as e:
                if "locked" not in str(e) or time.monotonic() > deadline:
                    raise
                time.sleep(0.02)
            finally:
                self.db.isolation_level = ""

    def _drop_tables(self) -> int:
        """Drop every table of another layout; returns how many cells they held."""
        tables = [t for (t,) in self.db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")]
        dropped = self.db.execute("SELECT count(*) FROM cells").fetchone()[0] if "cells" in tables else 0
        for t in tables:
            self.db.execute(f'DROP TABLE "{t}"')
        return dropped

    def _where(self, keys):
        """(key, chunk, slot) of the stored keys among `keys`, in queries of KEYS_PER_QUERY."""
        for i in range(0, len(keys), KEYS_PER_QUERY):
            by_id = {key_id(k): k for k in keys[i:i + KEYS_PER_QUERY]}
            rows = self.db.execute(f"SELECT id, chunk, slot FROM cells WHERE id IN ({','.join('?' * len(by_id))})",
                                   list(by_id)).fetchall()
            yield from [(by_id[cid], chunk, slot) for cid, chunk, slot in rows]

    def _stored(self):
        """(key, chunk, slot) of every stored cell, chunk by chunk; the keys as their chunks hold them (None
        for a chunk whose keys do not unpack)."""
        rows = self.db.execute("SELECT chunk, slot FROM cells ORDER BY chunk, slot").fetchall()
        keys = {}
        for cid, n, packed in self.db.execute("SELECT id, n, keys FROM chunks"):
            try:
                keys[cid] = unpack_texts(bytes(packed), n)
            except Exception:
                pass
        for cid, slot in rows:
            held = keys.get(cid)
            yield (held[slot] if held is not None and 0 <= slot < len(held) else None), cid, slot

    def _chunks(self):
        """chunks(id) -> that chunk's Chunk (None when it fails its check), each read once."""
        @functools.cache
        def chunks(cid):
            row = self.db.execute(f"SELECT {CHUNK_COLUMNS} FROM chunks WHERE id = ?", (cid,)).fetchone()
            return None if row is None else read_chunk(*row)
        return chunks

    def get(self, keys) -> dict[str, dict]:
        """key -> result for the keys that are stored and pass their check; cells that fail it are deleted
        (in a writable store) and counted in `rejected`."""
        if self.other_layout is not None:
            return {}
        keys, out, bad = list(keys), {}, []
        with self._faults(), paused():
            chunks = self._chunks()
            for key, cid, slot in self._where(keys):
                result = served(chunks(cid), key, slot)
                if result is None:
                    bad.append(key)
                else:
                    out[key] = result
        if bad:
            self.rejected += len(bad)
            try:
                self.delete(bad)
            except StoreFault:   # a read-only store (a dry run): they are not served, which is what matters
                pass
        return out

    def put(self, entries) -> int:
        """Store (key, study, numerics, what, result) entries (what: its canonical text) in one transaction; returns how many.
        Called after computing began: a fault here is exit code 1, with every earlier put kept."""
        entries, now, rows = list(entries), time.time(), []
        by_study = {}
        for e in entries:
            by_study.setdefault(e[1:3], []).append(e)
        for (study, numerics), group in by_study.items():
            for members, header, records in record_groups([e[4] for e in group]):
                keys = [group[i][0] for i in members]
                rows.append((write_chunk(study, numerics, keys, [group[i][3] for i in members], header, records)
                             + (now,), keys))
        with self._faults(exit_code=1), self.db:
            for chunk, keys in rows:
                cid = self.db.execute(f"INSERT INTO chunks ({CHUNK_COLUMNS}, created) VALUES "
                                      f"(?, ?, ?, ?, ?, ?, ?, ?, ?)", chunk).lastrowid
                self.db.executemany("INSERT OR REPLACE INTO cells VALUES (?, ?, ?)",
                                    zip(map(key_id, keys), itertools.repeat(cid), range(len(keys))))
        return len(entries)

    def items(self):
        """(key, study, numerics, what, result) of every stored cell that passes its check, chunk by chunk."""
        if self.other_layout is not None:
            return
        with self._faults():
            chunks = self._chunks()
            for key, cid, slot in list(self._stored()):
                c = chunks(cid)
                result = served(c, key, slot)
                if result is not None:
                    yield key, c.study, c.numerics, c.what()[slot], result

    def keys(self) -> set[str]:
        if self.other_layout is not None:
            return set()
        with self._faults():
            return {k for k, _, _ in self._stored() if k is not None}

    def delete(self, keys) -> int:
        """Remove the cells of `keys`, and the chunks no cell is left in."""
        keys = list(keys)
        with self._faults(), self.db:
            for i in range(0, len(keys), KEYS_PER_QUERY):
                chunk = keys[i:i + KEYS_PER_QUERY]
                self.db.execute(f"DELETE FROM cells WHERE id IN ({','.join('?' * len(chunk))})",
                                list(map(key_id, chunk)))
            self.db.execute("DELETE FROM chunks WHERE id NOT IN (SELECT chunk FROM cells)")
        return len(keys)

    def check(self) -> tuple[int, int]:
        """(cells, cells failing their check), after SQLite's own quick_check of every page: a StoreFault
        when the file itself is damaged."""
        if self.other_layout is not None:
            return 0, 0
        with self._faults():
            problems = [r for (r,) in self.db.execute("PRAGMA quick_check")]
            if problems != ["ok"]:
                raise sqlite3.DatabaseError(f"database disk image is malformed: {problems[0]}")
            n = bad = 0
            chunks = self._chunks()
            for key, cid, slot in list(self._stored()):
                n += 1
                bad += key is None or served(chunks(cid), key, slot) is None
            return n, bad

    def size(self) -> int:
        """Bytes on disk, the write-ahead log included."""
        return sum(p.stat().st_size for p in self.path.parent.glob(self.path.name + "*"))

    def compact(self):
        """Drop the chunks whose every cell was stored again since, and give the free pages back."""
        with self._faults():
            with self.db:
                self.db.execute("DELETE FROM chunks WHERE id NOT IN (SELECT chunk FROM cells)")
            self.db.execute("VACUUM")   # in WAL mode it writes to the log, which the checkpoint then truncates
            self.db.execute("PRAGMA wal_checkpoint(TRUNCATE)")

    def close(self):
        with self._lock:
            self.db.close()


def set_aside(results, store=None) -> Path | None:
    """Move a results folder's store (and its log and shared-memory files) aside, to
    cells.sqlite.damaged-TIME; the next run starts a fresh one. Returns the new path, or None: no store."""
    path = location(results, store)
    if not path.exists():
        return None
    stamp = time.strftime("%Y%m%dT%H%M%S")
    aside = path.with_name(f"{path.name}.damaged-{stamp}")
    for suffix in ("", "-wal", "-shm"):
        part = path.with_name(path.name + suffix)
        if part.exists():
            os.replace(part, aside.with_name(aside.name + suffix))
    return aside


class NoStore:
    """--no-cache: nothing is read and nothing is written."""

    path = None

    def get(self, keys):
        return {}

    def put(self, entries):
        return 0

    def close(self):
        pass
