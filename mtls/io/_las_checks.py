"""Checks of a LAS/LAZ file's sizes against the file, before laspy and lazrs read it.

laspy loops over the VLR and extended-VLR counts a header announces, and lazrs allocates the
points, chunks and layers its headers announce before it reads them: a one-byte change can make
either spin for minutes or ask for gigabytes. Every count and offset is therefore checked
against the file size first (the fuzz tests, ``tests/fuzz``, mutate such fields).
"""

from __future__ import annotations

import struct
from pathlib import Path
from typing import Any

from mtls.errors import DataFormatError

__all__ = ["LAZ_MAX_EXPANSION", "check_raw_header", "check_parsed_header"]

#: a LAZ file's points take at most this many times their compressed bytes (LASzip reaches 5-15)
LAZ_MAX_EXPANSION = 100


def check_parsed_header(path: Path, header: Any, size: int) -> None:
    """The point count, extended VLRs and (LAZ) chunk table and layers of a header laspy parsed."""
    if header.are_points_compressed:
        need = header.point_count * header.point_format.size
        room = size - header.offset_to_point_data
        if need > LAZ_MAX_EXPANSION * max(room, 0) + (1 << 20):
            raise DataFormatError(
                f"the header announces {header.point_count} points ({need} bytes), more than "
                f"{LAZ_MAX_EXPANSION} times the {room} compressed bytes can hold", path=path, offset=107)
    else:
        need = header.offset_to_point_data + header.point_count * header.point_format.size
        if size < need:
            raise DataFormatError(f"truncated: the header announces {header.point_count} points ({need} bytes in "
                                  f"all) but the file ends at byte {size}", path=path, offset=size)
    _check_evlrs(path, header, size)
    if header.are_points_compressed:
        _check_laz_chunk_table(path, header, size)


def _check_laz_chunk_table(path: Path, header: Any, size: int) -> None:
    """Validate the LAZ chunk-table pointer and chunk count before lazrs sees the file.

    lazrs aborts the whole process (a failed allocation) on a cut or shifted chunk
    table instead of raising, so its location, version and count are checked here.
    """

    start = int(header.offset_to_point_data)
    evlr_start = int(getattr(header, "start_of_first_evlr", 0) or 0)
    end = evlr_start if evlr_start > start else size
    with path.open("rb") as fh:
        fh.seek(start)
        raw = fh.read(8)
        if len(raw) < 8:
            raise DataFormatError("truncated: no LAZ chunk-table pointer after the header", path=path, offset=size)
        (table,) = struct.unpack("<q", raw)
        if table == -1:  # written by a streaming compressor: the pointer is in the last 8 bytes
            fh.seek(max(end - 8, 0))
            (table,) = struct.unpack("<q", fh.read(8))
        if not start + 8 <= table <= end - 8:
            raise DataFormatError(
                f"corrupt or truncated LAZ: the chunk table is said to start at byte {table}, outside the point "
                f"data (bytes {start + 8}..{end})", path=path, offset=start,
            )
        fh.seek(table)
        version, n_chunks = struct.unpack("<II", fh.read(8))
    if version != 0 or n_chunks > header.point_count + 1 or (header.point_count > 0 and n_chunks == 0):
        raise DataFormatError(
            f"corrupt LAZ chunk table (version {version}, {n_chunks} chunks for {header.point_count} points)",
            path=path, offset=table,
        )
    _check_laz_layers(path, header, start + 8, table, n_chunks)


#: layers of each LASzip 1.4 item type (10 point14: 9 streams; 11 RGB14: 1; 12 RGBNIR14: 2; 13 wave packet14: 1;
#: 14 byte14: one per byte)
_LAYERS = {10: 9, 11: 1, 12: 2, 13: 1}


