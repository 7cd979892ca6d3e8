"""ScriptedSurgeon: a virtual surgeon driving the same command path a policy will use."""

from typing import Callable

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem, NumericParameterIndex, ValueProducer

from lapdrake.contract import ARMS, ImmutableValue
from lapdrake.geometry import trocar_from_tip_position
from lapdrake.phases import phase_channels
from lapdrake.surgeon_plan import SurgeonPlan


class _Plan(ImmutableValue):
    """The plan as a state value: never mutated, so Context clones share it."""

    def __init__(self, plan: SurgeonPlan):
        self.plan = plan


class ScriptedSurgeon(LeafSystem):
    """Grasp approach → lift → cut approach → cut, in trocar coordinates, from a seeded SurgeonPlan.

    .. pydrake_system::

        name: ScriptedSurgeon
        input_ports:
        - episode_seed (optional)
        - cut_site (optional)
        output_ports:
        - left_trocar_target
        - right_trocar_target
        - left_jaw_command
        - right_jaw_command
        - energy_request
        - phase

    `{arm}_trocar_target` is [roll, depression, heading, depth] for the RCM controller; jaw commands are
    apertures 0..1; `energy_request` is a request (the EnergyInterlock decides); `phase` is the
    simulator-oracle [ordinal, fraction, time_to_boundary] of the plan (lapdrake.phases). Every output is
    a function of time and of the episode's plan, which lives in the Context: `plan` by default, or, when
    `plan_for_seed` is given and `episode_seed` (a uniform draw in [0, 1): a RandomSource that
    `Diagram.SetRandomContext` reseeds) is connected, the plan drawn for that seed at initialization.
    The plan's clock starts at the numeric parameter `plan_start_s` (default 0; before it, the plan's
    first sample): on hardware the surgeon starts at the hand-over, as a policy would
    (`set_plan_start`), not while the station is still connecting.

    With `looks` (the plan's `cut_aim` "look", SimStation only), `cut_site` is the simulator's p_WS of
    the deformed appendix's cut site (the StageMonitor's `cut_site`): the surgeon is the simulated human
    and may look at the scene; no system of the control stack reads it. A 100 Hz update latches, at the
    first tick at or after the plan's `reaim.look_s`, the shift of the dissector's remaining plan
    (`CutReaim.offset`) into the discrete state `cut_reaim` [dx, dy, dz, looked]; the right arm's samples
    add it, ramped in over the last approach segment. Unconnected, or a plan without `reaim`: no shift.
    """

    LOOK_PERIOD_S = 0.01

    def __init__(self, plan: SurgeonPlan, plan_for_seed: Callable[[int], SurgeonPlan] | None = None,
                 looks: bool = False):
        super().__init__()
        self._plan = plan
        self._plan_for_seed = plan_for_seed
        self._plan_index = self.DeclareAbstractState(AbstractValue.Make(_Plan(plan)))
        self._seed = None
        if plan_for_seed is not None:
            self._seed = self.DeclareVectorInputPort("episode_seed", 1)
            self.DeclareInitializationUnrestrictedUpdateEvent(self._draw_plan)
        self._start = self.DeclareNumericParameter(BasicVector([0.0]))
        depends = {self.time_ticket(), self.abstract_state_ticket(self._plan_index),
                   self.numeric_parameter_ticket(NumericParameterIndex(self._start))}
        self._site = self._reaim = None
        if looks:
            self._site = self.DeclareVectorInputPort("cut_site", 3)
            self._reaim = self.DeclareDiscreteState(np.zeros(4))
            self.DeclarePeriodicDiscreteUpdateEvent(self.LOOK_PERIOD_S, 0.0, self._look)
            depends.add(self.discrete_state_ticket(self._reaim))
        # Both arms' plan samples at the Context's time, once for every output that reads them (the
        # trocar targets and jaw commands are read at each control tick).
        self._samples = self.DeclareCacheEntry(
            "plan_samples", ValueProducer(allocate=lambda: AbstractValue.Make({}), calc=self._calc_samples),
            prerequisites_of_calc=depends)
        for arm in ARMS:
            self.DeclareVectorOutputPort(f"{arm}_trocar_target", 4,
                                         lambda c, o, arm=arm: self._trocar(c, o, arm),
                                         prerequisites_of_calc={self._samples.ticket()})
        for arm in ARMS:
            self.DeclareVectorOutputPort(
                f"{arm}_jaw_command", 1,
                lambda c, o, arm=arm: o.SetAtIndex(0, self._samples.Eval(c)[arm][2]),
                prerequisites_of_calc={self._samples.ticket()})
        self.DeclareVectorOutputPort("energy_request", 1,
                                     lambda c, o: o.SetAtIndex(0, self.plan_in(c).energy_request(self._plan_time(c))),
                                     prerequisites_of_calc=depends)
        self.DeclareVectorOutputPort("phase", 3, self._phase, prerequisites_of_calc=depends)

    @property
    def plan(self) -> SurgeonPlan:
        """The default plan (the one the diagram was built with)."""
        return self._plan

    def plan_in(self, context) -> SurgeonPlan:
        """The plan of the episode that `context` (this system's Context) runs."""
        return context.get_abstract_state(self._plan_index).get_value().plan

    def _draw_plan(self, context, state):
        if not self._seed.HasValue(context):
            return
        seed = int(self._seed.Eval(context)[0] * 2**31)
        state.get_mutable_abstract_state(self._plan_index).set_value(_Plan(self._plan_for_seed(seed)))

    def set_plan_start(self, context, t: float):
        """The plan's time 0 is `t` of this Context's time (this system's Context)."""
        context.get_mutable_numeric_parameter(self._start).SetAtIndex(0, float(t))

    def plan_start(self, context) -> float:
        return float(context.get_numeric_parameter(self._start).GetAtIndex(0))

    def _plan_time(self, context) -> float:
        return max(0.0, context.get_time() - self.plan_start(context))

    def _look(self, context, discrete_state):
        plan, t = self.plan_in(context), self._plan_time(context)
        x = context.get_discrete_state(self._reaim).value()
        if x[3] > 0.5 or plan.reaim is None or t < plan.reaim.look_s or not self._site.HasValue(context):
            return
        offset = plan.reaim.offset(self._site.Eval(context))
        discrete_state.get_mutable_vector(self._reaim).SetFromVector([*offset, 1.0])

    def cut_reaim(self, context) -> np.ndarray | None:
        """The dissector's latched shift p_WS seen − modelled (m), or None (no look yet, or none planned)."""
        if self._reaim is None:
            return None
        x = context.get_discrete_state(self._reaim).value()
        return x[:3].copy() if x[3] > 0.5 else None

    def _calc_samples(self, context, value):
        plan, t = self.plan_in(context), self._plan_time(context)
        samples = {arm: plan.sample(arm, t) for arm in ARMS}
        offset = self.cut_reaim(context)
        if offset is not None:
            p, roll, jaw = samples["right"]
            samples["right"] = (p + plan.reaim.ramp(t) * offset, roll, jaw)
        value.set_value(samples)

    def _trocar(self, context, output: BasicVector, arm: str):
        p, roll, _ = self._samples.Eval(context)[arm]
        output.SetFromVector(trocar_from_tip_position(self.plan_in(context).trocars[arm], p, roll).as_array())

    def _phase(self, context, output: BasicVector):
        phase, fraction, ttb = phase_channels(self._plan_time(context), self.plan_in(context).phase_boundaries_s)
        output.SetFromVector([float(phase[0]), float(fraction[0]), float(ttb[0])])
