"""Modbus register codec: point values ↔ 16-bit holding registers, and block planning.

Pure functions, no IO; used by ``ModbusDevice`` and the simulated inverter. Bytes within a register
are big-endian (Modbus); ``word_order`` big puts the high word first (ABCD), little the low word
first (CDAB). Integer types are scaled (engineering = raw · scale + offset).
"""

from __future__ import annotations

import struct

from adapters.points import Point, from_raw, to_raw

_FMT = {"REAL": ">f", "LREAL": ">d", "INT": ">h", "UINT": ">H", "DINT": ">i", "UDINT": ">I",
        "BOOL": ">H"}
MAX_WRITE_REGISTERS = 123  # FC16 limit
MAX_READ_REGISTERS = 125  # FC3 limit


def encode(point: Point, value: float | bool | int) -> list[int]:
    """Engineering value → registers (caller has checked range with ``points.refusal``)."""
    raw = to_raw(point, value)
    data = struct.pack(_FMT[point.type], int(raw) if point.is_integer else float(raw))
    words = [int.from_bytes(data[i:i + 2], "big") for i in range(0, len(data), 2)]
    return words[::-1] if point.word_order == "little" else words


def decode(point: Point, registers: list[int]) -> float | bool:
    """Registers → engineering value."""
    words = list(registers[: point.n_registers])
    if point.word_order == "little":
        words = words[::-1]
    data = b"".join(int(w).to_bytes(2, "big") for w in words)
    (raw,) = struct.unpack(_FMT[point.type], data)
    return from_raw(point, raw)


def plan_blocks(items: list[tuple[int, list[int]]], limit: int) -> list[tuple[int, list[int]]]:
    """Merge (address, registers) items into contiguous blocks of at most ``limit`` registers.

    Items are sorted by address; an item is never split across blocks."""
    blocks: list[tuple[int, list[int]]] = []
    for address, regs in sorted(items, key=lambda it: it[0]):
        if blocks:
            start, cur = blocks[-1]
            if start + len(cur) == address and len(cur) + len(regs) <= limit:
                cur.extend(regs)
                continue
        blocks.append((address, list(regs)))
    return blocks