def _check_laz_layers(path: Path, header: Any, first: int, table: int, n_chunks: int) -> None:
    """Walk the layered chunks of a LAZ 1.4 file (point formats 6-10): their layer sizes must fit the data.

    lazrs allocates each layer at the size its chunk announces, before reading it: a damaged
    size of 4 GB costs seconds and gigabytes before the read fails.
    """
    vlr = next((v for v in header.vlrs if getattr(v, "user_id", "") == "laszip encoded"), None)
    data = bytes(vlr.record_data) if vlr is not None else b""
    if len(data) >= 16:
        (chunk_size,) = struct.unpack_from("<I", data, 12)
        if chunk_size != 0xFFFFFFFF and chunk_size > max(header.point_count, 1 << 20):
            raise DataFormatError(f"corrupt LAZ: chunks of {chunk_size} points for {header.point_count} points",
                                  path=path)
    if len(data) < 34 or struct.unpack_from("<H", data, 0)[0] != 3:  # not the layered chunked compressor
        return
    (n_items,) = struct.unpack_from("<H", data, 32)
    items = [struct.unpack_from("<HHH", data, 34 + 6 * k) for k in range(n_items) if 34 + 6 * k + 6 <= len(data)]
    n_layers = sum(_LAYERS.get(kind, size if kind == 14 else 1) for kind, size, _ in items)
    record = sum(size for _, size, _ in items)
    pos = first
    with path.open("rb") as fh:
        for _ in range(n_chunks):
            if pos >= table:
                break
            fh.seek(pos + record)
            raw = fh.read(4 + 4 * n_layers)
            if len(raw) < 4 + 4 * n_layers:
                raise DataFormatError("corrupt LAZ: a chunk's layer table is cut", path=path, offset=pos)
            sizes = struct.unpack(f"<I{n_layers}I", raw)[1:]
            end = pos + record + len(raw) + sum(sizes)
            if end > table:
                raise DataFormatError(f"corrupt LAZ: a chunk's layers announce {sum(sizes)} bytes, beyond the "
                                      f"point data (it would end at byte {end}, the chunk table is at {table})",
                                      path=path, offset=pos + record + 4)
            pos = end


def _check_evlrs(path: Path, header: Any, size: int) -> None:
    """LAS 1.4 extended VLRs follow the points; laspy reads a cut one silently."""
    n = int(getattr(header, "number_of_evlrs", 0) or 0)
    pos = int(getattr(header, "start_of_first_evlr", 0) or 0)
    if n == 0 or pos == 0:
        return

    with path.open("rb") as fh:
        for k in range(n):
            fh.seek(pos)
            head = fh.read(60)
            if len(head) < 60:
                raise DataFormatError(f"truncated: extended VLR {k} header at byte {pos} is cut", path=path,
                                      offset=size)
            (length,) = struct.unpack_from("<Q", head, 20)
            pos += 60 + length
            if pos > size:
                raise DataFormatError(
                    f"truncated: extended VLR {k} ends at byte {pos}, the file at byte {size}", path=path, offset=size
                )


def check_raw_header(path: Path, size: int) -> None:
    """The magic and the header's sizes against the file size, before laspy loops over or allocates anything."""
    with path.open("rb") as fh:
        head = fh.read(375)
    if head[:4] != b"LASF":
        raise DataFormatError(f"not a LAS/LAZ file: starts with {head[:4]!r}, expected b'LASF'", path=path, offset=0)
    if len(head) < 227:
        raise DataFormatError(f"truncated: the LAS header needs 227 bytes, the file has {len(head)}", path=path,
                              offset=len(head))
    header_size, offset_points, n_vlrs = struct.unpack_from("<HII", head, 94)
    if header_size < 227 or header_size > size:
        raise DataFormatError(f"header size {header_size} is outside 227..{size} (the file size)", path=path,
                              offset=94)
    if not header_size <= offset_points <= size:
        raise DataFormatError(f"offset to point data {offset_points} is outside {header_size}..{size}", path=path,
                              offset=96)
    if n_vlrs * 54 > offset_points - header_size:  # every VLR header is 54 bytes, between header and points
        raise DataFormatError(f"{n_vlrs} VLRs announced, but only {offset_points - header_size} bytes lie between "
                              f"the header and the points ({n_vlrs * 54} needed)", path=path, offset=100)
    if head[25] >= 4 and header_size >= 375 and len(head) >= 247:  # LAS 1.4: extended VLRs after the points
        start_evlr, n_evlrs = struct.unpack_from("<QI", head, 235)  # 60-byte headers each
        if n_evlrs and (start_evlr < offset_points or start_evlr + 60 * n_evlrs > size):
            raise DataFormatError(f"{n_evlrs} extended VLRs announced from byte {start_evlr}: they do not fit the "
                                  f"{size}-byte file", path=path, offset=243)
