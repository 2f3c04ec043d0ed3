"""The cell store: each finished cell's result, stored durably the moment its task ends.

A cell is the unit of work of a sweep (one noisy path, one ramp path). Its key is the hash of
everything that determines its numbers: the study and its numerics version, the cell's own values
(model parameters, omega, Delta, seed, base_seed, ...), the integrator keys and the observable keys
its kernel reads. Nothing else: not the rest of the grid, nor keys that only figures or the dataset
read. So a resumed, extended or shrunk sweep recomputes only the cells it has not got.

Storage is SQLite through the standard library's sqlite3: a committed transaction is atomic and
survives a crash of the process at any instant (no half-written entry), several processes can share
the file (WAL mode, with a busy timeout), and it needs no dependency. A cell's result is numpy's
own .npy format (one structured record per cell), read back without unpickling anything.
"""
from __future__ import annotations

import functools
import hashlib
import io
import json
import os
import sqlite3
import struct
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from .errors import Fault, fault_reason, write_fault
from .gcpause import paused

FILE = Path(".cache") / "cells.sqlite"   # under the results folder
# Of the table and the encoding; a store of another version is emptied, not misread. 3: each row's checksum.
SCHEMA_VERSION = 3
SCHEMA = """
CREATE TABLE IF NOT EXISTS cells (
    key      TEXT PRIMARY KEY,   -- sha256 of `what`
    study    TEXT NOT NULL,
    numerics TEXT NOT NULL,
    what     TEXT NOT NULL,      -- canonical JSON of everything that determines the cell's numbers
    result   BLOB NOT NULL,      -- the result, numbers and arrays by name, as one .npy record
    checksum TEXT NOT NULL,      -- blake2b of key, what and result: a cell that fails it is never served
    created  REAL NOT NULL
)"""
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


def checksum(key: str, what_text: str, blob: bytes) -> str:
    """Of a row's identity and bytes: any change to the stored key, values or result shows in it. Each part
    is hashed with its length in front, so that no two rows' parts run together alike."""
    k, w, b = key.encode(), what_text.encode(), bytes(blob)
    framed = b"".join((_LENGTH(len(k)), k, _LENGTH(len(w)), w, _LENGTH(len(b)), b))
    return hashlib.blake2b(framed, digest_size=16).hexdigest()


_LENGTH = struct.Struct("<Q").pack   # a part's length, 8 bytes little-endian


def encode(result: dict) -> bytes:
    """One .npy record with a field per result (arrays as subarray fields): one header to read per cell."""
    return encode_many([result])[0]


def encode_many(results) -> list[bytes]:
    """encode() of each result, byte for byte, with one record array and one header per record type: the
    results of a chunk share their fields, and np.save of each cell alone took 30 us."""
    out, groups, scalar = [None] * len(results), {}, {}
    for i, r in enumerate(results):
        # Python scalars of the same names and types make the same record type; anything else (an array, a
        # numpy scalar) is typed by its own values.
        sig = (tuple(r), tuple(map(type, r.values())))
        if scalar.setdefault(sig, _SCALARS.issuperset(sig[1])):
            groups.setdefault(sig, []).append(i)
        else:
            groups.setdefault(_record_type(r), []).append(i)
    for sig, members in groups.items():
        dtype = sig if isinstance(sig, np.dtype) else _record_type(results[members[0]])
        if _all_scalar(dtype):
            records = np.array([tuple(results[i].values()) for i in members], dtype=dtype)
        else:
            records = np.zeros(len(members), dtype=dtype)
            for name in dtype.names:
                records[name] = [np.asarray(results[i][name]) for i in members]
        header, data, size = _npy_prefix(dtype), records.tobytes(), dtype.itemsize
        for k, i in enumerate(members):
            out[i] = header + data[k * size:(k + 1) * size]
    return out


_SCALARS = frozenset((float, int, bool))


def _record_type(result) -> np.dtype:
    values = {k: np.asarray(v) for k, v in result.items()}
    return np.dtype([(k, v.dtype, v.shape) for k, v in values.items()])


@functools.lru_cache(maxsize=256)
def _npy_prefix(dtype) -> bytes:
    """What np.save writes before the data of a 0-d array of `dtype` (magic, version, header)."""
    buf = io.BytesIO()
    np.save(buf, np.zeros((), dtype=dtype), allow_pickle=False)
    return buf.getvalue()[:-dtype.itemsize]


@functools.lru_cache(maxsize=1024)
def _npy_header(prefix: bytes):
    """(dtype, offset) of a .npy header, parsed by numpy's own reader, or None for a header version it
    reads only through np.load. Cells of a study share their header, and parsing it (a literal_eval)
    was 80 % of the time of assembling a large dataset."""
    f = io.BytesIO(prefix)
    version = np.lib.format.read_magic(f)
    readers = {(1, 0): np.lib.format.read_array_header_1_0, (2, 0): np.lib.format.read_array_header_2_0}
    if version not in readers:
        return None
    _, _, dtype = readers[version](f)
    return dtype, f.tell()


def decode(blob: bytes) -> dict:
    blob = bytes(blob)
    major = blob[6]   # .npy: magic (6 bytes), version (2), header length (2 bytes in 1.0, 4 after), header
    length = int.from_bytes(blob[8:10], "little") + 10 if major == 1 else int.from_bytes(blob[8:12], "little") + 12
    header = _npy_header(blob[:length])
    if header is None or header[0].hasobject:
        record = np.load(io.BytesIO(blob), allow_pickle=False)[()]
    else:
        record = np.frombuffer(blob, dtype=header[0], count=1, offset=header[1])[0]
        if _all_scalar(header[0]):   # one item() for the record, not one per field: a third of the cost
            return dict(zip(header[0].names, record.item()))
    return {k: (record[k].item() if record[k].ndim == 0 else record[k].copy()) for k in record.dtype.names}


