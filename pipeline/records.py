"""A cell's result in numpy's own .npy format, and the store's chunks of them (cells.py keeps the chunks).

A result is a dict of numbers and arrays; its .npy file is one structured record with a field per name, read
back without unpickling anything. A chunk is the cells of one commit of one record type: the record type's
header once, the records end to end, the keys and the what texts packed, and one checksum over all of it. A
cell is served from a chunk only when the chunk passes its checksum and decodes and holds the cell's own key
at the cell's place (`served`).
"""
from __future__ import annotations

import functools
import hashlib
import io
import struct
import zlib
from typing import Callable, NamedTuple

import numpy as np


def checksum(*parts) -> str:
    """blake2b of the parts (text as UTF-8), each with its length in front, so that no two sets of parts run
    together alike: any change to a stored chunk's identity or bytes shows in it."""
    framed = []
    for part in parts:
        b = part.encode() if isinstance(part, str) else bytes(part)
        framed += (_LENGTH(len(b)), b)
    return hashlib.blake2b(b"".join(framed), digest_size=16).hexdigest()


_LENGTH = struct.Struct("<Q").pack   # a part's length, 8 bytes little-endian


def pack_texts(texts) -> bytes:
    """Texts as one blob: their UTF-8 lengths (uint32), then their bytes end to end."""
    encoded = [t.encode() for t in texts]
    return np.fromiter(map(len, encoded), np.uint32, len(encoded)).tobytes() + b"".join(encoded)


def unpack_texts(blob: bytes, n: int) -> list[str]:
    """pack_texts' texts back; ValueError for a blob that does not hold n of them."""
    lengths = np.frombuffer(blob, np.uint32, n)
    ends = (4 * n + np.cumsum(lengths, dtype=np.int64)).tolist()
    if (ends[-1] if n else 4 * n) != len(blob):
        raise ValueError("packed texts of the wrong length")
    starts = [4 * n, *ends[:-1]]
    return [blob[a:b].decode() for a, b in zip(starts, ends)]


def encode_many(results) -> list[bytes]:
    """Each result's .npy file: np.save of its record alone (a field per name, arrays as subarray fields),
    byte for byte, header and record as a chunk holds them."""
    out = [None] * len(results)
    for members, header, records in record_groups(results):
        size = len(records) // len(members)
        for k, i in enumerate(members):
            out[i] = header + records[k * size:(k + 1) * size]
    return out


def record_groups(results) -> list[tuple[list[int], bytes, bytes]]:
    """(members, header, records) for each record type among the results: the indices of the results of that
    type, the .npy header of a 0-d array of it, and their records end to end, with one record array per
    type (the results of a chunk share their fields, and np.save of each cell alone took 30 us)."""
    by_names, out, mixed = {}, [], []
    for i, r in enumerate(results):
        by_names.setdefault(tuple(r), []).append(i)
    for names, members in by_names.items():
        columns = [[results[i][name] for i in members] for name in names]
        # Python scalars of one type in each field make one record type, column by column.
        if names and all(len(t) == 1 and t <= _SCALARS for t in (set(map(type, c)) for c in columns)):
            dtype = _record_type(results[members[0]])
            records = np.zeros(len(members), dtype=dtype)
            for name, column in zip(names, columns):
                records[name] = column
            out.append((members, _npy_prefix(dtype), records.tobytes()))
        else:
            mixed += members
    # Anything else (an array, a numpy scalar, a field of two types) is typed by each result's own values.
    groups = {}
    for i in mixed:
        groups.setdefault(_record_type(results[i]), []).append(i)
    for dtype, members in groups.items():
        records = np.zeros(len(members), dtype=dtype)
        for name in dtype.names:
            records[name] = [np.asarray(results[i][name]) for i in members]
        out.append((members, _npy_prefix(dtype), records.tobytes()))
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


CHUNK_COLUMNS = "study, numerics, n, header, records, keys, what, checksum"   # a chunk's row, in order


def write_chunk(study, numerics, keys, whats, header, records) -> tuple:
    """The CHUNK_COLUMNS of the cells `keys` (with their what texts) of one record type: read_chunk's inverse."""
    packed, what = pack_texts(keys), zlib.compress(pack_texts(whats), 1)
    return study, numerics, len(keys), header, records, packed, what, checksum(study, numerics, header, records,
                                                                               packed, what)


class Chunk(NamedTuple):
    """A verified chunk: its cells' keys in order, result(slot), and what() (their texts, unpacked on demand)."""
    study: str
    numerics: str
    keys: list
    result: Callable
    what: Callable


def read_chunk(study, numerics, n, header, records, keys, what, check) -> Chunk | None:
    """A stored chunk, or None when any part of it fails: its checksum, its packing or its header."""
    try:
        if checksum(study, numerics, header, records, keys, what) != check:
            return None
        keys, header, records = unpack_texts(bytes(keys), n), bytes(header), bytes(records)
        size = len(records) // n if n else 0
        if size * n != len(records):
            return None
        parsed = _npy_header(header)
        if parsed is not None and parsed[1] == len(header) and not parsed[0].hasobject \
                and parsed[0].itemsize == size and _all_scalar(parsed[0]):
            names, rows = parsed[0].names, np.frombuffer(records, parsed[0], n).tolist()
            result = lambda slot: dict(zip(names, rows[slot]))   # noqa: E731 -- one item() a chunk, not one a cell
        else:
            result = lambda slot: decode(header + records[slot * size:(slot + 1) * size])   # noqa: E731
        return Chunk(study, numerics, keys, result,
                     functools.lru_cache(maxsize=1)(lambda: unpack_texts(zlib.decompress(what), n)))
    except Exception:   # a packing or header that no longer parses: damaged in a way the checksum missed
        return None


def served(chunk: Chunk | None, key: str, slot: int) -> dict | None:
    """The result at `slot` of a verified chunk, if the key stored there is `key`; else None."""
    try:
        if chunk is None or not 0 <= slot < len(chunk.keys) or chunk.keys[slot] != key:
            return None
        return chunk.result(slot)
    except Exception:
        return None
