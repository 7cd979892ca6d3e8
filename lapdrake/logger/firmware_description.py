"""What a logger's firmware sends over BLE, described in data (a YAML file, not code).

A lab whose instrument loggers run other firmware than lapdrake's says what that firmware sends in a
*firmware description*, and the station's decoder (lapdrake.logger.ble_packet.PacketDecoder) reads it:

- `service_uuid` / `characteristic_uuid`: the GATT service the logger advertises and its notify
  characteristic (one packet per notification);
- `byte_order`: little or big;
- `fields`: the packet, in order, packed (no padding), each a `name` from `QUANTITIES`, a `type`
  (`TYPES`: u8 i8 u16 i16 u32 i32 f32) and where it means a physical value its `scale` (SI value =
  raw × scale: m, rad/s, m/s², 0…1 of jaw travel, ADC counts), optionally the raw value `none` that means
  "no sample yet" and the bit `valid_bit` of the `flags` field that says the value is valid; `magic` and
  `version` carry their constant `value`; `reserved` is written 0 and ignored;
- `sequence_bits`: the width of the main-loop counter (`seq` wraps at 2^bits; duplicates and loss are
  found from it); `clock_bits` and `clock_unit_s`: the board clock's counter width and tick (µs: 1e-6; a
  32768 Hz RTC: 3.0517578125e-05), unwrapped by the decoder;
- `crc`: `crc16_ccitt_false` (the last field, `crc` u16, over every byte before it) or `none`.

The shipped descriptions are package data named `logger_firmware_*.yaml` under diagrams/
(`shipped_firmware_descriptions()`); lapdrake's own, `logger_firmware_lapdrake_v1.yaml`, is the default
(`DEFAULT_FIRMWARE`) and gives exactly the 40-byte layout documented in lapdrake.logger.ble_packet.
A scenario names another by `station.logger_firmware` (a shipped name or a path). `load_firmware`
checks a description whole and names the file and key of anything wrong (`FirmwareDescriptionError`, a
ValueError: `lapdrake` exits 2 with one line).
(No `from __future__ import annotations` here: yaml_load_typed reads the dataclasses' field types.)
"""

import dataclasses
import functools
import struct
import typing
from pathlib import Path

DEFAULT_FIRMWARE = "logger_firmware_lapdrake_v1.yaml"
TYPES = {"u8": "B", "i8": "b", "u16": "H", "i16": "h", "u32": "I", "i32": "i", "f32": "f"}
IMU_QUANTITIES = ("qw", "qx", "qy", "qz", "gx", "gy", "gz", "ax", "ay", "az")  # the LoggerPacket.imu order
# Every quantity a field may carry. Required: seq, board_time and the ten IMU values; the others are
# optional (absent: NaN, "no sample").
QUANTITIES = ("magic", "version", "seq", "board_time", *IMU_QUANTITIES, "range", "hall_adc", "jaw_aperture",
              "flags", "reserved", "crc")
REQUIRED = ("seq", "board_time", *IMU_QUANTITIES)
CRCS = ("crc16_ccitt_false", "none")


class FirmwareDescriptionError(ValueError):
    """A firmware description that cannot describe a packet (names its file and key)."""


@dataclasses.dataclass
class PacketField:
    name: str = ""
    type: str = "u16"
    scale: float = 1.0
    none: typing.Optional[int] = None
    valid_bit: typing.Optional[int] = None
    value: typing.Optional[int] = None


@dataclasses.dataclass
class LoggerFirmware:
    name: str = ""
    service_uuid: str = ""
    characteristic_uuid: str = ""
    byte_order: str = "little"
    sequence_bits: int = 16
    clock_bits: int = 32
    clock_unit_s: float = 1e-6
    crc: str = "crc16_ccitt_false"
    fields: typing.List[PacketField] = dataclasses.field(default_factory=list)


@dataclasses.dataclass(frozen=True)
class PacketLayout:
    """A checked LoggerFirmware, ready to pack and unpack: `struct` the whole packet, `index` quantity →
    position in the unpacked tuple, `size` bytes."""

    firmware: LoggerFirmware
    struct: object       # struct.Struct of the whole packet
    index: dict
    size: int

    def field(self, name: str) -> typing.Optional[PacketField]:
        i = self.index.get(name)
        return None if i is None else self.firmware.fields[i]


def _bits(type_name: str) -> int:
    return 8 * struct.calcsize(TYPES[type_name])


