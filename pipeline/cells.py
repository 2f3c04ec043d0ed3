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
import sqlite3
import time
from pathlib import Path

import numpy as np

FILE = Path(".cache") / "cells.sqlite"   # under the results folder
SCHEMA_VERSION = 2   # of the table and the encoding; a store of another version is emptied, not misread
SCHEMA = """
CREATE TABLE IF NOT EXISTS cells (
    key      TEXT PRIMARY KEY,   -- sha256 of `what`
    study    TEXT NOT NULL,
    numerics TEXT NOT NULL,
    what     TEXT NOT NULL,      -- canonical JSON of everything that determines the cell's numbers
    result   BLOB NOT NULL,      -- the result, numbers and arrays by name, as one .npy record
    created  REAL NOT NULL
)"""
TIMEOUT = 60.0   # seconds a process waits for another one's lock on the store
BATCH = 500   # keys per SELECT (SQLite's default limit on host parameters is 999)


def cell_key(what: dict) -> str:
    return hashlib.sha256(json.dumps(what, sort_keys=True).encode()).hexdigest()[:32]


def encode(result: dict) -> bytes:
    """One .npy record with a field per result (arrays as subarray fields): one header to read per cell."""
    values = {k: np.asarray(v) for k, v in result.items()}
    record = np.zeros((), dtype=[(k, v.dtype, v.shape) for k, v in values.items()])
    for k, v in values.items():
        record[k] = v
    buf = io.BytesIO()
    np.save(buf, record, allow_pickle=False)
    return buf.getvalue()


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
    return {k: (record[k].item() if record[k].ndim == 0 else record[k].copy()) for k in record.dtype.names}


class CellStore:
    """Cells of one results folder: get the cached ones, put finished ones (each put is one transaction)."""

    def __init__(self, results, readonly=False):
        self.path = Path(results) / FILE
        if readonly:   # a dry run: nothing is created or written
            # Without a write-ahead log every cell is in the main file, and 'immutable' opens it without
            # creating the -shm file that a read of a WAL database otherwise makes.
            wal = self.path.with_name(self.path.name + "-wal").exists()
            self.db = sqlite3.connect(f"file:{self.path}?{'mode=ro' if wal else 'immutable=1'}", uri=True, timeout=TIMEOUT)
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.db = sqlite3.connect(self.path, timeout=TIMEOUT)
        self._initialise()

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
        """key -> result for the keys that are stored."""
        keys, out = list(keys), {}
        for i in range(0, len(keys), BATCH):
            chunk = keys[i:i + BATCH]
            rows = self.db.execute(f"SELECT key, result FROM cells WHERE key IN ({','.join('?' * len(chunk))})",
                                   chunk)
            out.update((k, decode(blob)) for k, blob in rows)
        return out

    def put(self, entries) -> int:
        """Store (key, study, numerics, what, result) entries in one transaction; returns how many."""
        now = time.time()
        rows = [(k, study, numerics, json.dumps(what, sort_keys=True), encode(result), now)
                for k, study, numerics, what, result in entries]
        with self.db:
            self.db.executemany("INSERT OR REPLACE INTO cells VALUES (?, ?, ?, ?, ?, ?)", rows)
        return len(rows)

    def keys(self) -> set[str]:
        return {k for (k,) in self.db.execute("SELECT key FROM cells")}

    def delete(self, keys) -> int:
        keys = list(keys)
        with self.db:
            for i in range(0, len(keys), BATCH):
                chunk = keys[i:i + BATCH]
                self.db.execute(f"DELETE FROM cells WHERE key IN ({','.join('?' * len(chunk))})", chunk)
        return len(keys)

    def size(self) -> int:
        """Bytes on disk, the write-ahead log included."""
        return sum(p.stat().st_size for p in self.path.parent.glob(self.path.name + "*"))

    def compact(self):
        self.db.execute("VACUUM")   # in WAL mode it writes to the log, which the checkpoint then truncates
        self.db.execute("PRAGMA wal_checkpoint(TRUNCATE)")

    def close(self):
        self.db.close()


class NoStore:
    """--no-cache: nothing is read and nothing is written."""

    path = None

    def get(self, keys):
        return {}

    def put(self, entries):
        return 0

    def close(self):
        pass
