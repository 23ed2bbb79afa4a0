"""A node's object dictionary values, typed by the EDS, with the access rules SDO enforces."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import canopen

from interfaces.can.canopen_protocol import SdoAbortCode

# canopen data type code -> (size in bytes, signed)
_TYPES: dict[int, tuple[int, bool]] = {
    canopen.objectdictionary.BOOLEAN: (1, False),
    canopen.objectdictionary.INTEGER8: (1, True),
    canopen.objectdictionary.INTEGER16: (2, True),
    canopen.objectdictionary.INTEGER32: (4, True),
    canopen.objectdictionary.UNSIGNED8: (1, False),
    canopen.objectdictionary.UNSIGNED16: (2, False),
    canopen.objectdictionary.UNSIGNED32: (4, False),
}

WriteHook = Callable[[int, int, int], None]  # (index, subindex, new value)


class SdoAbortError(Exception):
    def __init__(self, code: SdoAbortCode) -> None:
        super().__init__(f"SDO abort 0x{code:08X} ({code.name})")
        self.code = code


@dataclass
class Entry:
    size: int
    signed: bool
    readable: bool
    writable: bool
    value: int
    low: int
    high: int


class ObjectStore:
    def __init__(self, od: Any) -> None:
        self._entries: dict[tuple[int, int], Entry] = {}
        self._hooks: list[WriteHook] = []
        for obj in od.values():
            variables = obj.values() if hasattr(obj, "subindices") else [obj]
            for var in variables:
                if var.data_type not in _TYPES:
                    continue
                size, signed = _TYPES[var.data_type]
                bits = size * 8
                low, high = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if signed else (0, (1 << bits) - 1)
                self._entries[(var.index, var.subindex)] = Entry(
                    size, signed, "r" in var.access_type or var.access_type == "const",
                    "w" in var.access_type, int(var.default or 0), low, high,
                )
        self._defaults = {k: e.value for k, e in self._entries.items()}

    def on_write(self, hook: WriteHook) -> None:
        self._hooks.append(hook)

    def entry(self, index: int, subindex: int) -> Entry:
        entry = self._entries.get((index, subindex))
        if entry is None:
            if any(i == index for i, _ in self._entries):
                raise SdoAbortError(SdoAbortCode.SUBINDEX_DOES_NOT_EXIST)
            raise SdoAbortError(SdoAbortCode.OBJECT_DOES_NOT_EXIST)
        return entry

    def __getitem__(self, key: tuple[int, int]) -> int:
        return self._entries[key].value

    def set_local(self, index: int, subindex: int, value: int) -> None:
        """The firmware's own update of a value (read-only objects included), no hooks."""
        self._entries[(index, subindex)].value = value

    def read_for_sdo(self, index: int, subindex: int) -> tuple[bytes, int]:
        entry = self.entry(index, subindex)
        if not entry.readable:
            raise SdoAbortError(SdoAbortCode.WRITE_ONLY)
        return entry.value.to_bytes(entry.size, "little", signed=entry.signed), entry.size

    def write_from_sdo(self, index: int, subindex: int, data: bytes) -> None:
        entry = self.entry(index, subindex)
        if not entry.writable:
            raise SdoAbortError(SdoAbortCode.READ_ONLY)
        if len(data) != entry.size:
            raise SdoAbortError(SdoAbortCode.LENGTH_MISMATCH)
        value = int.from_bytes(data, "little", signed=entry.signed)
        for hook in self._hooks:
            hook(index, subindex, value)  # a hook may refuse by raising SdoAbortError
        entry.value = value

    def restore_defaults(self, indices: range) -> None:
        """NMT reset: objects in `indices` return to their EDS defaults."""
        for key, value in self._defaults.items():
            if key[0] in indices:
                self._entries[key].value = value
