"""Parameters of the instrument-state logger's sensors, firmware and link (docs/design.md §3).

Everything here is a physical or firmware quantity (a timing budget, a filter coefficient, a loop rate, a
connection interval); no channel latency is set by hand. The latencies that identification measures
emerge from how `firmware.simulate_logger` runs these parts together.

The two generations are described by `diagrams/logger_exvivo.yaml` and `diagrams/logger_invivo.yaml`,
loaded with `load_logger_params`. The dataclasses are frozen; `lapdrake.yaml_io.load_frozen` loads
them with `yaml_load_typed` (unknown keys are still rejected).
"""

import dataclasses

from pydrake.common.yaml import yaml_dump_typed

from lapdrake.resources import diagram_file
from lapdrake.yaml_io import load_frozen

GENERATIONS = ("exvivo", "invivo")


@dataclasses.dataclass(frozen=True)
class ClockParams:
    """The board's crystal against the host clock: board_time = offset_s + (1 + drift_ppm·1e−6)·host_time."""

    offset_s: float = 0.0
    drift_ppm: float = 0.0


@dataclasses.dataclass(frozen=True)
class LinkParams:
    """The firmware main loop and the link that carries one packet per loop iteration to the host.

    kind: "usb" (ex vivo: CDC serial, the host polls every `frame_s` = 1 ms USB frame) or "ble" (in vivo:
    a notification leaves at the next connection event, every `frame_s` = connection interval, and is
    retransmitted at the following event with `retransmit_probability`).
    rate_hz: main-loop / log rate; each iteration samples the channels and emits one packet.
    min_delay_s: fixed part of the transport after the packet leaves (radio/USB transfer, host driver).
    jitter_mean_s, jitter_shape: one-sided gamma-distributed extra delay at the host (scheduling).
    loss_probability: packets that never arrive (queue overflow, dropped link).
    """

    kind: str = "usb"
    rate_hz: float = 60.0
    frame_s: float = 0.001
    min_delay_s: float = 0.001
    jitter_mean_s: float = 0.001
    jitter_shape: float = 1.5
    loss_probability: float = 0.001
    retransmit_probability: float = 0.0


@dataclasses.dataclass(frozen=True)
class TofParams:
    """Time-of-flight ranging from the board down the shaft to the trocar and its firmware filter.

    The sensor integrates over `timing_budget_s` and starts a new range every `ranging_period_s`
    (continuous mode); only the newest result is readable. The firmware reads it at the first loop
    iteration after it is ready (+ `read_time_s` over I²C) and filters it: "ema" (y += α(x − y)),
    "moving_average" (mean of the last `moving_average_samples` ranges) or "none".
    """

    model: str = "VL53L1X"
    timing_budget_s: float = 0.020
    ranging_period_s: float = 0.020
    read_time_s: float = 0.0005
    filter: str = "moving_average"
    ema_alpha: float = 0.1
    moving_average_samples: int = 5
    noise_std_m: float = 0.001
    quantum_m: float = 0.001
    range_offset_m: float = 0.0
    range_scale: float = 1.0


@dataclasses.dataclass(frozen=True)
class ImuParams:
    """BNO085 rotation-vector attitude (and gyro/accel) as the firmware reads it.

    The sensor hub publishes a report every `report_period_s`; each report describes the attitude
    `fusion_delay_s` before it is published (the hub's transport delay). The firmware keeps the newest
    report readable `read_time_s` after publication. The board frame B is the tip frame E turned by
    `mount_roll_rad` about the shaft (the ex-vivo board is mounted upside down: π); the raw quaternion
    carries that turn and readers undo it. The heading drifts at `heading_drift_rad_s` (magnetometer).
    Quaternions are quantised to `quaternion_quantum` (Q14 fixed point in SH-2 reports).
    """

    report_period_s: float = 0.005
    fusion_delay_s: float = 0.002
    read_time_s: float = 0.0005
    mount_roll_rad: float = 0.0
    attitude_noise_std_rad: float = 0.001
    gyro_noise_std_rad_s: float = 0.005
    accel_noise_std_m_s2: float = 0.05
    heading_drift_rad_s: float = 0.0
    quaternion_quantum: float = 6.103515625e-05


@dataclasses.dataclass(frozen=True)
class HallParams:
    """WSH137 linear Hall sensor on the handle, a magnet on the moving ring, and the firmware's ADC loop.

    Magnet gap x = gap_closed_m + aperture·travel_m; field B = field_closed_gauss·(gap_closed_m / x)³
    (dipole fall-off). Output V = supply_v/2 + sensitivity_v_per_gauss·B, clamped to the rails and read
    by a `adc_bits` ADC at `sample_rate_hz`. The firmware averages the last `window_samples` counts (a
    ring buffer updated by the ADC timer) and inverts the same field model to report the aperture.
    """

    sensitivity_v_per_gauss: float = 0.0044
    supply_v: float = 3.3
    adc_bits: int = 12
    sample_rate_hz: float = 200.0
    window_samples: int = 16
    gap_closed_m: float = 0.004
    travel_m: float = 0.008
    field_closed_gauss: float = 330.0
    noise_std_v: float = 0.002


@dataclasses.dataclass(frozen=True)
class EndoscopeParams:
    """The endoscope capture chain used by identification (its latency comes from exposure + buffering).

    A frame's host stamp = end of its exposure + `buffered_frames` frame periods (capture-card buffering)
    + `transfer_s` + one-sided jitter; the frame shows the scene at the middle of its exposure, so the
    capture latency is exposure_s/2 + buffered_frames/frame_rate_hz + transfer_s.
    """

    frame_rate_hz: float = 30.0
    exposure_s: float = 0.0167
    buffered_frames: int = 1
    transfer_s: float = 0.0
    jitter_mean_s: float = 0.0005
    image_noise_std: float = 0.01


@dataclasses.dataclass(frozen=True)
class LoggerParams:
    """One logger generation: board, sensors, firmware and link."""

    generation: str = "invivo"
    shaft_length_m: float = 0.36  # ℓ, board to tip along the shaft: depth d = ℓ − r.
    clock: ClockParams = ClockParams()
    link: LinkParams = LinkParams()
    tof: TofParams = TofParams()
    imu: ImuParams = ImuParams()
    hall: HallParams = HallParams()
    endoscope: EndoscopeParams = EndoscopeParams()


def load_logger_params(filename=None, *, data: str | None = None, generation: str | None = None
                       ) -> LoggerParams:
    """Loads LoggerParams from a YAML file, a YAML string, or the shipped file of a generation."""
    if generation is not None:
        if generation not in GENERATIONS:
            raise ValueError(f"unknown logger generation {generation!r}; expected one of {GENERATIONS}")
        filename = diagram_file(f"logger_{generation}.yaml")
    return load_frozen(LoggerParams, filename=None if data is not None else filename, data=data)


def dump_logger_params(params: LoggerParams) -> str:
    return yaml_dump_typed(params)


def replace(params, path: str, value):
    """A copy of nested frozen params with one field replaced, e.g. replace(p, "tof.ema_alpha", 0.2)."""
    head, _, rest = path.partition(".")
    if not rest:
        return dataclasses.replace(params, **{head: value})
    return dataclasses.replace(params, **{head: replace(getattr(params, head), rest, value)})
