"""The per-channel latency table (docs/design.md §3–§4): produced by `lapdrake identify`, consumed by compensation.

Each logger channel reaches the log late by `H(jω) = e^(−jωL) / (1 + jωT)`: a transport delay `L_ms` and
a first-order lag `T_ms` (low-frequency delay `L + T`). The endoscope image reaches the host `endoscope_ms`
after the moment it shows. The table also carries the depth channel's static calibration, which the
same identification measures: the ToF's fixed gain and offset (the firmware reports ranges with a
part-to-part offset, ex vivo +4 mm, in vivo −3 mm), so that depth = depth_gain · (ℓ − range) +
depth_offset_m, with ℓ the board-to-tip shaft length. The file is YAML with exactly these keys::

    attitude: {L_ms: 25.0, T_ms: 0.0}
    depth: {L_ms: 24.0, T_ms: 325.0}
    jaw: {L_ms: 79.0, T_ms: 0.0}
    endoscope_ms: 42.0
    depth_gain: 1.0
    depth_offset_m: 0.004

A file without the calibration keys (written before they existed) loads as uncalibrated: gain 1,
offset 0.

Sign convention (UMI's sample-ahead rule): a sample stamped at host time h shows the event at h − L − T
(low frequency), an image stamped t_img shows the event at t_img − endoscope. So the value of a channel
for an image is the channel's signal at host time `t_img + shift_s`, with
`shift_s = (L + T − endoscope) / 1000` (ex-vivo: −17, +307, +37 ms for attitude, depth, jaw). When the
lag is inverted instead of shifted over, only `L` remains: `shift_s = (L − endoscope) / 1000`.
"""

import dataclasses
from pathlib import Path

from pydrake.common.yaml import yaml_dump_typed

from lapdrake.yaml_io import load_frozen
from lapdrake.atomic_files import write_text_atomically

# Logger channel (contract.LOGGER_CHANNELS key) -> latency-table field.
CHANNEL_FIELDS = {"imu": "attitude", "tof": "depth", "hall": "jaw"}


@dataclasses.dataclass(frozen=True)
class ChannelLatency:
    """Transport delay L and first-order lag T of one channel, milliseconds."""

    L_ms: float = 0.0
    T_ms: float = 0.0

    @property
    def total_ms(self) -> float:
        """The low-frequency delay L + T."""
        return self.L_ms + self.T_ms


@dataclasses.dataclass(frozen=True)
class LatencyTable:
    attitude: ChannelLatency = ChannelLatency()
    depth: ChannelLatency = ChannelLatency()
    jaw: ChannelLatency = ChannelLatency()
    endoscope_ms: float = 0.0
    depth_gain: float = 1.0
    depth_offset_m: float = 0.0

    def depth_m(self, range_m, shaft_length_m: float):
        """Calibrated insertion depth depth_gain · (ℓ − range) + depth_offset_m from ToF ranges (m)."""
        return self.depth_gain * (shaft_length_m - range_m) + self.depth_offset_m

    def channel(self, name: str) -> ChannelLatency:
        """The latency of a logger channel by its contract name ("imu", "tof", "hall")."""
        return getattr(self, CHANNEL_FIELDS[name])

    def shift_s(self, name: str, invert_lag: bool = False) -> float:
        """Host-time offset, relative to an image's stamp, at which to read a logger channel (seconds).

        With `invert_lag` the lag T has been undone on the samples (see corpus.align) and only L is
        shifted over.
        """
        c = self.channel(name)
        return ((c.L_ms if invert_lag else c.total_ms) - self.endoscope_ms) / 1000.0


# The paper's measured numbers (Sec. III-B). In-vivo depth: 57 / 63 ms in two batches, split here as a
# 20 ms transport delay and the 40 ms five-sample moving average. The depth calibration is what
# `lapdrake identify --seed 0` measures for the shipped logger parameters (diagrams/logger_*.yaml: ToF
# offset +4 mm ex vivo, −3 mm in vivo). These equal diagrams/latency_*.yaml.
EXVIVO = LatencyTable(attitude=ChannelLatency(25.0, 0.0), depth=ChannelLatency(24.0, 325.0),
                      jaw=ChannelLatency(79.0, 0.0), endoscope_ms=42.0,
                      depth_gain=1.0023, depth_offset_m=0.00385)
INVIVO = LatencyTable(attitude=ChannelLatency(6.0, 0.0), depth=ChannelLatency(20.0, 40.0),
                      jaw=ChannelLatency(43.0, 0.0), endoscope_ms=55.0,
                      depth_gain=1.0001, depth_offset_m=-0.003)
DEFAULTS = {"exvivo": EXVIVO, "invivo": INVIVO}


class LatencyTableError(ValueError):
    """A latency table that is missing a channel, unreadable, or holds a value out of its physical range;
    the message names the file and the key."""


# Physical ranges (ms unless named): the largest latency seen is the ex-vivo depth's 349 ms; a second of
# transport delay or 2 s of lag would mean a broken logger, not one to compensate. The calibration gain
# and offset bound a ToF that reads within ±50 % and ±5 cm.
LIMITS = {"L_ms": (0.0, 1000.0), "T_ms": (0.0, 2000.0), "endoscope_ms": (0.0, 1000.0),
          "depth_gain": (0.5, 2.0), "depth_offset_m": (-0.05, 0.05)}
REQUIRED = ("attitude", "depth", "jaw", "endoscope_ms")


