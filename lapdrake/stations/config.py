"""What a scenario's stations are built from: the shared `rig:` and the typed `station:` union.

A scenario (lapdrake.scenario) names its station by YAML tag, Drake's hardware_sim idiom:

    rig: {...}                    # what every station shares: arms, trocars, instruments, loggers
    station: !SimStation {...}    # or !ReplayStation {...} or !HardwareStation {...}

`yaml_load_typed` picks the union member by the tag (an untagged section is a SimStation). The rig is
what the control stack reads (the RCM kinematics' base poses and trocars, the compensator's shaft
lengths and IMU mount, the recorder's board ids); a station's own section says only how that station
makes its contract ports (lapdrake.contract). These are plain dataclasses: no Drake import here.
"""

import dataclasses
import typing


@dataclasses.dataclass
class ArmRig:
    """One arm of the rig: an FR3 at `base_xyz`/`base_yaw_rad` (world), an instrument through a trocar.

    instrument: "grasper" or "dissector" (lapdrake.modeling.instruments).
    trocar_xyz: p_WT, the remote centre of motion in the world frame.
    board_id: the instrument logger's board id ("" on the SimStation: `sim_<arm>`).
    shaft_length_m: ℓ, logger board to tip (depth = ℓ − ToF range); None: the instrument model's.
    """

    instrument: str = "grasper"
    base_xyz: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 0.0])
    base_yaw_rad: float = 0.0
    trocar_xyz: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 0.12])
    board_id: str = ""
    shaft_length_m: typing.Optional[float] = None


@dataclasses.dataclass
class RigConfig:
    """The `rig:` section: both arms and the logger generation they carry.

    imu_mount_roll_rad: the logger IMU's mount roll about the shaft; None: the generation's
    (diagrams/logger_<generation>.yaml, ex vivo π).
    """

    logger_generation: str = "invivo"
    imu_mount_roll_rad: typing.Optional[float] = None
    left: ArmRig = dataclasses.field(default_factory=lambda: ArmRig(instrument="grasper"))
    right: ArmRig = dataclasses.field(default_factory=lambda: ArmRig(instrument="dissector"))


@dataclasses.dataclass
class OperatorConfig:
    """The energy interlock's system-level switches as the station reports them (`armed`,
    `operator_enable` outputs): fixed values on the simulated and replay stations, the console's key
    switch and dead-man pedal on hardware."""

    armed: bool = True
    operator_enable: bool = True


@dataclasses.dataclass
class SimArm:
    """How the SimStation starts an arm: trocar coordinates [roll, depression, depth] (the heading points
    at the appendix) solved by build-time IK from the posture `q_nominal`."""

    initial_roll_rad: float = 0.0
    initial_depression_rad: float = 0.75
    initial_depth_m: float = 0.09
    q_nominal: list[float] = dataclasses.field(
        default_factory=lambda: [0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8])
    # The jaw actuator's stiffness on this arm's instrument (N/m per jaw joint); None: station.jaw_kp.
    jaw_kp: typing.Optional[float] = None


@dataclasses.dataclass
class AppendixConfig:
    # false: no deformable appendix (a rigid experiment, e.g. lapdrake.identify's FR3 sweep); the arms
    # still start pointing at where it would be.
    enabled: bool = True
    base_xyz: list[float] = dataclasses.field(default_factory=lambda: [-0.025, 0.0, 0.0042])
    yaw_rad: float = 0.0
    radius_m: float = 0.004
    length_m: float = 0.05
    rings: int = 1
    sectors: int = 8
    layers: int = 8
    youngs_modulus_pa: float = 20e3
    poissons_ratio: float = 0.45
    mass_density_kg_m3: float = 1050.0
    stiffness_damping_s: float = 0.02
    resolution_hint_m: float = 0.004


@dataclasses.dataclass
class CameraConfig:
    enabled: bool = True
    xyz: list[float] = dataclasses.field(default_factory=lambda: [0.11, -0.0, 0.11])
    target_xyz: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 0.005])
    width: int = 320
    height: int = 192
    fov_y_rad: float = 1.0
    rate_hz: float = 30.0
    capture_latency_ms: float = 55.0
    # "auto": pixels only where something looks at them (a policy, the TCN phase, a recording);
    # otherwise the same stamped frames come black, with no renderer. "always": pixels in every diagram.
    render: str = "auto"
    # Where pixels are rendered: each frame when something first reads them (the plant's geometry kept
    # from its capture; a frame nobody reads is never rendered), or false: every frame at its capture.
    # The same pixels either way (docs/speed.md, "Render only what is read").
    render_on_read: bool = True


