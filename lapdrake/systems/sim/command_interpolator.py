"""CommandInterpolator: a first-order hold of joint position commands, as a robot driver does."""

import numpy as np
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import LinearSystem


class CommandInterpolator(Diagram):
    """Turns position commands arriving every `period_s` into a smooth desired state (q, q̇).

    .. pydrake_system::

        name: CommandInterpolator
        input_ports:
        - position
        output_ports:
        - state

    At each period the newest command becomes the ramp's end point and the previous one its start;
    between updates `state` = [q_prev + s·(q_new − q_prev), (q_new − q_prev)/period_s] with s the elapsed
    fraction of the period, read at the plant's steps (`plant_step_s`, which must divide `period_s`).
    Differentiating a zero-order-hold staircase instead (what a discrete derivative does at the plant
    step) produces velocity spikes that saturate the joint torques and break the RCM; a ramp delays every
    joint by the same one period, which keeps the configuration on the RCM-consistent path.

    Two of Drake's C++ LinearSystems, so that nothing of Python runs at the plant's rate:
    - the sampler, every `period_s`: x = [q_new, q_prev] ← [command, q_new]; it outputs the ramp's
      velocity v = (q_new − q_prev)/period_s;
    - the ramp, every `plant_step_s`: q ← q + h·v, and `state` = [q + h·v, v] — the position the ramp
      reaches by the end of the plant step being taken, which is where the ramp is at the plant's own
      update time (all discrete updates of a step read the values from before it).
    A non-finite command is not filtered here: the safety governor in front of every station holds it.
    """

    def __init__(self, num_joints: int, period_s: float, initial_position=None, plant_step_s: float | None = None):
        """initial_position: where the ramp starts (the Context's default state), e.g. the arm's
        initial configuration, so that the first plant step sees no jump; default zeros.
        plant_step_s: the plant's time step (default: period_s / 5)."""
        super().__init__()
        n = int(num_joints)
        h = float(plant_step_s) if plant_step_s else period_s / 5.0
        steps = period_s / h
        if abs(steps - round(steps)) > 1e-9 or round(steps) < 1:
            raise ValueError(f"the plant step {h} s must divide the command period {period_s} s")
        eye, zero = np.eye(n), np.zeros((n, n))
        builder = DiagramBuilder()
        sampler = builder.AddNamedSystem("command_sampler", LinearSystem(
            A=np.block([[zero, zero], [eye, zero]]), B=np.vstack([eye, zero]),
            C=np.hstack([eye, -eye]) / period_s, D=np.zeros((n, n)), time_period=period_s))
        ramp = builder.AddNamedSystem("command_ramp", LinearSystem(
            A=eye, B=h * eye, C=np.vstack([eye, zero]), D=np.vstack([h * eye, eye]), time_period=h))
        builder.Connect(sampler.get_output_port(), ramp.get_input_port())
        builder.ExportInput(sampler.get_input_port(), "position")
        builder.ExportOutput(ramp.get_output_port(), "state")
        builder.BuildInto(self)
        self._sampler, self._ramp = sampler, ramp
        q0 = np.zeros(n) if initial_position is None else np.asarray(initial_position, float)
        sampler.configure_default_state(np.concatenate([q0, q0]))
        ramp.configure_default_state(q0)

    def set_initial_position(self, context, q) -> None:
        """Starts the ramp at rest at q in this system's `context`."""
        q = np.asarray(q, float)
        self.GetMutableSubsystemContext(self._sampler, context).SetDiscreteState(np.concatenate([q, q]))
        self.GetMutableSubsystemContext(self._ramp, context).SetDiscreteState(q)
