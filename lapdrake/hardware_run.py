"""Running the hardware diagram: the safety refusal, the hand-over check, the latency budget, the loop.

`run_hardware` is what `lapdrake hardware` does (apps/hardware.py is a thin layer over it):

1. Refuses to command real robots unless the scenario says `station.real_hardware: true` *and* the
   caller passes `real_hardware=True`; with `simulated_driver=True` the drivers are SimulatedFrankaDrivers
   on this process's `memq://` bus (and the loggers simulated unless the scenario names real ones).
2. Builds the diagram with `build_diagram` and starts it on the wall clock (`start_on_wall_clock`).
3. Waits (up to `connect_timeout_s`) until every stream has been healthy for a while (`wait_connected`), then runs the **hand-over check** of the paper's
   deployment (`handover_check`): each arm's measured joint state inside the joint limits less the
   governor's margin, the IK conditioning above the governor's minimum, the RCM error below the abort
   bound, and — with a policy — each instrument channel of the compensated observation inside the
   demonstration band (the training range stored in the checkpoint's min-max normaliser). It prints
   what passed and what did not; the control stack's governor makes the same conditioning and limit
   checks itself at hand-over, so a failed check here is a warning of the abort to come.
4. `dry_run`: measures and prints the latency budget (`latency_budget`: observation age of each logger
   channel group and the endoscope, the arm's pure delay, inference when a policy runs) and the `j0` it
   implies at the action period, beside the paper's in-vivo j0 = {2, 2, 1, 1}; sends no command.
5. Otherwise runs for `duration_s` with a live status line; the console's keys drive the shared autonomy
   (n: next phase — only the ordinal is replaced, the timing channels stay predicted; t: take over / hand
   back; e: e-stop; space: dead-man; a: arm), and `meshcat` draws the measured state. Returns a JSON-ready
   summary. With `record_path` the
   run is recorded by the same MCAP recorder as a simulation (closed as ended when it ran its course),
   with the surgeon's phase keypresses as its phase labels (`keypress_phase_boundaries`).
6. **A lost rig ends the run** (`rig_lost`): an arm's status silent for `station.rig_lost_after_s`
   (default 1 s), or against the sim-driver its clock lost (`station.clock_lost_after_s` of host time).
   The arms already hold and energy is disarmed (a stale status holds at `status_stale_after_s`); the
   run stops there, makes sure the gate holds (`_hold_after_loss`), and returns its summary with a
   `rig_lost` record whose `line` says what was lost and when; `lapdrake hardware` prints it and exits
   `RIG_LOST_EXIT_STATUS` (3) after writing the summary.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time

import numpy as np

from lapdrake import contract
from lapdrake.contract import ARMS
from lapdrake.episode_runner import run_chunks
from lapdrake.scenario import Scenario, ScenarioError
from lapdrake.stations.config import HardwareStation

PAPER_J0 = {"tip": 2, "roll": 2, "jaw": 1, "energy": 1}
FR3_PURE_DELAY_S = 0.085


def check_may_command(scenario: Scenario, simulated_driver: bool, real_hardware: bool) -> None:
    if not isinstance(scenario.station, HardwareStation):
        raise ScenarioError(f"scenario key `station`: lapdrake hardware needs a !HardwareStation, not "
                            f"!{type(scenario.station).__name__}")
    if scenario.station.clock == "sim_driver":
        if simulated_driver:
            raise ScenarioError("scenario key `station.clock` = 'sim_driver' follows `lapdrake sim-driver` in "
                                "another process: not with --simulated-driver (simulated drivers in this process)")
        return  # the simulated rig: no robot to refuse
    if simulated_driver:
        return
    if not (real_hardware and scenario.station.real_hardware):
        raise ScenarioError("refusing to command real robots: set `station.real_hardware: true` in the scenario "
                            "and pass --real-hardware (or run --simulated-driver)")
    if scenario.station.lcm_url in ("", "memq://"):
        raise ScenarioError("scenario key `station.lcm_url`: name the rig's LCM URL explicitly for real hardware "
                            "(memq:// reaches no driver; the default multicast is not chosen silently)")


def _port(built, context, name, system=None):
    """The built diagram's exported output `name` (builder.EXPORTED_OUTPUTS), or `system`'s own output
    (a simulated driver's report: not part of the diagram under test)."""
    if system is None:
        return built.output(context, name)
    return system.GetOutputPort(name).Eval(system.GetMyContextFromRoot(context))


@dataclasses.dataclass
class Check:
    name: str
    passed: bool
    detail: str

    def line(self) -> str:
        return f"  [{'PASS' if self.passed else 'FAIL'}] {self.name}: {self.detail}"


def demonstration_band(checkpoint: str):
    """(low, high) of the policy observation (contract.OBS_NAMES) in the checkpoint's training data (its
    min-max normaliser: offset ± scale), or None without a checkpoint."""
    if not checkpoint:
        return None
    from lapdrake.learning.policy import load_checkpoint
    state = load_checkpoint(checkpoint).get("ema") or {}  # the normaliser's buffers travel in the weights
    offset = next((v for k, v in state.items() if k.endswith("normalizer.obs_offset")), None)
    scale = next((v for k, v in state.items() if k.endswith("normalizer.obs_scale")), None)
    if offset is None or scale is None:
        return None
    offset, scale = np.asarray(offset.cpu(), float), np.asarray(scale.cpu(), float)
    return offset - scale, offset + scale


def wait_connected(built, context, advance, timeout_s: float, healthy_for_s: float = 0.3,
                   step_s: float = 0.1) -> None:
    """Connect: advances (`advance(t)`) until every stream has been healthy for `healthy_for_s` (the
    gate holding nothing but the operator's own switches, and no arm still ramping back from a hold), or
    `timeout_s` of diagram time. Not at the first healthy tick: a stream that just recovered from a
    start-up fault has had no time to show it stays up, and a plan (or a policy) starting at the tick
    a hold ends starts on an arm whose command is only then coming back."""
    t_connect = context.get_time()
    healthy_since = None
    while context.get_time() - t_connect < timeout_s:
        advance(context.get_time() + step_s)
        report = _port(built, context, "hardware_report")
        reason = report.hold_reason
        ok = not reason.endswith("_UNHEALTHY") and reason not in ("NO_STATE", "INITIALIZING") and not any(report.resuming)
        if not ok:
            healthy_since = None
        elif healthy_since is None:
            healthy_since = context.get_time()
        if healthy_since is not None and context.get_time() - healthy_since >= healthy_for_s - 1e-9:
            break


def handover_check(built, context, scenario: Scenario, band=None) -> list[Check]:
    """The hand-over checks of the paper's deployment on the measured state now (see the module)."""
    gov = scenario.control.governor
    checks = []
    for arm in ARMS:
        kin = built.kinematics[arm]
        x = np.asarray(_port(built, context, contract.robot_state_port(arm)), float)
        q = x[:7]
        if not np.all(np.isfinite(q)):
            checks.append(Check(f"{arm} joint state", False, "no sane status from the driver"))
            continue
        clearance = np.minimum(q - kin.q_min, kin.q_max - q)
        j = int(np.argmin(clearance))
        checks.append(Check(f"{arm} joint limits", bool(clearance.min() >= gov.joint_limit_margin_rad),
                            f"nearest joint {j + 1} {clearance[j]:.3f} rad from its limit (margin "
                            f"{gov.joint_limit_margin_rad:.3f})"))
        cond = float(kin.inverse_condition(q))
        checks.append(Check(f"{arm} IK conditioning", bool(cond >= gov.min_inverse_condition),
                            f"inverse condition {cond:.4f} (minimum {gov.min_inverse_condition:.4f})"))
        rcm = float(kin.rcm_error(q))
        checks.append(Check(f"{arm} RCM error", bool(rcm <= gov.abort_rcm_error_m),
                            f"{1e3 * rcm:.2f} mm (abort {1e3 * gov.abort_rcm_error_m:.1f} mm)"))
        buffer = _port(built, context, contract.logger_port(arm))
        counts = {name: len(buffer.channels[name]) for name in contract.LOGGER_CHANNELS}
        checks.append(Check(f"{arm} logger streaming", all(counts.values()),
                            ", ".join(f"{k} {v}" for k, v in counts.items())))
    if band is not None and built.has_output("observation"):
        obs = _port(built, context, "observation")
        values = np.asarray(obs.obs, float).reshape(-1)
        if values.size == len(contract.OBS_NAMES) and obs.valid:
            lo, hi = band
            for name, v, a, b in zip(contract.OBS_NAMES, values, lo, hi):
                checks.append(Check(f"{name} in demonstration band", bool(a <= v <= b),
                                    f"{v:.3f} in [{a:.3f}, {b:.3f}]"))
        else:
            checks.append(Check("instrument channels in demonstration band", False,
                                "no compensated observation yet"))
    elif band is None:
        checks.append(Check("instrument channels in demonstration band", True,
                            "not checked: no policy checkpoint (no demonstration band)"))
    return checks


def latency_budget(built, context, scenario: Scenario, inference_s: float = 0.0) -> dict:
    """Observation age per channel group now (the newest sample's age on the station clock), the arm's
    pure delay and inference, and the j0 they imply at the executor's action period."""
    io = built.hardware.io
    now = io.clock.now()
    ages = {}
    for arm in ARMS:
        buffer = _port(built, context, contract.logger_port(arm))
        for name in contract.LOGGER_CHANNELS:
            c = buffer.channels[name]
            ages[f"{arm}.{name}"] = float(now - c.host_time_s[-1]) if len(c) else math.inf
    image = _port(built, context, contract.ENDOSCOPE_IMAGE)
    ages["endoscope"] = float(now - image.capture_time_s) if np.isfinite(image.capture_time_s) else math.inf
    period = scenario.control.executor.action_period_s
    groups = {"tip": ("imu", "tof"), "roll": ("imu",), "jaw": ("hall",), "energy": ("hall",)}
    j0 = {}
    for group, channels in groups.items():
        age = max([ages[f"{arm}.{c}"] for arm in ARMS for c in channels] + [ages["endoscope"]
                                                                              if math.isfinite(ages["endoscope"]) else 0.0])
        delay = FR3_PURE_DELAY_S if group in ("tip", "roll") else 0.0  # the jaws and the ESU: no arm delay
        total = age + inference_s + delay
        j0[group] = {"observation_age_s": age, "arm_delay_s": delay, "inference_s": inference_s,
                     "total_s": total, "j0": int(math.ceil(total / period)) if math.isfinite(total) else None}
    return {"ages_s": ages, "action_period_s": period, "j0": j0, "paper_j0": PAPER_J0}


def keypress_phase_boundaries(presses, end_s) -> list:
    """The phase labels of a hardware session from the surgeon's keypresses: phase 0 from the start (0),
    each `n` press the start of the next phase, the last phase to `end_s`. Complete (len(PHASES) + 1
    increasing boundaries) only if the surgeon pressed `n` at least len(PHASES) − 1 times; presses past
    the last phase are ignored (the phase source stays in it). An incomplete labelling is recorded as
    pressed, and a replay treats the episode as unlabelled."""
    from lapdrake.contract import PHASES
    starts = sorted(float(t) for t, key in presses if key == "n")[:len(PHASES) - 1]
    end = [float(end_s)] if end_s is not None and len(starts) == len(PHASES) - 1 else []
    return [0.0] + starts + end


def status_line(built, context) -> str:
    gate = _port(built, context, "hardware_report")
    parts = [f"t={context.get_time():6.2f}", f"hold={gate.hold_reason or '-'}", f"armed={int(gate.armed)}",
             f"energy={int(gate.energised)}", f"op={int(_port(built, context, contract.OPERATOR_ENABLE)[0])}"]
    for arm in ARMS:
        g = _port(built, context, f"{arm}_governor_status")
        e = float(_port(built, context, f"{arm}_rcm_error")[0])
        parts.append(f"{arm}={g.mode}/{g.reason} rcm={1e3 * e:.2f}mm")
    if built.has_output("phase"):
        parts.append(f"phase={int(_port(built, context, 'phase')[0])}")
    parts.append(f"late={gate.late_skipped}")
    return " ".join(parts)


RIG_LOST_EXIT_STATUS = 3  # `lapdrake hardware`'s exit status when the rig was lost (2: bad input, 1: a bug)


def rig_lost(built, context, io, station: HardwareStation) -> dict | None:
    """What of the rig is gone now, or None: against the sim-driver its clock (`FollowedClock.lost()`: no
    message for `station.clock_lost_after_s` of host time), else an arm's status silent (or never heard)
    for `station.rig_lost_after_s` of diagram time. Returns {"what", "last_heard_s", "silent_s", "line"}."""
    t = context.get_time()
    if getattr(io.clock, "followed", False) and io.clock.lost():
        last = io.clock.last_heard_s()
        return {"what": f"the sim-driver's clock on {io.clock.channel}", "last_heard_s": last, "silent_s": None,
                "line": f"the sim-driver's clock on {io.clock.channel}: last heard at t={last:.2f} s, then nothing "
                        f"for {station.clock_lost_after_s:.1f} s of host time (station.clock_lost_after_s)"}
    for arm in ARMS:
        report = _port(built, context, f"{arm}_status_report")
        silent = t - report.last_seen_s
        if silent > station.rig_lost_after_s:
            channel = getattr(station, arm).status_channel
            heard = (f"last heard at t={report.last_seen_s:.2f} s, silent {silent:.2f} s" if report.messages
                     else "never heard")
            return {"what": f"the {arm} arm's status on {channel}", "last_heard_s": report.last_seen_s,
                    "silent_s": silent,
                    "line": f"the {arm} arm's status on {channel}: {heard} (station.rig_lost_after_s = "
                            f"{station.rig_lost_after_s:.2f} s)"}
    return None


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


def run_hardware(scenario: Scenario, *, simulated_driver: bool = False, real_hardware: bool = False,
                 duration_s: float | None = None, dry_run: bool = False, record_path: str | None = None,
                 operator=None, connect_timeout_s: float = 5.0, status_period_s: float = 0.5,
                 meshcat=None, out="stdout", placement=None, driver_faults: dict | None = None) -> dict:
    from lapdrake.builder import build_diagram
    from lapdrake.stations.hardware_station import advance_to, make_hardware_io, start_on_wall_clock
    from lapdrake.stations.rig import resolve_rig

    check_may_command(scenario, simulated_driver, real_hardware)
    overrides = {}
    if simulated_driver:
        overrides["station.lcm_url"] = "memq://"
        station = scenario.station
        if not (station.left.logger_address or station.left.logger_name) or station.logger_transport == "bleak":
            overrides["station.logger_transport"] = "simulated"
    if dry_run:
        overrides["control.driver"] = "none"
    scenario = scenario.with_overrides(overrides)  # a copy: the caller's scenario is never changed
    station = scenario.station
    if scenario.control.driver == "policy" and not station.capture_device:
        # The policy's observation is made at endoscope frames: without a camera it would never act.
        raise ScenarioError("control.driver policy needs the endoscope: scenario key `station.capture_device` "
                            "is empty (give the camera, a video file or the sim-driver's stream URL)")
    duration_s = scenario.duration_s if duration_s is None else duration_s
    io = make_hardware_io(station, resolve_rig(scenario.rig), duration_s=duration_s + connect_timeout_s,
                          operator=operator)
    io.dry_run = dry_run
    built = build_diagram(scenario, meshcat=meshcat, record_path=record_path, hardware_io=io,
                          simulated_drivers=dict(driver_faults or {}) if simulated_driver else None,
                          placement=placement)
    if built.phase_source is not None and scenario.control.phase_source == "manual":
        phase = built.phase_source
        io.operator.on_press = lambda key: phase.advance() if key == "n" else None
    if out == "stdout":
        out = sys.stdout  # looked up now, not at import (a caller may have replaced it)
    say = (lambda line: print(line, file=out, flush=True)) if out is not None else (lambda line: None)
    summary: dict = {"dry_run": dry_run, "simulated_driver": simulated_driver}
    ended_by = None
    try:
        simulator = start_on_wall_clock(built.diagram, io)
        context = simulator.get_context()
        surgeon = built.scripted_surgeon
        if surgeon is not None:  # its first sample until the hand-over (its clock would run from t = 0,
            # and jump back to the plan's start at the hand-over: the arm reversing 0.4 s of motion)
            surgeon.set_plan_start(surgeon.GetMyMutableContextFromRoot(simulator.get_mutable_context()), math.inf)
        t_connect = context.get_time()
        wait_connected(built, context, lambda t: advance_to(simulator, io, t), connect_timeout_s)
        summary["connected_after_s"] = context.get_time() - t_connect
        summary["connect_hold_reason"] = _port(built, context, "hardware_report").hold_reason
        checks = handover_check(built, context, scenario, demonstration_band(scenario.control.policy_checkpoint))
        say("hand-over check:")
        for c in checks:
            say(c.line())
        summary["handover"] = [dataclasses.asdict(c) for c in checks]
        if surgeon is not None and not dry_run:  # the scripted surgeon starts at the hand-over, as a policy
            surgeon.set_plan_start(surgeon.GetMyMutableContextFromRoot(simulator.get_mutable_context()),
                                   context.get_time())
            summary["plan_start_s"] = context.get_time()
        if dry_run:
            advance_to(simulator, io, context.get_time() + 1.0)  # a second of streams for the ages
            budget = latency_budget(built, context, scenario)
            summary["latency_budget"] = budget
            say("latency budget (observation age + inference + arm pure delay → j0 at "
                f"{budget['action_period_s']:.2f} s):")
            for group, b in budget["j0"].items():
                say(f"  {group:6s} age {1e3 * b['observation_age_s']:6.1f} ms + inference "
                    f"{1e3 * b['inference_s']:.1f} ms + arm {1e3 * b['arm_delay_s']:.0f} ms = "
                    f"{1e3 * b['total_s']:6.1f} ms → j0 {b['j0']} (paper in vivo {PAPER_J0[group]})")
        else:
            next_status = context.get_time()
            lost = None

            def after_chunk(_t, _wall_s):  # every 0.1 s of the diagram's clock: the rig, the status line
                nonlocal lost, next_status
                lost = rig_lost(built, context, io, station)
                if lost is not None:
                    lost["host_time_s"] = {"detected": time.time()}  # Unix time: comparable with a kill's
                    return "rig lost"
                if context.get_time() >= next_status:
                    say(status_line(built, context))
                    next_status += status_period_s
                return None

            run_chunks(simulator, context.get_time() + duration_s, chunk_s=0.1, on_chunk=after_chunk,
                       advance=lambda t: advance_to(simulator, io, t, stop_when_lost=True), catch_interrupt=False,
                       catch_simulator_errors=False)
            if lost is not None:
                summary["rig_lost"] = _hold_after_loss(built, simulator, io, lost)
                summary["rig_lost"]["host_time_s"]["held"] = time.time()
        ended_by = "dry_run" if dry_run else ("rig lost" if "rig_lost" in summary else "duration")
        gate = _port(built, context, "hardware_report")
        summary["gate"] = {"published": gate.published, "late_skipped": gate.late_skipped,
                           "holds": [list(h) for h in gate.holds], "hold_reason": gate.hold_reason}
        summary["status_faults"] = {arm: [list(f) for f in _port(built, context, f"{arm}_status_report").faults]
                                    for arm in ARMS}
        summary["status_age_s"] = {}
        for arm in ARMS:
            ages = np.asarray(_port(built, context, f"{arm}_status_report").ages_s, float)
            summary["status_age_s"][arm] = ({"median": float(np.median(ages)), "p99": float(np.percentile(ages, 99)),
                                             "n": int(ages.size)} if ages.size else None)
        summary["loggers"] = dict(zip(ARMS, _port(built, context, "logger_report")))
        log = _port(built, context, "energy_log")
        summary["interlock"] = {"grants": log.num_grants, "denials": log.denials_by_reason,
                                "granted_with_jaw_open_s": log.granted_with_jaw_open_s}
        summary["governor"] = {arm: dataclasses.asdict(_port(built, context, f"{arm}_governor_status"))
                               for arm in ARMS}
        if built.policy is not None and not built.policy.synchronous:
            # The inference time on this machine, as the arms waited for it (seconds per adopted chunk).
            policy_context = built.policy.GetMyContextFromRoot(context)
            times = np.asarray(built.policy.inference_wall_s(policy_context), float)
            summary["policy"] = {"chunks_adopted": int(times.size),
                                 "inference_wall_s": ({"median": float(np.median(times)),
                                                       "p95": float(np.percentile(times, 95)),
                                                       "max": float(times.max())} if times.size else None),
                                 "last_error": built.policy.last_error(policy_context)}
        if io.grabber is not None:
            summary["endoscope"] = {"source": io.grabber.source, "frames": io.grabber.frames,
                                    "reconnects": io.grabber.reconnects}
        summary["wall_lag_s"] = io.clock.now() - context.get_time()
        if getattr(io.clock, "followed", False):
            summary["clock"] = {"followed": station.sim_clock_channel, "messages": io.clock.messages,
                                "rate": io.clock.rate, "lost": io.clock.lost(), "epoch_s": io.clock.epoch_s,
                                "first_messages": [list(m) for m in io.clock.first_messages]}
        summary["ran_s"] = context.get_time()
        if built.simulated_drivers:
            summary["drivers"] = {}
            for arm, d in built.simulated_drivers.items():
                r = _port(built, context, "driver_report", d)
                ages = np.asarray(r.ages_s, float)
                summary["drivers"][arm] = {"accepted": r.accepted, "expired": r.expired,
                                           "command_age_median_s": float(np.median(ages)) if ages.size else None,
                                           "command_age_p99_s": float(np.percentile(ages, 99)) if ages.size else None}
    finally:
        io.close()
        if built.policy is not None:
            # Join the inference thread before the interpreter exits: a daemon thread still inside torch
            # at exit aborted the process after its summary ("terminate called without an active exception").
            built.policy.close()
        if "rig_lost" in summary:
            summary["rig_lost"]["host_time_s"]["closed"] = time.time()
        if built.recorder is not None:
            # Ended as planned: replayable as a whole episode; interrupted: reads back as truncated.
            labels = None
            if built.surgeon_plan is not None:  # the scripted surgeon's plan, from the hand-over
                labels = {"phase_boundaries_s": [float(b) + summary.get("plan_start_s", 0.0)
                                                 for b in built.surgeon_plan.phase_boundaries_s],
                          "source": "scripted plan"}
            elif scenario.control.phase_source == "manual":
                labels = {"phase_boundaries_s": keypress_phase_boundaries(io.operator.presses, summary.get("ran_s")),
                          "source": "keypress"}
            built.recorder.close(ended_by=ended_by, sim_s=summary.get("ran_s"), phase_labels=labels)
    return _jsonable(summary)


def _hold_after_loss(built, simulator, io, lost: dict, settle_host_s: float = 2.0) -> dict:
    """The rig is gone: make sure the gate holds and energy is off before the run ends. On the wall clock
    it already does (a stale status holds at status_stale_after_s, long before rig_lost_after_s); on a
    lost followed clock the diagram's time runs on at the clock's last rate until every stream is stale
    and the gate holds, for at most `settle_host_s` of host time. Returns the loss's record for the summary."""
    from lapdrake.stations.hardware_station import advance_to
    context = simulator.get_context()
    end = time.monotonic() + settle_host_s
    gate = _port(built, context, "hardware_report")
    while (not gate.hold_reason or gate.armed or gate.energised) and time.monotonic() < end:
        advance_to(simulator, io, context.get_time() + 0.01)
        gate = _port(built, context, "hardware_report")
    held = bool(gate.hold_reason) and not gate.armed and not gate.energised
    held_at = None
    for t_change, reason in reversed(gate.holds):  # the start of the hold in force now
        if not reason:
            break
        held_at = t_change
    return dict(lost, at_s=context.get_time(), held=held, held_since_s=held_at, hold_reason=gate.hold_reason,
                line=f"rig lost at t={context.get_time():.2f} s: {lost['line']}; "
                     + (f"held and disarmed ({gate.hold_reason}) since t={held_at:.2f} s" if held
                        else f"NOT held: {gate.hold_reason or 'no hold'}, armed={int(gate.armed)}"))


def serve_simulated_drivers(scenario: Scenario, duration_s: float, out="stdout") -> dict:
    """The other side of the wire in its own process: a SimulatedFrankaDriver per arm on the scenario's
    LCM URL (UDP multicast only inside a private network namespace), on the wall clock, for duration_s.
    Returns each driver's counts and the wall-clock age of the commands it accepted."""
    from pydrake.systems.framework import DiagramBuilder
    from lapdrake.systems.hardware.lcm_bus_handler import LcmBusHandler
    from pydrake.systems.analysis import Simulator
    from lapdrake.hardware.clock import HostClock
    from lapdrake.hardware.lcm_url import make_lcm
    from lapdrake.stations.hardware_station import HardwareIo, add_simulated_drivers, simulated_driver_start

    if not isinstance(scenario.station, HardwareStation):
        raise ScenarioError("the simulated drivers serve a !HardwareStation scenario's channels")
    station = scenario.station
    lcm = make_lcm(station.lcm_url, station.lcm_open)
    io = HardwareIo(lcm=lcm, clock=HostClock(), links={})
    builder = DiagramBuilder()
    builder.AddNamedSystem("lcm_interface", LcmBusHandler(lcm))  # not LcmInterfaceSystem: see its docstring
    drivers = add_simulated_drivers(builder, station, io, simulated_driver_start(scenario))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.set_target_realtime_rate(1.0)
    io.clock.restart()
    simulator.Initialize()
    if out == "stdout":
        out = sys.stdout
    if out is not None:
        print(f"simulated FR3 drivers serving {[getattr(station, a).command_channel for a in ARMS]} for "
              f"{duration_s:.1f} s", file=out, flush=True)
    run_chunks(simulator, duration_s, catch_interrupt=False, catch_simulator_errors=False)
    context = simulator.get_context()
    summary = {}
    for arm, d in drivers.items():
        r = d.GetOutputPort("driver_report").Eval(d.GetMyContextFromRoot(context))
        ages = np.asarray(r.ages_s, float)
        summary[arm] = {"accepted": r.accepted, "expired": r.expired,
                        "command_age_median_s": float(np.median(ages)) if ages.size else None,
                        "command_age_p99_s": float(np.percentile(ages, 99)) if ages.size else None}
    return _jsonable(summary)