@dataclasses.dataclass
class RandomizationConfig:
    """`station.randomization`: what a seed draws of the scene, each uniform in ± its half-range
    (lapdrake.stations.scene_draw; the ranges and why: docs/scene_randomisation.md).

    appendix_xy_m, appendix_yaw_rad: the appendix base centre in x and y, its yaw about world z.
    youngs_modulus_range_pa: the appendix's stiffness, [low, high].
    trocar_xy_m, trocar_z_m: each arm's trocar (the remote centre of motion) in x, y and in z.
    start_roll_rad, start_depression_rad, start_depth_m: each instrument's start about its trocar.
    The defaults are diagrams/sim.yaml's scene; diagrams/sim_wide.yaml widens them.
    """

    enabled: bool = True
    appendix_xy_m: float = 0.003
    appendix_yaw_rad: float = 0.12
    youngs_modulus_range_pa: list[float] = dataclasses.field(default_factory=lambda: [12e3, 30e3])
    trocar_xy_m: float = 0.0
    trocar_z_m: float = 0.0
    start_roll_rad: float = 0.0
    start_depression_rad: float = 0.0
    start_depth_m: float = 0.0


@dataclasses.dataclass
class LatencyFaithfulConfig:
    """`station.latency_faithful` (SimStation): the simulation sees the latencies the hardware will.

    Off (the default), a policy chunk is published the instant the policy step runs and each simulated
    FR3 follows its position command one interpolator period later; the executor's `j0`, which exists
    to absorb inference and the arm's delay, is then tuned against a world without them. On:

    - arm_delay_ms, arm_lag_ms: each arm's position command reaches the joint controller through the
      FR3's measured command response, a pure delay and a first-order lag (paper, swept sines on the
      FR3: 85 ms + 205 ms), as Drake systems in front of the command interpolator (sim_station).
    - inference_device: the policy step's latency, in simulated time, is drawn per step from the one
      measured for the checkpoint's encoder on this device (diagrams/policy_latency.yaml: "cpu",
      "cuda"); the chunk reaches the executor only then, and no new step starts while one runs.
    - inference_ms: [p50, p95] to use instead of the measured table (e.g. another GPU); [] = the table.
    - arm_response, inference_delay: which of the two the simulation sees (both by default), so the
      diagnosis can run with one alone (benchmarks/bench_latency_execution.py): only the inference time
      (arm_response: false), only the FR3's response (inference_delay: false).
    """

    enabled: bool = False
    arm_response: bool = True
    inference_delay: bool = True
    arm_delay_ms: float = 85.0
    arm_lag_ms: float = 205.0
    inference_device: str = "cpu"
    inference_ms: typing.List[float] = dataclasses.field(default_factory=list)


@dataclasses.dataclass
class SimStation:
    """`station: !SimStation`: two FR3s, the instruments, a deformable appendix, an endoscope, the
    logger model (lapdrake.stations.sim_station)."""

    time_step_s: float = 0.002     # SAP; larger steps lose grasps and cuts (sim.yaml)
    contact_approximation: str = "sap"
    # Threads for the deformable appendix's FEM (element work and assembly; SAP itself is serial).
    # 0: Drake's Parallelism.Max() — every core of this process, capped by DRAKE_NUM_THREADS, which the
    # Ray tasks of evaluate/demos/sweep set to 1 so that parallel episodes do not oversubscribe the cores.
    # Default 1: on the shared 2-core machine under load 7-8, 2 threads ran a 4 s episode at 0.12 and
    # 0.06x real time against 0.36 and 0.19x for 1 thread (interleaved; outcomes identical to the last
    # digit), OpenMP's threads then waiting on each other; on the same machine quiet, 2 threads gained
    # only 1.09x (0.93 vs 0.85x real time). A small gain against a 3x loss under contention: 1.
    fem_threads: int = 1
    command_period_s: float = 0.01    # the driver interpolates position commands over this period
    left: SimArm = dataclasses.field(default_factory=SimArm)
    right: SimArm = dataclasses.field(default_factory=SimArm)
    appendix: AppendixConfig = dataclasses.field(default_factory=AppendixConfig)
    camera: CameraConfig = dataclasses.field(default_factory=CameraConfig)
    randomization: RandomizationConfig = dataclasses.field(default_factory=RandomizationConfig)
    # How often the logger model releases the packets that have reached the host (their stamps are
    # exact whatever this is; it only batches the Python work).
    logger_update_period_s: float = 0.01
    # The FR3's internal 1 kHz joint position loop, as implicit PD. Doubled from 8e4/4e4 (kd × √2, the
    # same damping ratio): the peak RCM error under the grasp-and-lift load fell from 0.112 to 0.058 mm.
    arm_kp: list[float] = dataclasses.field(
        default_factory=lambda: [1.6e5, 1.6e5, 1.6e5, 1.6e5, 8e4, 8e4, 8e4])
    arm_kd: list[float] = dataclasses.field(
        default_factory=lambda: [622.0, 622.0, 537.0, 537.0, 255.0, 255.0, 255.0])
    jaw_kp: float = 2e4
    jaw_kd: float = 40.0
    operator: OperatorConfig = dataclasses.field(default_factory=OperatorConfig)
    latency_faithful: LatencyFaithfulConfig = dataclasses.field(default_factory=LatencyFaithfulConfig)


