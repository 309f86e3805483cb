"""PC2 point caches, the format Blender's Mesh Cache modifier reads: write, read and merge.

A baked stack renders from its cache with no Python at all. The file is little-endian:

    char[12]  b"POINTCACHE2\\0"
    int32     version (1)
    int32     number of points
    float32   start frame
    float32   sample rate (frames between two samples)
    int32     number of samples
    float32   x, y, z per point per sample

``Writer`` streams frames to a temporary file beside the target and renames it over the
target only when closed, so a cancelled or failed bake leaves any previous cache untouched.
This module has no ``bpy`` and is loaded on its own (by path) by the headless script's
``--merge``, so it imports nothing from the add-on.
"""

from __future__ import annotations

import os
import re
import secrets
import socket
from dataclasses import dataclass

import numpy as np

MAGIC = b"POINTCACHE2\0"
VERSION = 1
#: The header's fields after the magic, as one little-endian record.
_FIELDS = np.dtype([("version", "<i4"), ("points", "<i4"), ("start", "<f4"), ("rate", "<f4"), ("samples", "<i4")])
HEADER_SIZE = len(MAGIC) + _FIELDS.itemsize  # 32
_FLOAT = np.dtype("<f4")
_INT32_MAX = 2**31 - 1
#: Merging copies this many bytes of samples at a time.
_COPY_BYTES = 1 << 26


@dataclass(frozen=True)
class Header:
    """What a PC2 file says about itself; ``frame(i)`` is the scene frame of sample ``i``."""

    points: int
    start: float
    rate: float
    samples: int

    def frame(self, index: int) -> float:
        return self.start + index * self.rate

    @property
    def end(self) -> float:
        """Frame of the last sample."""
        return self.frame(self.samples - 1)

    @property
    def data_bytes(self) -> int:
        return self.samples * self.points * 3 * _FLOAT.itemsize


def _pack(points: int, start: float, rate: float, samples: int) -> bytes:
    fields = np.array([(VERSION, points, start, rate, samples)], dtype=_FIELDS)
    return MAGIC + fields.tobytes()


def _unpack(raw: bytes, name: str) -> Header:
    if len(raw) < HEADER_SIZE or raw[:len(MAGIC)] != MAGIC:
        raise ValueError(f"{name}: not a PC2 point cache (no POINTCACHE2 header)")
    fields = np.frombuffer(raw[len(MAGIC):HEADER_SIZE], dtype=_FIELDS)[0]
    if int(fields["version"]) != VERSION:
        raise ValueError(f"{name}: PC2 version {int(fields['version'])} is not supported (only {VERSION})")
    header = Header(int(fields["points"]), float(fields["start"]), float(fields["rate"]), int(fields["samples"]))
    if header.points <= 0 or header.samples <= 0:
        raise ValueError(f"{name}: PC2 header has {header.points} points and {header.samples} samples (both must be > 0)")
    if not (np.isfinite(header.start) and np.isfinite(header.rate) and header.rate > 0):
        raise ValueError(f"{name}: PC2 header has start frame {header.start} and sample rate {header.rate}")
    return header


def read_header(path: str | os.PathLike) -> Header:
    """The header of a PC2 file, checked against the file's size."""
    name = os.fspath(path)
    with open(path, "rb") as f:
        header = _unpack(f.read(HEADER_SIZE), name)
    size = os.path.getsize(path)
    if size != HEADER_SIZE + header.data_bytes:
        raise ValueError(f"{name}: {size} bytes, but its header ({header.samples} samples of {header.points} points) "
                         f"needs {HEADER_SIZE + header.data_bytes}: the file is truncated or damaged")
    return header


def read(path: str | os.PathLike) -> tuple[Header, np.ndarray]:
    """The header and every sample as a read-only memory map of shape (samples, points, 3)."""
    header = read_header(path)
    data = np.memmap(path, dtype=_FLOAT, mode="r", offset=HEADER_SIZE, shape=(header.samples, header.points, 3))
    return header, data


