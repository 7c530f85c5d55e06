"""The wire contract: every frame of `shared_types` as a ctypes structure.

The structures are built from `contract.json`, which the Rust side writes
(`pp_runtime::contract`; a Rust test keeps the committed file equal to the Rust layouts), and
checked against it before use: every field's offset and size as ctypes lays it out, each
struct's size and alignment, no padding, and each frame's layout fingerprint (the one
`shared_types/layout.lock` records for its version) recomputed from the built structure. A
contract that fails any of them is refused with `ContractError`, naming the file, the frame and
the field; nothing is sent or read with it.

The iceoryx2 type name of each frame carries its layout version
(`pointpolicy::KeypointFrame.v4`): a deployment that runs another layout refuses the Python
side's ports (and the Python side its), instead of misreading each other.
"""

from __future__ import annotations

import ctypes
import json
from pathlib import Path
from typing import Any

import numpy as np

PACKAGED = Path(__file__).with_name("contract.json")

_SCALARS = {
    "u8": ctypes.c_uint8,
    "u16": ctypes.c_uint16,
    "u32": ctypes.c_uint32,
    "u64": ctypes.c_uint64,
    "i32": ctypes.c_int32,
    "i64": ctypes.c_int64,
    "f32": ctypes.c_float,
    "f64": ctypes.c_double,
}
_SCALAR_NAMES = {v: k for k, v in _SCALARS.items()}


class ContractError(Exception):
    """A contract file that does not describe the structures built from it."""


class WireStruct(ctypes.Structure):
    """Base of every structure of the contract: numpy views and a plain-data dump."""

    _type_name_ = ""

    @classmethod
    def type_name(cls) -> str:
        # What iceoryx2's Python binding sends as the payload's type name.
        return cls._type_name_ or cls.__name__

    def np(self, field: str) -> np.ndarray:
        """A numpy view of an array field (no copy: it aliases the frame's memory)."""
        value = getattr(self, field)
        if not isinstance(value, ctypes.Array):
            raise TypeError(f"{type(self).__name__}.{field} is not an array")
        return np.ctypeslib.as_array(value)

    def to_dict(self) -> dict[str, Any]:
        """The frame as plain Python values (lists for arrays), for printing and saving."""
        return {name: _plain(getattr(self, name)) for name, _ in self._fields_}


def _plain(v: Any) -> Any:
    if isinstance(v, WireStruct):
        return v.to_dict()
    if isinstance(v, ctypes.Array):
        return np.ctypeslib.as_array(v).tolist()
    return v


def _split_array(ty: str) -> tuple[str, int] | None:
    """`[T; N]` -> (`T`, N), splitting at the `;` outside inner brackets."""
    if not (ty.startswith("[") and ty.endswith("]")):
        return None
    body = ty[1:-1]
    depth = 0
    for i in range(len(body) - 1, -1, -1):
        c = body[i]
        if c == "]":
            depth += 1
        elif c == "[":
            depth -= 1
        elif c == ";" and depth == 0:
            return body[:i].strip(), int(body[i + 1 :].strip())
    return None


def _ctype(ty: str, structs: dict[str, type]) -> type:
    array = _split_array(ty)
    if array is not None:
        inner, n = array
        return _ctype(inner, structs) * n
    if ty in _SCALARS:
        return _SCALARS[ty]
    if ty in structs:
        return structs[ty]
    raise ContractError(f"unknown type {ty!r}")


def rust_type(ctype: type) -> str:
    """The Rust spelling of a ctypes type, as the layout fingerprint hashes it."""
    if issubclass(ctype, ctypes.Array):
        return f"[{rust_type(ctype._type_)}; {ctype._length_}]"
    if ctype in _SCALAR_NAMES:
        return _SCALAR_NAMES[ctype]
    return ctype.__name__


def fingerprint(cls: type) -> str:
    """FNV-1a over size, alignment and each field's name, offset, size and type: the same
    function as `shared_types::layout::FrameLayout::fingerprint`, over the ctypes layout."""
    h = 0xCBF29CE484222325

    def eat(data: bytes) -> None:
        nonlocal h
        for b in data:
            h ^= b
            h = (h * 0x100000001B3) & 0xFFFFFFFFFFFFFFFF

    def u64(v: int) -> bytes:
        return int(v).to_bytes(8, "little")

    eat(u64(ctypes.sizeof(cls)))
    eat(u64(ctypes.alignment(cls)))
    for name, ctype in cls._fields_:
        d = getattr(cls, name)
        eat(name.encode())
        eat(u64(d.offset))
        eat(u64(d.size))
        eat(rust_type(ctype).encode())
    return f"{h:016x}"