@dataclasses.dataclass
class ReplayStation:
    """`station: !ReplayStation`: plays a recorded episode on the contract ports at its recorded times
    (lapdrake.stations.replay_station).

    episode_path: an in-vivo episode folder, an ex-vivo session folder (with `episode` naming the clip;
        empty: its first), or a lapdrake MCAP recording.
    video: decode the endoscope video (false: black frames with the recorded stamps).
    logger_buffer_s: how much logger history each `{arm}_logger` buffer holds.
    operator: a replay energises nothing: disarmed unless set.
    The recording's own generation, shaft lengths and IMU mount override the rig's.
    """

    episode_path: str = ""
    episode: str = ""
    video: bool = True
    logger_buffer_s: float = 2.0
    operator: OperatorConfig = dataclasses.field(
        default_factory=lambda: OperatorConfig(armed=False, operator_enable=False))


@dataclasses.dataclass
class HardwareArm:
    """One FR3 and its instrument on the hardware bus.

    command_channel / status_channel: drake-franka-driver's `--lcm_command_channel` /
        `--lcm_status_channel` for this arm's driver (the driver's defaults are PANDA_COMMAND and
        PANDA_STATUS; two arms need one driver each, so the names get the arm as a suffix).
    jaw_channel: the instrument's jaw actuator command (lapdrake's own; HardwareCommandGate.jaw_message).
    logger_address / logger_name: the instrument logger to scan for over BLE (address first).
    """

    command_channel: str = "PANDA_COMMAND"
    status_channel: str = "PANDA_STATUS"
    jaw_channel: str = "LAPDRAKE_JAW_COMMAND"
    logger_address: str = ""
    logger_name: str = ""


@dataclasses.dataclass
class EvdevInput:
    """`station.evdev` (with `operator_input: evdev`): a foot switch as a Linux input device
    (lapdrake.hardware.evdev_input). device: its event file (`/dev/input/by-id/...-event-kbd` is stable
    across reboots); *_code: the key or button codes it sends (`evtest` shows them; -1 = none). The
    dead-man and the pedal are held from key-down to key-up; the toggles act on key-down, and the
    console's keyboard still gives them when stdin is a terminal. Defaults: BTN_0 (256) for the dead-man
    and BTN_1 (257) for the pedal, what a two-pedal switch presented as buttons sends; many switches
    present as keyboards instead (KEY_A 30, KEY_B 48, ...): say so here."""

    device: str = ""
    dead_man_code: int = 256
    pedal_code: int = 257
    arm_code: int = -1
    next_phase_code: int = -1
    take_over_code: int = -1
    estop_code: int = -1