def check_firmware(fw: LoggerFirmware, source: str = "the firmware description") -> PacketLayout:
    """The PacketLayout of `fw`, or FirmwareDescriptionError naming `source` and the key."""
    def bad(key, why):
        raise FirmwareDescriptionError(f"{source}: key `{key}` {why}")

    if fw.byte_order not in ("little", "big"):
        bad("byte_order", f"= {fw.byte_order!r} must be 'little' or 'big'")
    if fw.crc not in CRCS:
        bad("crc", f"= {fw.crc!r} must be one of {CRCS}")
    if not fw.characteristic_uuid:
        bad("characteristic_uuid", "is required (the notify characteristic carrying the packets)")
    if not (fw.clock_unit_s > 0 and fw.clock_unit_s <= 1.0):
        bad("clock_unit_s", f"= {fw.clock_unit_s!r} must be in (0, 1] s")
    index = {}
    for i, f in enumerate(fw.fields):
        key = f"fields[{i}]"
        if f.name not in QUANTITIES:
            bad(f"{key}.name", f"= {f.name!r} must be one of {QUANTITIES}")
        if f.name in index:
            bad(f"{key}.name", f"= {f.name!r} appears twice")
        if f.type not in TYPES:
            bad(f"{key}.type", f"= {f.type!r} must be one of {tuple(TYPES)}")
        if f.name in ("magic", "version") and f.value is None:
            bad(f"{key}.value", f"is required for `{f.name}` (the constant the firmware sends)")
        if not (f.scale != 0 and abs(f.scale) < 1e9):
            bad(f"{key}.scale", f"= {f.scale!r} must be a non-zero number")
        if f.type == "f32" and f.name in ("seq", "board_time", "flags", "crc", "magic", "version"):
            bad(f"{key}.type", f"= f32: `{f.name}` is an integer counter")
        if f.valid_bit is not None and not 0 <= f.valid_bit < 32:
            bad(f"{key}.valid_bit", f"= {f.valid_bit!r} must be a bit of the flags field (0–31)")
        index[f.name] = i
    for name in REQUIRED:
        if name not in index:
            bad("fields", f"has no `{name}` (required: {REQUIRED})")
    if any(f.valid_bit is not None for f in fw.fields) and "flags" not in index:
        bad("fields", "uses valid_bit but has no `flags` field")
    seq, clock = fw.fields[index["seq"]], fw.fields[index["board_time"]]
    if not 2 <= fw.sequence_bits <= _bits(seq.type):
        bad("sequence_bits", f"= {fw.sequence_bits!r} must be 2 … {_bits(seq.type)} (the seq field's {seq.type})")
    if not 8 <= fw.clock_bits <= _bits(clock.type):
        bad("clock_bits", f"= {fw.clock_bits!r} must be 8 … {_bits(clock.type)} (the board_time field's {clock.type})")
    if fw.crc != "none":
        if "crc" not in index or index["crc"] != len(fw.fields) - 1 or fw.fields[-1].type != "u16":
            bad("fields", f"with crc: {fw.crc} needs `crc` (u16) as the last field")
    elif "crc" in index:
        bad("crc", "= 'none' but the fields have a `crc`")
    layout = struct.Struct(("<" if fw.byte_order == "little" else ">") + "".join(TYPES[f.type] for f in fw.fields))
    return PacketLayout(fw, layout, index, layout.size)


def _resolve(name_or_path: str) -> Path:
    from lapdrake.resources import diagram_file
    if not name_or_path:
        return diagram_file(DEFAULT_FIRMWARE)
    path = Path(name_or_path)
    if path.exists() or path.parent != Path("."):
        return path
    return diagram_file(name_or_path)  # a shipped description by name


@functools.lru_cache(maxsize=16)
def _load(path: str) -> PacketLayout:
    from pydrake.common.yaml import yaml_load_typed
    try:
        fw = yaml_load_typed(schema=LoggerFirmware, filename=path, child_name="logger_firmware")
    except RuntimeError as e:  # yaml_load_typed's unknown keys and type errors
        raise FirmwareDescriptionError(f"{path}: {' '.join(str(e).split())}") from None
    return check_firmware(fw, path)


def load_firmware(name_or_path: str = "") -> PacketLayout:
    """The checked layout of a firmware description: "" = lapdrake's own (DEFAULT_FIRMWARE), a shipped
    name (`shipped_firmware_descriptions()`), or a path."""
    path = _resolve(name_or_path)
    if not path.is_file():
        raise FileNotFoundError(f"logger firmware description {str(path)!r}: no such file")
    return _load(str(path.resolve()))


def shipped_firmware_descriptions() -> typing.List[str]:
    """The names of the firmware descriptions lapdrake ships (package data under diagrams/)."""
    from importlib import resources
    return sorted(p.name for p in resources.files("lapdrake.diagrams").iterdir()
                  if p.name.startswith("logger_firmware_") and p.name.endswith(".yaml"))