def read_frame(path: str | os.PathLike, frame: float) -> np.ndarray:
    """Positions (points, 3) of the sample at scene frame ``frame``, reading only that sample."""
    header = read_header(path)
    index = (frame - header.start) / header.rate
    nearest = int(round(index))
    if abs(index - nearest) > 1e-4 or not 0 <= nearest < header.samples:
        raise ValueError(f"{os.fspath(path)}: no sample at frame {frame:g} (samples at {header.start:g}.."
                         f"{header.end:g} every {header.rate:g})")
    offset = HEADER_SIZE + nearest * header.points * 3 * _FLOAT.itemsize
    return np.fromfile(path, dtype=_FLOAT, count=header.points * 3, offset=offset).reshape(header.points, 3)


class Writer:
    """Streams samples to ``path``: ``add`` one frame (points, 3) or a block (k, points, 3) at a
    time, then ``close``. Until then the data lives in a hidden temporary file in the same
    folder; ``close`` renames it over ``path`` (``os.replace``: atomic), ``abort`` deletes it.
    As a context manager it closes on success and aborts on any exception."""

    def __init__(self, path: str | os.PathLike, points: int, start: float = 1.0, rate: float = 1.0):
        if isinstance(points, bool) or not isinstance(points, (int, np.integer)) or not 0 < points <= _INT32_MAX // 3:
            raise ValueError(f"point cache: number of points must be a whole number > 0, not {points!r}")
        if not np.isfinite(start) or not (np.isfinite(rate) and rate > 0):
            raise ValueError(f"point cache: start frame must be finite and sample rate > 0, not {start!r} and {rate!r}")
        self.path = os.fspath(path)
        self.points, self.start, self.rate = int(points), float(start), float(rate)
        self.samples = 0
        folder, base = os.path.split(os.path.abspath(self.path))
        _drop_left_behind(folder, base)
        self.temp_path = os.path.join(folder, f".{base}.{_HOST}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
        try:
            self._file = open(self.temp_path, "xb")  # honours the umask, unlike mkstemp's 0600
            self._file.write(_pack(self.points, self.start, self.rate, 0))
        except OSError as exc:  # name the target, not the temporary file
            self.abort()
            raise type(exc)(exc.errno, exc.strerror, self.path) from None

    def add(self, positions: np.ndarray):
        """Append one sample (points, 3) or several (k, points, 3), stored as float32."""
        if self._file is None:
            raise ValueError(f"point cache {self.path}: already closed")
        block = np.asarray(positions)
        if block.shape == (self.points, 3):
            block = block[None]
        if block.ndim != 3 or block.shape[1:] != (self.points, 3):
            raise ValueError(f"point cache {self.path}: a frame must have shape ({self.points}, 3), not {np.shape(positions)}")
        block = np.ascontiguousarray(block, dtype=_FLOAT)
        if not np.isfinite(block).all():
            raise ValueError(f"point cache {self.path}: a frame from {self.next_frame:g} on has NaN or infinite positions")
        if self.samples + len(block) > _INT32_MAX:
            raise ValueError(f"point cache {self.path}: more than {_INT32_MAX} samples")
        try:
            self._file.write(block.tobytes())
        except OSError as exc:  # a full disk: name the cache, not just the error
            raise type(exc)(exc.errno, exc.strerror, self.path) from None
        self.samples += len(block)

    @property
    def next_frame(self) -> float:
        """The scene frame the next added sample will have."""
        return self.start + self.samples * self.rate

    def close(self):
        """Write the sample count and move the file into place. With no sample the cache would
        be unreadable (Mesh Cache refuses it), so that aborts with a ValueError instead."""
        if self._file is None:
            return
        if self.samples == 0:
            self.abort()
            raise ValueError(f"point cache {self.path}: no frame was written, so nothing was saved")
        try:
            self._file.seek(0)
            self._file.write(_pack(self.points, self.start, self.rate, self.samples))
            self._file.flush()
            os.fsync(self._file.fileno())
            self._file.close()
            self._file = None
            os.replace(self.temp_path, self.path)
        except OSError as exc:
            self.abort()
            raise type(exc)(exc.errno, exc.strerror, self.path) from None
        except BaseException:
            self.abort()
            raise

    def abort(self):
        """Drop what was written; the file at ``path`` (if any) stays as it was."""
        if getattr(self, "_file", None) is not None:
            self._file.close()
            self._file = None
        if os.path.exists(self.temp_path):
            os.unlink(self.temp_path)

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        else:
            self.abort()
        return False


_HOST = re.sub(r"[^A-Za-z0-9-]", "-", socket.gethostname()) or "host"


def _drop_left_behind(folder: str, base: str) -> None:
    """Delete the temporary files of ``base`` that killed writers left in ``folder`` (a farm's
    killed task: one hidden file of up to a whole cache each, never removed): those of this
    machine whose process is gone (another machine's may be writing still). POSIX only: on Windows
    ``os.kill`` terminates the process it is given."""
    if os.name != "posix":
        return
    prefix = f".{base}.{_HOST}."
    try:
        names = [e.name for e in os.scandir(folder) if e.name.startswith(prefix) and e.name.endswith(".tmp")]
    except OSError:
        return
    for name in names:
        pid = name[len(prefix):].split(".", 1)[0]
        if not pid.isdigit() or int(pid) == os.getpid():
            continue
        try:
            os.kill(int(pid), 0)
        except ProcessLookupError:
            try:
                os.unlink(os.path.join(folder, name))
            except OSError:
                pass
        except OSError:  # alive, another user's
            pass


def write(path: str | os.PathLike, frames: np.ndarray, start: float = 1.0, rate: float = 1.0):
    """Write every sample of ``frames`` (samples, points, 3) at once (atomically, as ``Writer``)."""
    frames = np.asarray(frames)
    if frames.ndim != 3 or frames.shape[2] != 3 or 0 in frames.shape:
        raise ValueError(f"point cache {os.fspath(path)}: frames must have shape (samples, points, 3), not {frames.shape}")
    with Writer(path, frames.shape[1], start, rate) as writer:
        writer.add(frames)


def check_chunks(chunks: list[str | os.PathLike]) -> list[tuple[str, Header]]:
    """The chunks' names and headers in frame order, once they are known to form one cache:
    the same point count and sample rate, each starting one sample after the previous ends."""
    if not chunks:
        raise ValueError("merge: no chunk given")
    found = sorted(((os.fspath(c), read_header(c)) for c in chunks), key=lambda nh: nh[1].start)
    first_name, first = found[0]
    for name, header in found[1:]:
        if header.points != first.points:
            raise ValueError(f"merge: {name} has {header.points} points but {first_name} has {first.points}: "
                             "chunks of one cache come from the same mesh")
        if header.rate != first.rate:
            raise ValueError(f"merge: {name} has sample rate {header.rate:g} but {first_name} has {first.rate:g}")
    for (prev_name, prev), (name, header) in zip(found, found[1:]):
        expected = prev.end + prev.rate
        slack = 1e-3 * prev.rate
        if header.start < expected - slack:
            raise ValueError(f"merge: chunks overlap: {name} starts at frame {header.start:g} but {prev_name} "
                             f"already covers frames {prev.start:g}-{prev.end:g}")
        if header.start > expected + slack:
            raise ValueError(f"merge: chunks leave a gap: {prev_name} ends at frame {prev.end:g} and the next, "
                             f"{name}, starts at {header.start:g} (no chunk has frames {expected:g}-"
                             f"{header.start - prev.rate:g})")
    return found


def merge(chunks: list[str | os.PathLike], output: str | os.PathLike) -> Header:
    """Concatenate chunk caches in frame order into ``output`` (atomically), refusing chunks that
    overlap, leave gaps or differ in point count or sample rate. The samples are copied as they
    are, so the result has exactly the bytes of the same frames written at once."""
    found = check_chunks(chunks)
    first = found[0][1]
    per_block = max(1, _COPY_BYTES // (first.points * 3 * _FLOAT.itemsize))
    with Writer(output, first.points, first.start, first.rate) as writer:
        for name, _ in found:
            _, data = read(name)
            for i in range(0, len(data), per_block):
                writer.add(data[i:i + per_block])
            del data
    return read_header(output)