@functools.lru_cache(maxsize=256)
def _all_scalar(dtype) -> bool:
    return all(dtype[name].shape == () and dtype[name].names is None for name in dtype.names)


class CellStore:
    """Cells of one results folder: get the cached ones, put finished ones (each put is one transaction).

    Safe to share between threads (one connection, its calls serialised by a lock: two drumflow.run calls
    in one notebook may share a store). Every row read is verified (verify); a failing row is never
    served: `get` drops it, counts it in `rejected`, and the caller recomputes it. Whatever SQLite itself
    cannot read or write becomes a StoreFault: one line, with the remedy.
    """

    def __init__(self, results, readonly=False, store=None):
        self.path = location(results, store)
        self.rejected = 0   # stored rows that failed their check, so far
        self._lock = threading.RLock()
        with self._faults(opening=True):
            if readonly:   # a dry run: nothing is created or written
                # Without a write-ahead log every cell is in the main file, and 'immutable' opens it without
                # creating the -shm file that a read of a WAL database otherwise makes.
                wal = self.path.with_name(self.path.name + "-wal").exists()
                self.db = sqlite3.connect(f"file:{self.path}?{'mode=ro' if wal else 'immutable=1'}", uri=True,
                                          timeout=TIMEOUT, check_same_thread=False)
                self.db.execute("SELECT count(*) FROM sqlite_master").fetchone()   # a file that is no database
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
        """WAL mode and the table, retried while another process holds the lock. SQLite answers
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
                    if self.db.execute("PRAGMA user_version").fetchone()[0] != SCHEMA_VERSION:
                        self.db.execute("DROP TABLE IF EXISTS cells")
                        self.db.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
                    self.db.execute(SCHEMA)
                    self.db.execute("COMMIT")
                except BaseException:
                    self.db.execute("ROLLBACK")
                    raise
                return
            except sqlite3.OperationalError as e:
                if "locked" not in str(e) or time.monotonic() > deadline:
                    raise
                time.sleep(0.02)
            finally:
                self.db.isolation_level = ""

    def get(self, keys) -> dict[str, dict]:
        """key -> result for the keys that are stored and pass their check; rows that fail it are deleted
        (in a writable store) and counted in `rejected`."""
        keys, out, bad = list(keys), {}, []
        with self._faults(), paused():
            for i in range(0, len(keys), KEYS_PER_QUERY):
                chunk = keys[i:i + KEYS_PER_QUERY]
                rows = self.db.execute(f"SELECT key, what, result, checksum FROM cells WHERE key IN "
                                       f"({','.join('?' * len(chunk))})", chunk).fetchall()
                for key, what, blob, check in rows:
                    result = verified(key, what, blob, check)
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
        now = time.time()
        rows = []
        entries = list(entries)
        blobs = encode_many([result for *_, result in entries])
        for (k, study, numerics, text, _), blob in zip(entries, blobs):
            rows.append((k, study, numerics, text, blob, checksum(k, text, blob), now))
        with self._faults(exit_code=1), self.db:
            self.db.executemany("INSERT OR REPLACE INTO cells VALUES (?, ?, ?, ?, ?, ?, ?)", rows)
        return len(rows)

    def keys(self) -> set[str]:
        with self._faults():
            return {k for (k,) in self.db.execute("SELECT key FROM cells")}

    def delete(self, keys) -> int:
        keys = list(keys)
        with self._faults(), self.db:
            for i in range(0, len(keys), KEYS_PER_QUERY):
                chunk = keys[i:i + KEYS_PER_QUERY]
                self.db.execute(f"DELETE FROM cells WHERE key IN ({','.join('?' * len(chunk))})", chunk)
        return len(keys)

    def check(self) -> tuple[int, int]:
        """(cells, cells failing their check), after SQLite's own quick_check of every page: a StoreFault
        when the file itself is damaged."""
        with self._faults():
            problems = [r for (r,) in self.db.execute("PRAGMA quick_check")]
            if problems != ["ok"]:
                raise sqlite3.DatabaseError(f"database disk image is malformed: {problems[0]}")
            n = bad = 0
            for key, what, blob, check in self.db.execute("SELECT key, what, result, checksum FROM cells"):
                n += 1
                bad += verified(key, what, blob, check) is None
            return n, bad

    def size(self) -> int:
        """Bytes on disk, the write-ahead log included."""
        return sum(p.stat().st_size for p in self.path.parent.glob(self.path.name + "*"))

    def compact(self):
        with self._faults():
            self.db.execute("VACUUM")   # in WAL mode it writes to the log, which the checkpoint then truncates
            self.db.execute("PRAGMA wal_checkpoint(TRUNCATE)")

    def close(self):
        with self._lock:
            self.db.close()


def verified(key, what, blob, check) -> dict | None:
    """A stored row's result, or None when any part of it fails: its checksum, its key against its own
    values, or its decoding."""
    try:
        if not isinstance(what, str) or not isinstance(check, str) or blob is None:
            return None
        if checksum(key, what, blob) != check or key_of(what) != key:
            return None
        return decode(blob)
    except Exception:   # a header that no longer parses: damaged in a way the checksum missed
        return None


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