def _build(name: str, spec: dict, structs: dict[str, type], where: str) -> type:
    try:
        fields = [(f["name"], _ctype(f["type"], structs)) for f in spec["fields"]]
    except (KeyError, TypeError, ValueError, ContractError) as e:
        raise ContractError(f"{where}: {name}: {e}") from None
    cls = type(name, (WireStruct,), {"_fields_": fields})
    for f in spec["fields"]:
        d = getattr(cls, f["name"])
        if d.offset != f["offset"] or d.size != f["size"]:
            raise ContractError(
                f"{where}: {name}.{f['name']}: the contract puts it at offset {f['offset']} "
                f"({f['size']} bytes), the structure built from its types at {d.offset} "
                f"({d.size} bytes)"
            )
    if ctypes.sizeof(cls) != spec["size"] or ctypes.alignment(cls) != spec["align"]:
        raise ContractError(
            f"{where}: {name}: size {ctypes.sizeof(cls)} and alignment {ctypes.alignment(cls)} "
            f"built, {spec['size']} and {spec['align']} in the contract"
        )
    if sum(f["size"] for f in spec["fields"]) != spec["size"]:
        raise ContractError(f"{where}: {name}: padding between fields (the wire has none)")
    return cls


class Contract:
    """A checked contract: `frames` and `structs` by name (ctypes classes), `topics` (QoS and
    frame of each), `enums`, `flags`, `services`, `constants`."""

    def __init__(self, path: Path | str = PACKAGED):
        self.path = Path(path)
        try:
            data = json.loads(self.path.read_text())
        except (OSError, ValueError) as e:
            raise ContractError(f"{self.path}: {e}") from None
        where = str(self.path)
        try:
            self.structs: dict[str, type] = {}
            for name, spec in data["structs"].items():
                self.structs[name] = _build(name, spec, self.structs, where)
            self.frames: dict[str, type] = {}
            for name, spec in data["frames"].items():
                cls = _build(name, spec, self.structs, where)
                version = spec["version"]
                type_name = spec["type_name"]
                if not type_name.endswith(f".v{version}"):
                    raise ContractError(
                        f"{where}: {name}: type name {type_name!r} does not carry version {version}"
                    )
                got = fingerprint(cls)
                if got != spec["fingerprint"]:
                    raise ContractError(
                        f"{where}: {name} v{version}: the layout changed without a version bump "
                        f"(fingerprint {got}, the contract's v{version} is {spec['fingerprint']})"
                    )
                cls._type_name_ = type_name
                cls.LAYOUT_VERSION = version
                self.frames[name] = cls
            self.topics: dict[str, dict] = data["topics"]
            for topic, t in self.topics.items():
                if t["frame"] not in self.frames:
                    raise ContractError(f"{where}: topic {topic}: unknown frame {t['frame']!r}")
            self.enums: dict[str, dict[str, int]] = data["enums"]
            self.flags: dict[str, dict[str, int]] = data["flags"]
            self.services: dict[str, int] = data["services"]
            self.constants: dict[str, int] = data["constants"]
            self.mac: dict = data["mac"]
            self.service_name_format: str = data["service_name"]
            self.file_prefix_format: str = data["file_prefix"]
        except KeyError as e:
            raise ContractError(f"{where}: missing {e}") from None

    def frame_of(self, topic: str) -> type:
        """The ctypes class of the frames on `topic`."""
        try:
            return self.frames[self.topics[topic]["frame"]]
        except KeyError:
            raise ContractError(
                f"{self.path}: no topic {topic!r} (topics: {', '.join(self.topics)})"
            ) from None

    def enum_name(self, enum: str, value: int) -> str:
        """The name of a wire enum's value, or `unknown(<value>)`."""
        for name, v in self.enums[enum].items():
            if v == value:
                return name
        return f"unknown({value})"


CONTRACT = Contract()