def validate_latency_table(table: LatencyTable, where: str = "latency table") -> LatencyTable:
    """The table if every value is finite and in LIMITS; else LatencyTableError naming the key."""
    values = {f"{name}.{k}": getattr(getattr(table, name), k) for name in ("attitude", "depth", "jaw")
              for k in ("L_ms", "T_ms")}
    values.update({k: getattr(table, k) for k in ("endoscope_ms", "depth_gain", "depth_offset_m")})
    for key, value in values.items():
        lo, hi = LIMITS[key.split(".")[-1]]
        if not (lo <= value <= hi):  # also false for NaN
            raise LatencyTableError(f"{where}: {key} = {value} is outside [{lo}, {hi}]")
    latencies = [v for k, v in values.items() if k.endswith("_ms") and v > 0]
    if latencies and max(latencies) < 1.0:
        raise LatencyTableError(f"{where}: every latency is below 1 ms ({latencies}); the table is in "
                                "milliseconds — were seconds written?")
    return table


def _check_keys(text: str, where: str):
    import yaml
    try:
        raw = yaml.safe_load(text)
    except yaml.YAMLError as e:
        from lapdrake.yaml_io import yaml_problem
        raise LatencyTableError(f"{where}: {yaml_problem(e)}") from None
    if not isinstance(raw, dict):
        raise LatencyTableError(f"{where}: expected a mapping with keys {list(REQUIRED)}")
    missing = [k for k in REQUIRED if k not in raw]
    not_mappings = [k for k in ("attitude", "depth", "jaw") if k in raw and not isinstance(raw[k], dict)]
    if not_mappings:
        raise LatencyTableError(f"{where}: {not_mappings} must each be a mapping {{L_ms: …, T_ms: …}}")
    missing += [f"{k}.{f}" for k in ("attitude", "depth", "jaw") if isinstance(raw.get(k), dict)
                for f in ("L_ms",) if f not in raw[k]]
    if missing:
        raise LatencyTableError(f"{where}: missing {missing} (a channel left out would be compensated as 0 ms)")


def loads_latency_table(data: str, where: str = "latency table") -> LatencyTable:
    """Loads a latency table from YAML text: every channel and its L_ms must be given (a missing one is an
    error, not 0 ms; T_ms left out is a pure delay), unknown keys and wrong types are rejected, values are range-checked (LIMITS). The depth
    calibration keys may be left out (uncalibrated: gain 1, offset 0)."""
    _check_keys(data, where)
    try:
        table = load_frozen(LatencyTable, data=data)
    except (RuntimeError, ValueError, TypeError, AssertionError) as e:
        raise LatencyTableError(f"{where}: {e}") from e
    return validate_latency_table(table, where)


def load_latency_table(filename: str | Path) -> LatencyTable:
    """Loads a latency table file (see loads_latency_table); errors name the file."""
    try:
        text = Path(filename).read_text()
    except OSError as e:
        raise LatencyTableError(f"cannot read latency table {filename}: {e.strerror or e}") from e
    return loads_latency_table(text, where=str(filename))


def save_latency_table(table: LatencyTable, filename: str | Path) -> None:
    write_text_atomically(filename, yaml_dump_typed(table))


def default_latency_table(generation: str) -> LatencyTable:
    """The shipped table of a logger generation ("exvivo" or "invivo"): diagrams/latency_{generation}.yaml."""
    if generation not in DEFAULTS:
        raise ValueError(f"unknown logger generation {generation!r}; expected one of {tuple(DEFAULTS)}")
    from lapdrake.resources import diagram_file
    return load_latency_table(diagram_file(f"latency_{generation}.yaml"))


def policy_step_latency_ms(encoder: str, device: str, filename: str | Path | None = None) -> tuple[float, float]:
    """(p50, p95) ms of one policy step for an encoder kind on a device, from diagrams/policy_latency.yaml
    (or `filename`); LatencyTableError naming the file and the missing entry when it was not measured."""
    import yaml
    if filename is None:
        from lapdrake.resources import diagram_file
        filename = diagram_file("policy_latency.yaml")
    try:
        table = yaml.safe_load(Path(filename).read_text()) or {}
    except (OSError, yaml.YAMLError) as e:
        raise LatencyTableError(f"cannot read policy latency table {filename}: {e}") from e
    entry = table.get(encoder, {}).get(device) if isinstance(table.get(encoder), dict) else None
    if not isinstance(entry, dict) or not {"p50_ms", "p95_ms"} <= set(entry):
        measured = sorted(f"{e}/{d}" for e, devices in table.items() if isinstance(devices, dict) for d in devices)
        raise LatencyTableError(
            f"{filename}: no measured step latency for encoder {encoder!r} on {device!r} (measured: {measured}); "
            "run benchmarks/bench_policy_latency.py there and add it, or set "
            "station.latency_faithful.inference_ms: [p50, p95]")
    return validate_step_latency_ms(entry["p50_ms"], entry["p95_ms"], f"{filename}: {encoder}.{device}")


def validate_step_latency_ms(p50_ms, p95_ms, where: str) -> tuple[float, float]:
    """(p50, p95) as floats if 0 < p50 ≤ p95 ≤ 10 s; else LatencyTableError naming `where`."""
    try:
        p50, p95 = float(p50_ms), float(p95_ms)
    except (TypeError, ValueError) as e:
        raise LatencyTableError(f"{where}: p50 and p95 must be numbers of milliseconds") from e
    if not (0.0 < p50 <= p95 <= 10_000.0):
        raise LatencyTableError(f"{where}: need 0 < p50 ({p50}) <= p95 ({p95}) <= 10000 ms")
    return p50, p95
