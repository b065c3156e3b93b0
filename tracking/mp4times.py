"""MP4 presentation timestamps: rewrite a file's sample table so frames carry real times.

OpenCV's MP4 writer is constant-rate; a camera that drops frames leaves gaps in the
presentation timestamps. :func:`set_frame_times` rewrites the video track's ``stts`` table (and
the durations) in place so sample k is presented at the given time.
"""
from __future__ import annotations

import struct
from pathlib import Path
from typing import Sequence

import numpy as np


def set_frame_times(path: str | Path, times: Sequence[float], timescale: int) -> None:
    """Rewrite the video track's time-to-sample table (``stts``) of an MP4 so that sample k is
    presented at ``times[k] - times[0]`` s (rounded to 1/``timescale`` s).

    OpenCV's MP4 writer puts ``moov`` after ``mdat``, so growing ``moov`` moves no sample
    data; the box sizes on the path to ``stts`` are fixed up.
    """
    path = Path(path)
    data = bytearray(path.read_bytes())
    times = np.asarray(times, dtype=float)
    ticks = np.round((times - times[0]) * timescale).astype(np.int64)
    deltas = np.diff(ticks)
    last = int(np.median(deltas)) if len(deltas) else 1
    deltas = np.append(deltas, last)
    # Run-length encode the deltas.
    entries: list[tuple[int, int]] = []
    for d in deltas:
        if entries and entries[-1][1] == d:
            entries[-1] = (entries[-1][0] + 1, int(d))
        else:
            entries.append((1, int(d)))
    chain = _find_path(data, 0, len(data), [b"moov", b"trak", b"mdia", b"minf", b"stbl", b"stts"])
    if chain is None:
        raise ValueError(f"{path}: no video sample table found")
    stts_off, stts_size = chain[-1]
    mdat = _find_path(data, 0, len(data), [b"mdat"])
    moov = chain[0]
    if mdat is not None and mdat[0][0] > moov[0]:
        raise ValueError(f"{path}: moov before mdat, cannot grow it in place")
    new = struct.pack(">I4sII", 0, b"stts", 0, len(entries)) + b"".join(
        struct.pack(">II", c, d) for c, d in entries)
    new = struct.pack(">I", len(new)) + new[4:]
    growth = len(new) - stts_size
    data[stts_off:stts_off + stts_size] = new
    for off, size in chain[:-1]:
        struct.pack_into(">I", data, off, size + growth)
    # Durations: the media header (track timescale) and, in the movie timescale, the movie and
    # track headers and the edit list, which would otherwise cut the presentation short.
    total = int(deltas.sum())
    _set_duration(data, [b"moov", b"trak", b"mdia", b"mdhd"], 24, timescale, total)
    mvhd = _find_path(data, 0, len(data), [b"moov", b"mvhd"])
    movie_scale = struct.unpack_from(">I", data, mvhd[-1][0] + 20)[0] if mvhd else 1000
    movie_total = int(round(total / timescale * movie_scale))
    _set_duration(data, [b"moov", b"mvhd"], 24, None, movie_total)
    _set_duration(data, [b"moov", b"trak", b"tkhd"], 28, None, movie_total)
    _set_duration(data, [b"moov", b"trak", b"edts", b"elst"], 16, None, movie_total)
    path.write_bytes(bytes(data))


def _set_duration(data: bytearray, names: list[bytes], offset: int, timescale: int | None,
                  duration: int) -> None:
    """Write a version-0 box's 32-bit duration at ``offset`` (and timescale just before it)."""
    found = _find_path(data, 0, len(data), names)
    if found is None:
        return
    off = found[-1][0]
    if data[off + 8] != 0:       # version 1 boxes (64-bit fields) are not written by OpenCV
        return
    if timescale is not None:
        struct.pack_into(">I", data, off + offset - 4, timescale)
    struct.pack_into(">I", data, off + offset, duration)


def _find_path(data: bytearray, start: int, end: int, names: list[bytes]):
    """Offsets and sizes of the boxes along ``names`` (first match at each level), or None."""
    out = []
    lo, hi = start, end
    for depth, name in enumerate(names):
        found = None
        pos = lo
        while pos + 8 <= hi:
            size, kind = struct.unpack_from(">I4s", data, pos)
            if size < 8:
                break
            if kind == name:
                found = (pos, size)
                break
            pos += size
        if found is None:
            return None
        out.append(found)
        lo, hi = found[0] + 8, found[0] + found[1]
    return out
