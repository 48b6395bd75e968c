"""Damage a recorded bag where it hurts: inside a chunk (its CRC and compression break), not in
the index records between chunks, which a front-to-back reader does not need."""
from __future__ import annotations

from pathlib import Path

from mcap.reader import make_reader


def corrupt_chunk(mcap_file: Path, after_s: float = 0.0) -> tuple[float, float]:
    """Flip 64 bytes in the middle of the first chunk whose messages start ``after_s`` or
    more after the file's first message; that chunk's (start, end) log times in s."""
    with open(mcap_file, 'rb') as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    first = min(c.message_start_time for c in chunks)
    chunk = next(c for c in sorted(chunks, key=lambda c: c.message_start_time)
                 if c.message_start_time - first >= after_s * 1e9)
    raw = bytearray(mcap_file.read_bytes())
    middle = chunk.chunk_start_offset + chunk.chunk_length // 2
    for k in range(middle, middle + 64):
        raw[k] ^= 0x5A
    mcap_file.write_bytes(bytes(raw))
    return chunk.message_start_time / 1e9, chunk.message_end_time / 1e9
