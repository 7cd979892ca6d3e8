"""EndoscopeCapture: turns the rendered endoscope image into the station's timestamped frame stream."""

import threading

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import FramePoseVector, GeometryConfigurationVector
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import ImageRgba8U

from lapdrake.contract import TimestampedImage


class EndoscopeRenderer:
    """Renders the endoscope's colour image of the scene at given plant geometry poses and deformable
    configurations: what the station's RgbdSensor renders at those (the same camera, pose and render
    engine), in a SceneGraph Context of its own whose plant ports are fixed to the values given.

    A pure function of its arguments; the scratch Context is a resource (made at the first render,
    every input overwritten before each), not episode state. `render_count` counts the renders done, a
    diagnostic for tests and benchmarks. Renders are serialized (one scratch Context).
    """

    def __init__(self, scene_graph, source_id, color_camera, parent_frame_id, X_PC):
        self._scene_graph, self._source_id = scene_graph, source_id
        self._camera, self._parent, self._X_PC = color_camera, parent_frame_id, X_PC
        self._context = None
        self._lock = threading.Lock()
        self.render_count = 0

    def __call__(self, geometry_pose: AbstractValue, configuration: AbstractValue) -> np.ndarray:
        """The (H, W, 3) uint8 RGB image, read-only."""
        with self._lock:
            if self._context is None:
                self._context = self._scene_graph.CreateDefaultContext()
            sg = self._scene_graph
            sg.get_source_pose_port(self._source_id).FixValue(self._context, geometry_pose)
            sg.get_source_configuration_port(self._source_id).FixValue(self._context, configuration)
            image = sg.get_query_output_port().Eval(self._context).RenderColorImage(
                self._camera, self._parent, self._X_PC)
            self.render_count += 1
        rgb = np.array(image.data[:, :, :3], copy=True)
        rgb.setflags(write=False)
        return rgb


class FrameRenderedOnRead(TimestampedImage):
    """A TimestampedImage whose pixels are rendered when something first reads `rgb` (then kept): the
    scene's geometry as it was at the capture, rendered later by an EndoscopeRenderer. Its pixels are the
    ones an immediate render would have given; a frame nobody reads is never rendered."""

    def __init__(self, capture_time_s: float, frame_index: int, renderer, geometry_pose, configuration):
        object.__setattr__(self, "capture_time_s", float(capture_time_s))
        object.__setattr__(self, "frame_index", int(frame_index))
        object.__setattr__(self, "_render", (renderer, geometry_pose, configuration))
        object.__setattr__(self, "_rgb", None)
        object.__setattr__(self, "_lock", threading.Lock())

    @property
    def rgb(self) -> np.ndarray:
        with self._lock:
            if self._rgb is None:
                renderer, geometry_pose, configuration = self._render
                object.__setattr__(self, "_rgb", renderer(geometry_pose, configuration))
                object.__setattr__(self, "_render", None)  # the scene's poses are no longer needed
            return self._rgb

    @property
    def rendered(self) -> bool:
        """Whether the pixels have been rendered (read) yet."""
        return self._rgb is not None

    def __repr__(self):
        return f"FrameRenderedOnRead(capture_time_s={self.capture_time_s}, frame_index={self.frame_index})"


class EndoscopeCapture(LeafSystem):
    """Samples the endoscope at its frame rate and delivers each frame late, as a capture card would.

    .. pydrake_system::

        name: EndoscopeCapture
        input_ports:
        - color_image
        output_ports:
        - endoscope_image

    or, rendering on read (`renderer` given):

    .. pydrake_system::

        name: EndoscopeCapture
        input_ports:
        - geometry_pose
        - deformable_configuration
        output_ports:
        - endoscope_image

    A frame sampled at true time t carries the host capture stamp t + latency and becomes visible on
    `endoscope_image` (contract.TimestampedImage, RGB uint8) only at that time: the endoscope path's own
    capture latency (docs/design.md §3, in vivo 55 ms). Frames are sampled by a periodic event at `rate_hz`.

    With `color_image` (an RgbdSensor's), every frame is rendered at its sample. With a `renderer`
    (EndoscopeRenderer), the sample keeps only the plant's `geometry_pose` and
    `deformable_configuration` at t (the values its SceneGraph renders from) and the frame is a
    FrameRenderedOnRead: rendered when a consumer first reads its pixels, to the same pixels, and not at
    all when none does (a policy reads the frames of the steps it infers; stamps and frame indices are
    what every consumer else reads).
    """

    def __init__(self, rate_hz: float = 30.0, latency_s: float = 0.055, renderer: EndoscopeRenderer | None = None):
        super().__init__()
        self._period = 1.0 / rate_hz
        self._latency = latency_s
        self._renderer = renderer
        if renderer is None:
            self.DeclareAbstractInputPort("color_image", AbstractValue.Make(ImageRgba8U()))
        else:
            self._poses = self.DeclareAbstractInputPort("geometry_pose", AbstractValue.Make(FramePoseVector()))
            self._configuration = self.DeclareAbstractInputPort(
                "deformable_configuration", AbstractValue.Make(GeometryConfigurationVector()))
        # In-flight frames (captured, not yet delivered), oldest first, and the delivered frame.
        self._pending = self.DeclareAbstractState(AbstractValue.Make(()))
        self._delivered = self.DeclareAbstractState(AbstractValue.Make(TimestampedImage()))
        self._count = self.DeclareDiscreteState(1)
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._period, 0.0, self._capture)
        self.DeclareAbstractOutputPort(
            "endoscope_image", lambda: AbstractValue.Make(TimestampedImage()), self._output,
            prerequisites_of_calc={self.abstract_state_ticket(self._delivered)})

    @property
    def renderer(self) -> EndoscopeRenderer | None:
        return self._renderer

    def _frame(self, context, capture_time_s: float, index: int) -> TimestampedImage:
        if self._renderer is not None:
            return FrameRenderedOnRead(capture_time_s, index, self._renderer,
                                       self._poses.EvalAbstract(context).Clone(),
                                       self._configuration.EvalAbstract(context).Clone())
        rgb = np.array(self.get_input_port(0).Eval(context).data[:, :, :3], copy=True)
        rgb.setflags(write=False)  # TimestampedImage is immutable: consumers copy before they write
        return TimestampedImage(capture_time_s=capture_time_s, rgb=rgb, frame_index=index)

    def _capture(self, context, state):
        t = context.get_time()
        pending = list(context.get_abstract_state(self._pending).get_value())
        index = int(context.get_discrete_state(self._count).GetAtIndex(0))
        pending.append(self._frame(context, t + self._latency, index))
        state.get_mutable_discrete_state(self._count).SetAtIndex(0, index + 1)
        delivered = context.get_abstract_state(self._delivered).get_value()
        # Deliver everything whose stamp has passed (t is on the capture grid; latency rounds up a tick).
        while pending and pending[0].capture_time_s <= t + 1e-9:
            delivered = pending.pop(0)
        state.get_mutable_abstract_state(self._pending).set_value(tuple(pending))
        state.get_mutable_abstract_state(self._delivered).set_value(delivered)

    def _output(self, context, output):
        output.set_value(context.get_abstract_state(self._delivered).get_value())