@dataclasses.dataclass
class HardwareStation:
    """`station: !HardwareStation`: the FR3s through drake-franka-driver over LCM, the loggers over BLE,
    the endoscope through OpenCV capture, the console's pedal and switches as keys (docs/design.md §8;
    lapdrake.stations.hardware_station).

    lcm_url: "" is LCM's default UDP multicast (only ever inside a private network namespace off the
        robot network), "memq://" one process. A multicast URL stays on this host: `ttl=0` is added
        when it gives none, and a ttl > 0 is refused unless lcm_open (lapdrake.hardware.lcm_url).
    lcm_open: let LCM multicast leave this host (a ttl > 0 in lcm_url);
        warned on stderr. Anyone the multicast reaches can read status and publish commands.
    command_period_s: how often commands go out (100 Hz: the RCM IK's and the governor's rate, so
        each new command goes out once); status_period_s: how often a status stream is sampled (its
        newest message; the driver publishes at 1 kHz); expire_sec: the drivers' `--expire_sec` (a
        command older than this is dropped there); the diagram sends nothing while it lags the wall
        clock by more than half of it.
    *_stale_after_s: a stream silent this long holds the arms and disarms energy; recover_after_s: how
        long an arm's status must be sane again before it counts as healthy.
    resume_rate_rad_s: after a hold, the held command ramps back to the control stack's at this rate.
    logger_transport: "bleak" (a real adapter), "simulated" (the firmware model behind a transport at
        bleak's interface in this process: lapdrake.logger.ble_fake) or "sim_driver" (the loggers of
        `lapdrake sim-driver`, their notifications carried over the bus: lapdrake.logger.ble_lcm).
        logger_firmware: what the loggers' firmware sends (service and characteristic UUIDs, packet
        fields and scales, counter and clock widths, clock units): a firmware description
        (lapdrake.logger.firmware_description), a shipped name (`logger_firmware_*.yaml` under diagrams/)
        or a path; "" = lapdrake's own (logger_firmware_lapdrake_v1.yaml). The simulated loggers (in this
        process or the sim-driver's) send in the same layout. logger_characteristic_uuid: overrides the
        description's notify characteristic ("" = the description's).
    capture_device: a device index ("0"), a video file or a stream URL; "" = no camera (black frames).
    operator_input: "terminal" (the console's keyboard or a foot switch presented as keys: a held key
        is one pressed within the auto-repeat's timeout), "evdev" (a foot switch's real key-down and
        key-up from its input device, `evdev`: EvdevInput; key-up releases at once) or "scripted" (a
        test or a dry run: nobody at the console).
    real_hardware: must be true, and `lapdrake hardware` given --real-hardware, to command real robots.
    clock: "wall" (the rig: the diagram keeps the wall clock) or "sim_driver" (against `lapdrake
        sim-driver`: the diagram follows the simulated time it publishes on `sim_clock_channel`,
        lapdrake.hardware.clock.FollowedClock; every bound above is then in simulated seconds);
        clock_lost_after_s: host seconds without a clock message after which the sim-driver counts as
        gone (the followed clock runs on, so every stream goes stale and the arms hold).
    rig_lost_after_s: how long an arm's status (or, against the sim-driver, its clock) may be gone before
        `lapdrake hardware` ends the run: it holds and disarms at `status_stale_after_s` as for any
        stale stream, and past this bound it says in one line what was lost and when, writes its
        summary and exits 3 (lapdrake.hardware_run.rig_lost). 1 s by default: drake-franka-driver publishes
        on every 1 kHz libfranka cycle, so 1 s is 1000 missed periods; a driver that silent has lost
        libfranka's connection (the FR3 stops itself after a few missed cycles and then needs the
        operator's error recovery), so the rig will not come back by itself, and waiting longer only
        keeps up a console that commands nothing. Well inside the 5 s a surgeon should wait to be told.
    """

    lcm_url: str = ""
    lcm_open: bool = False
    left: HardwareArm = dataclasses.field(default_factory=lambda: HardwareArm(
        "PANDA_COMMAND_LEFT", "PANDA_STATUS_LEFT", "LAPDRAKE_JAW_COMMAND_LEFT"))
    right: HardwareArm = dataclasses.field(default_factory=lambda: HardwareArm(
        "PANDA_COMMAND_RIGHT", "PANDA_STATUS_RIGHT", "LAPDRAKE_JAW_COMMAND_RIGHT"))
    energy_channel: str = "LAPDRAKE_ENERGY_COMMAND"
    command_period_s: float = 0.01
    expire_sec: float = 0.1
    status_period_s: float = 0.01
    status_stale_after_s: float = 0.05
    logger_stale_after_s: float = 0.15
    camera_stale_after_s: float = 0.25
    recover_after_s: float = 0.5
    resume_rate_rad_s: float = 0.25
    logger_transport: str = "bleak"
    logger_firmware: str = ""
    logger_characteristic_uuid: str = ""
    logger_buffer_s: float = 2.0
    capture_device: str = ""
    operator_input: str = "terminal"
    evdev: EvdevInput = dataclasses.field(default_factory=EvdevInput)
    real_hardware: bool = False
    clock: str = "wall"
    sim_clock_channel: str = "LAPDRAKE_SIM_CLOCK"
    clock_lost_after_s: float = 2.0
    rig_lost_after_s: float = 1.0


StationConfig = typing.Union[SimStation, ReplayStation, HardwareStation]
