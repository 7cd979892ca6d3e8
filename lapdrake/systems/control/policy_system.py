"""PolicySystem: the diffusion policy as a periodic Drake system (docs/design.md §1, §5)."""

from __future__ import annotations

import collections
import concurrent.futures
import dataclasses
import functools
import hashlib
import logging
import os
import secrets
import threading
import time
import typing

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from lapdrake.chunks import ActionChunk, PlannedActions
from lapdrake.contract import ENDOSCOPE_IMAGE, ImmutableValue, N_OBS, OBS_NAMES, TimestampedImage

_log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class NoObservation(ImmutableValue):
    """The `observation` port's model value: anything with these attributes is accepted."""

    time_s: float = -np.inf
    obs: np.ndarray = dataclasses.field(default_factory=lambda: np.full(len(OBS_NAMES), np.nan))
    history: np.ndarray = dataclasses.field(default_factory=lambda: np.full((N_OBS, len(OBS_NAMES)), np.nan))
    valid: bool = False


@dataclasses.dataclass(frozen=True)
class _Frames(ImmutableValue):
    frames: tuple = ()  # (capture_time_s, TimestampedImage), oldest first; pixels read only to infer


@dataclasses.dataclass(frozen=True)
class _Published(ImmutableValue):
    # The published chunk: an ActionChunk, or (synchronous mode) the _Request whose inference it is — a
    # pure function of the request, resolved when the chunk is first read (PolicySystem._resolve).
    chunk: typing.Union[ActionChunk, "_Request"] = ActionChunk()
    # A random id drawn at initialization: results of the worker from an earlier session (episode, or
    # another Context of the same system) are ignored. No counter is shared between Contexts.
    session: int = 0
    # The DDIM noise seed of this episode, drawn at initialization (the `seed` argument, or the
    # `episode_seed` input when connected); each step's noise is seeded from it and the anchor time.
    noise_seed: int = 0
    error: str = ""  # the last failed inference, for inspection (the step held)
    # Simulated inference delay: the chunk being inferred (its request), published from `release_s` on.
    pending: typing.Union[ActionChunk, "_Request", None] = None
    release_s: float = np.inf
    # Asynchronous mode: the host seconds each adopted chunk's inference took, in adoption order (the
    # hardware run reports them: the inference time on the machine that drove the arms).
    inference_wall_s: tuple = ()


@dataclasses.dataclass(frozen=True)
class _Request:
    session: int
    anchor_time_s: float
    frames: tuple
    history: np.ndarray
    phase: np.ndarray
    seed: int
    prefix: typing.Optional[np.ndarray] = None  # (16, 11) raw committed actions, inpainted where
    prefix_mask: typing.Optional[np.ndarray] = None  # (16,) is set (inpaint)

    @functools.cached_property
    def digest(self) -> bytes:
        """What the inference reads, hashed once per request: two requests with one digest give one
        chunk. (The request is shared, never copied, between the Contexts that hold it.)"""
        h = hashlib.blake2b(digest_size=16)
        h.update(np.array([self.anchor_time_s, self.seed], float).tobytes())
        for t, rgb in self.frames:
            h.update(np.float64(t).tobytes())
            h.update(np.ascontiguousarray(rgb).data)
        for array in (self.history, self.phase, self.prefix, self.prefix_mask):
            h.update(b"-" if array is None else np.ascontiguousarray(array).tobytes())
        return h.digest()


def _hold(anchor_time_s: float) -> ActionChunk:
    return ActionChunk(anchor_time_s=anchor_time_s, valid=False)


class _InferenceWorker:
    """One background thread: runs the newest submitted request, drops older pending ones."""

    def __init__(self, infer: typing.Callable[[_Request], ActionChunk]):
        self._infer = infer
        self._cv = threading.Condition()
        self._pending: typing.Optional[_Request] = None
        self._latest: typing.Optional[tuple[int, ActionChunk, str, float]] = None
        self._closed = False
        self._busy = False
        self._thread: typing.Optional[threading.Thread] = None

    def submit(self, request: _Request) -> None:
        with self._cv:
            if self._thread is None:
                self._thread = threading.Thread(target=self._loop, name="PolicySystem-inference", daemon=True)
                self._thread.start()
            self._pending = request
            self._cv.notify()

    def latest(self) -> typing.Optional[tuple[int, ActionChunk, str, float]]:
        """(session, chunk, error, host seconds its inference took) of the newest finished request."""
        with self._cv:
            return self._latest

    def wait_idle(self, timeout_s: float = 30.0) -> bool:
        """Blocks until no request is pending or running (tests, benchmarks)."""
        with self._cv:
            return self._cv.wait_for(lambda: self._pending is None and not self._busy, timeout_s)

    def close(self) -> None:
        with self._cv:
            self._closed = True
            self._cv.notify_all()
        if self._thread is not None:
            self._thread.join(timeout=10.0)

    def _loop(self) -> None:
        while True:
            with self._cv:
                self._cv.wait_for(lambda: self._pending is not None or self._closed)
                if self._closed:
                    return
                request, self._pending = self._pending, None
                self._busy = True
            start = time.perf_counter()
            chunk, error = self._infer(request)
            wall_s = time.perf_counter() - start
            with self._cv:
                self._latest = (request.session, chunk, error, wall_s)
                self._busy = False
                self._cv.notify_all()


class _InferenceAhead:
    """Synchronous mode's inference beside the simulation: a step hands its request to one background
    thread and the Context keeps the request; whoever first reads the chunk takes the thread's result,
    or computes it there and then when there is none. The chunk is a pure function of the request, so this
    is a memo (keyed by the request's digest, the last few kept), not state: a cloned Context or a
    replay gets the same chunks with or without it. Torch and the simulator's AdvanceTo release the GIL,
    so the policy's network runs on a second core while the plant steps."""

    def __init__(self, infer: typing.Callable[[_Request], tuple], background: bool, keep: int = 8):
        self._infer, self._background, self._keep = infer, bool(background), int(keep)
        self._lock = threading.Lock()
        self._results: collections.OrderedDict = collections.OrderedDict()  # digest -> Future
        self._pool: typing.Optional[concurrent.futures.ThreadPoolExecutor] = None

    @property
    def background(self) -> bool:
        return self._background

    def start(self, request: _Request) -> None:
        if not self._background:
            return
        key = request.digest
        with self._lock:
            if key in self._results:
                return
            if self._pool is None:
                self._pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="PolicySystem-ahead")
            self._remember(key, self._pool.submit(self._infer, request))

    def result(self, request: _Request) -> tuple:
        key = request.digest
        with self._lock:
            future = self._results.get(key)
        if future is None:
            future = concurrent.futures.Future()
            future.set_result(self._infer(request))
            with self._lock:
                self._remember(key, future)
        return future.result()

    def _remember(self, key: bytes, future) -> None:
        self._results[key] = future
        self._results.move_to_end(key)
        while len(self._results) > self._keep:
            self._results.popitem(last=False)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


def _with_pixels(request: _Request) -> _Request:
    """The request with its frames' pixels read ((capture_time_s, rgb) pairs, what the runner takes): a
    simulated endoscope renders a frame only when its pixels are first read (FrameRenderedOnRead), so
    they are read here, on the simulation's thread, for the steps that infer, and nowhere else."""
    return dataclasses.replace(request, frames=tuple((t, image.rgb) for t, image in request.frames))


class PolicySystem(LeafSystem):
    """
    .. pydrake_system::

        name: PolicySystem
        input_ports:
        - observation
        - endoscope_image
        - phase
        - inference_delay_noise (optional; only with inference_delay_ms)
        - next_adoption_s (optional; read only with on_demand)
        - episode_seed (optional)
        - planned_actions (optional; read only with inpaint)
        output_ports:
        - action_chunk

    Runs the diffusion policy every `period_s` (0.1 s = 10 Hz, or 0.2 s = 5 Hz as in vivo): one policy
    step turns the observation window into a 16-step `lapdrake.chunks.ActionChunk` (8 DDIM steps).

    - `observation`: any object with `time_s`, `obs` (8,), `history` (n_obs, 8) (oldest first) and
      `valid`, e.g. the LatencyCompensator's CompensatedObservation. The chunk is anchored at `time_s`.
    - `endoscope_image`: contract.TimestampedImage. Every `image_period_s` the newest frame is kept in the
      Context (the last `image_history_s`); a policy step picks, for each of the n_obs observation times
      `time_s - k obs_dt`, the newest kept frame at or before it (the rule the training windows use).
      Frames are kept unread: their pixels are read only for the steps that infer (a simulated endoscope
      renders a frame when first read, lapdrake.systems.sim.endoscope_capture).
    - `phase`: [ordinal 0..3, phase fraction, time to boundary] (PhaseSource).

    With `synchronous=False` (hardware) the periodic event only submits the newest request to a worker
    thread and publishes the newest finished chunk, so the simulation/hardware loop never waits for
    inference; a chunk older than `max_chunk_age_s` is replaced by a hold. With `synchronous=True`
    (deterministic simulation) the step runs inside the event and its chunk is published at once.

    The DDIM noise is the episode's: each step's noise is seeded from the episode's noise seed and the
    anchor time, so a replay gives the same chunks and two episodes draw different ones. The noise seed
    is set at initialization: `seed` (the builder passes the episode's build seed), or, when
    `episode_seed` (a uniform draw in [0, 1): the SimStation's RandomSource that
    `Diagram.SetRandomContext` reseeds) is connected, `int(episode_seed · 2³¹)`, the seed of the build
    that episode equals (the logger's and the scripted surgeon's rule): one diagram with
    SetRandomContext per episode and a build per episode give the same chunks.

    `inference_delay_ms` = (p50, p95) (synchronous only; a simulation that must see the hardware's
    timing, SimStation `latency_faithful`): each step's chunk is computed at the step but published
    only after a delay in simulated time, log-normal through p50 and p95, from a standard normal drawn
    per step from the episode's noise seed and the step time (so the episode decides, as for the DDIM
    noise: a build per episode and one diagram reseeded per episode agree), or read from the
    `inference_delay_noise` input when it is connected (e.g. a Drake RandomSource). While a chunk is in flight no new step starts (one inference worker,
    as on hardware); the step after it is published starts the next. `action_chunk` then depends on time.

    `on_demand` (synchronous, without inference_delay_ms: a simulation) infers only the chunks the
    ChunkExecutor will adopt. `next_adoption_s` is the executor's output of that name (the end of its
    commitment; unconnected, every step infers). A chunk published at step t is on the port until the next step, t + period_s (the
    executor's update at that instant still reads it), so a step whose next step comes before the end of
    the commitment is skipped: its chunk would be replaced before anyone adopted it. Holds are still
    published at every step. The DDIM noise depends only on the seed and the anchor time, and the encoder
    sees each frame alone, so the adopted chunks are the ones every-step inference gives, at a third of
    the inferences with n_exec = 3. Not for a consumer that reads every chunk (replay, gates).

    `inpaint` (chunk continuation by the committed prefix, issue 21): each step reads the ChunkExecutor's
    `planned_actions` (what it will send from now on if it adopts nothing new, in the tip frame measured
    now) and inpaints, at every DDIM step, the steps of the new chunk whose times (anchor + j action
    periods) come before it can take over — the end of the current commitment or, with a simulated
    inference delay, the end of this inference, whichever is later. The new chunk then continues what
    the arm is already doing instead of starting afresh. The prefix is taken in the tip frame measured
    at the step, not at the observation's anchor time (the endoscope's latency apart: tens of ms).

    `background_inference` (synchronous only): a step's inference runs on a background thread while
    the simulation goes on (the plant's step, the other systems), and the Context keeps the step's
    request; the chunk is taken from the thread when it is first read — by the ChunkExecutor at its next
    update, or, with a simulated inference delay, at `release_s` — or computed there if the thread has
    not got it. The chunks are the ones the foreground inference gives (a pure function of the request);
    only the wall time differs.

    An invalid or non-finite observation, phase or image, a failed inference or a non-finite chunk
    emits a hold: ActionChunk(valid=False). All time-varying values live in the Context's abstract state;
    the worker thread is a resource, not state (in asynchronous mode one system serves one Context).
    """

    def __init__(self, policy, period_s: float = 0.1, synchronous: bool = False, seed: int = 0,
                 image_period_s: float = 1.0 / 30.0, image_history_s: float = 1.0,
                 max_chunk_age_s: float = 1.6, device: typing.Optional[str] = None,
                 inference_delay_ms: typing.Optional[tuple[float, float]] = None, on_demand: bool = False,
                 inpaint: bool = False, background_inference: bool = False):
        LeafSystem.__init__(self)
        from lapdrake.learning.policy import DiffusionPolicy, PolicyRunner, load_policy

        if isinstance(policy, (str, os.PathLike)):
            policy = load_policy(policy, device=device or "cpu")
        if not isinstance(policy, DiffusionPolicy):
            raise TypeError(f"policy must be a DiffusionPolicy or a checkpoint path, not {type(policy)}")
        self._runner = PolicyRunner(policy, device=device)
        data = policy.config.data
        self._n_obs, self._obs_dt_s = data.n_obs, data.obs_dt_s
        self._period_s, self._synchronous, self._seed = float(period_s), bool(synchronous), int(seed)
        self._image_history_s, self._max_age_s = float(image_history_s), float(max_chunk_age_s)
        self._runner_lock = threading.Lock()
        self._worker = None if synchronous else _InferenceWorker(self._infer)
        if background_inference and not synchronous:
            raise ValueError("background_inference is synchronous mode's (asynchronous inference already "
                             "runs on its own thread)")
        self._ahead = _InferenceAhead(lambda request: self._infer(request), background_inference)
        self._delay = None
        if inference_delay_ms is not None:
            if not synchronous:
                raise ValueError("inference_delay_ms simulates the inference time: it needs synchronous=True "
                                 "(asynchronous inference has its real one)")
            p50_ms, p95_ms = (float(v) for v in inference_delay_ms)
            if not 0.0 < p50_ms <= p95_ms:
                raise ValueError(f"inference_delay_ms needs 0 < p50 <= p95, not {inference_delay_ms}")
            # Log-normal: median p50, 95th percentile p95 (z95 = 1.645).
            self._delay = (p50_ms / 1000.0, np.log(p95_ms / p50_ms) / 1.6448536269514722)

        if on_demand and not (synchronous and self._delay is None):
            raise ValueError("on_demand skips inference steps in a synchronous simulation without an "
                             "inference delay (the delayed step and the hardware decide when to infer)")
        self._on_demand = bool(on_demand)
        self._inpaint = bool(inpaint)

        self._observation = self.DeclareAbstractInputPort("observation", AbstractValue.Make(NoObservation()))
        self._image = self.DeclareAbstractInputPort(ENDOSCOPE_IMAGE, AbstractValue.Make(TimestampedImage()))
        self._phase = self.DeclareVectorInputPort("phase", 3)
        if self._delay is not None:
            self._delay_noise = self.DeclareVectorInputPort("inference_delay_noise", 1)
        # Declared and wired on every station (one control stack); only on_demand reads it.
        self._next_adoption = self.DeclareVectorInputPort("next_adoption_s", 1)
        self._episode_seed = self.DeclareVectorInputPort("episode_seed", 1)
        self._planned = self.DeclareAbstractInputPort("planned_actions", AbstractValue.Make(PlannedActions()))
        self._frames_index = self.DeclareAbstractState(AbstractValue.Make(_Frames()))
        self._published_index = self.DeclareAbstractState(AbstractValue.Make(_Published(noise_seed=self._seed)))
        self.DeclareAbstractOutputPort(
            "action_chunk", lambda: AbstractValue.Make(ActionChunk()), self._calc_chunk,
            prerequisites_of_calc={self.abstract_state_ticket(self._published_index)}
            | ({self.time_ticket()} if self._delay is not None else set()))
        self.DeclareInitializationUnrestrictedUpdateEvent(self._initialize)
        self.DeclarePeriodicUnrestrictedUpdateEvent(image_period_s, 0.0, self._sample_image)
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._period_s, 0.0, self._step)
        self.DeclareForcedUnrestrictedUpdateEvent(self._step)

    @property
    def has_inference_delay(self) -> bool:
        """Whether each step's chunk is published after a simulated inference time."""
        return self._delay is not None

    @property
    def period_s(self) -> float:
        return self._period_s

    @property
    def synchronous(self) -> bool:
        return self._synchronous

    def wait_for_inference(self, timeout_s: float = 30.0) -> bool:
        """Asynchronous mode: blocks until the worker is idle (for tests and benchmarks)."""
        return True if self._worker is None else self._worker.wait_idle(timeout_s)

    @property
    def background_inference(self) -> bool:
        """Whether synchronous steps infer on a background thread beside the simulation."""
        return self._ahead.background

    def close(self) -> None:
        """Stops the worker threads (optional at exit)."""
        if self._worker is not None:
            self._worker.close()
        self._ahead.close()

    # -- events ------------------------------------------------------------------------------------

    def _initialize(self, context, state):
        state.get_mutable_abstract_state(self._frames_index).set_value(_Frames())
        state.get_mutable_abstract_state(self._published_index).set_value(
            _Published(session=secrets.randbits(62), noise_seed=self._draw_noise_seed(context)))

    def _draw_noise_seed(self, context) -> int:
        if self._episode_seed.HasValue(context):
            return int(self._episode_seed.Eval(context)[0] * 2**31)
        return self._seed

    def noise_seed(self, context) -> int:
        """The DDIM noise seed of the episode in `context` (this system's), set at initialization."""
        return context.get_abstract_state(self._published_index).get_value().noise_seed

    def _with_newest_image(self, context, frames: tuple) -> tuple:
        image = self._image.Eval(context)
        t = float(getattr(image, "capture_time_s", -np.inf))
        if np.isfinite(t) and (not frames or t > frames[-1][0]):
            frames = tuple(f for f in frames if f[0] >= t - self._image_history_s) + ((t, image),)
        return frames

    def _sample_image(self, context, state):
        frames = context.get_abstract_state(self._frames_index).get_value().frames
        new = self._with_newest_image(context, frames)
        if new is not frames:
            state.get_mutable_abstract_state(self._frames_index).set_value(_Frames(new))

    def _step(self, context, state):
        published = context.get_abstract_state(self._published_index).get_value()
        frames = self._with_newest_image(context, context.get_abstract_state(self._frames_index).get_value().frames)
        request = self._request(self._observation.Eval(context), frames, self._phase.Eval(context),
                                published.session, published.noise_seed)
        if self._inpaint and isinstance(request, _Request) and self._planned.HasValue(context):
            request = self._with_prefix(context, request)
        error = self._resolve(published.chunk)[1] or published.error  # the last step's, now it is done
        inference_wall_s = published.inference_wall_s
        if self._delay is not None:
            state.get_mutable_abstract_state(self._published_index).set_value(
                self._step_delayed(context, published, request))
            return
        if isinstance(request, ActionChunk):  # nothing to infer from: hold
            chunk = request
        elif self._on_demand and self._next_adoption.HasValue(context) and \
                self._next_adoption.Eval(context)[0] > context.get_time() + self._period_s + 1e-9:
            return  # the next step's chunk is the one the executor will adopt
        elif self._synchronous:
            chunk, failure = self._launch(_with_pixels(request))
            error = failure or error
        else:
            self._worker.submit(_with_pixels(request))
            latest = self._worker.latest()
            chunk = published.chunk
            if latest is not None and latest[0] == published.session and \
                    latest[1].anchor_time_s >= chunk.anchor_time_s:
                if latest[1] is not chunk:  # newly adopted: keep its inference time
                    inference_wall_s = published.inference_wall_s + (latest[3],)
                chunk, error = latest[1], latest[2] or error
            if chunk.valid and request.anchor_time_s - chunk.anchor_time_s > self._max_age_s:
                chunk = _hold(request.anchor_time_s)
        if chunk is not published.chunk or error != published.error or \
                inference_wall_s is not published.inference_wall_s:
            state.get_mutable_abstract_state(self._published_index).set_value(
                dataclasses.replace(published, chunk=chunk, error=error, inference_wall_s=inference_wall_s))

    def _with_prefix(self, context, request: _Request) -> _Request:
        planned = self._planned.Eval(context)
        t = context.get_time()
        # This step's chunk takes over no earlier than its inference ends (the same draw _step_delayed uses).
        ends = t + (self.inference_delay_s(context) if self._delay is not None else 0.0)
        prefix, mask = planned.prefix_for(request.anchor_time_s, max(planned.committed_until_s, ends))
        if not mask.any():
            return request
        return dataclasses.replace(request, prefix=prefix, prefix_mask=mask)

    def inference_delay_s(self, context) -> float:
        """The simulated inference time a step starting now would take (inference_delay_ms)."""
        median_s, sigma = self._delay
        if self._delay_noise.HasValue(context):
            z = float(self._delay_noise.Eval(context)[0])
        else:
            seed = context.get_abstract_state(self._published_index).get_value().noise_seed
            z = float(np.random.default_rng([int(seed) % 2**63, int(round(context.get_time() * 1e6)), 1])
                      .standard_normal())
        return float(median_s * np.exp(sigma * z))

    def _step_delayed(self, context, published: _Published, request) -> _Published:
        t = context.get_time()
        chunk, pending, release_s = published.chunk, published.pending, published.release_s
        error = self._resolve(chunk)[1] or published.error
        if pending is not None and t >= release_s:  # the inference in flight has finished
            chunk, pending, release_s = pending, None, np.inf
        if pending is None:  # the (one) worker is free
            if isinstance(request, ActionChunk):  # nothing to infer from: hold at once
                chunk = request
            else:
                pending, failure = self._launch(_with_pixels(request))
                error = failure or error
                release_s = t + self.inference_delay_s(context)
        return dataclasses.replace(published, chunk=chunk, pending=pending, release_s=release_s, error=error)

    def inference_wall_s(self, context) -> tuple:
        """Asynchronous mode: the host seconds each chunk adopted so far in `context` took to infer."""
        return context.get_abstract_state(self._published_index).get_value().inference_wall_s

    def last_error(self, context) -> str:
        """The message of the last failed inference in this system's `context` ("" if none)."""
        published = context.get_abstract_state(self._published_index).get_value()
        current = published.pending if published.pending is not None and \
            context.get_time() >= published.release_s else published.chunk
        return self._resolve(current)[1] or published.error

    def _launch(self, request: _Request) -> tuple:
        """A synchronous step's inference: (chunk, error) at once, or with background inference (the
        request, ""), its chunk resolved when first read."""
        if self._ahead.background:
            self._ahead.start(request)
            return request, ""
        return self._infer(request)

    def _resolve(self, chunk) -> tuple[ActionChunk, str]:
        """(chunk, error) of a published value: a chunk is itself, a request its inference's result."""
        if isinstance(chunk, _Request):
            return self._ahead.result(chunk)
        return chunk, ""

    def _calc_chunk(self, context, output):
        published = context.get_abstract_state(self._published_index).get_value()
        if published.pending is not None and context.get_time() >= published.release_s:
            output.set_value(self._resolve(published.pending)[0])
        else:
            output.set_value(self._resolve(published.chunk)[0])

    # -- one policy step ---------------------------------------------------------------------------

    def _request(self, observation, frames: tuple, phase: np.ndarray, session: int, noise_seed: int):
        """A request for the worker, or a hold chunk when the inputs do not allow inference."""
        t = float(getattr(observation, "time_s", -np.inf))
        history = np.asarray(getattr(observation, "history", np.full((self._n_obs, 8), np.nan)), dtype=float)
        phase = np.asarray(phase, dtype=float).reshape(3)
        if not (bool(getattr(observation, "valid", False)) and np.isfinite(t) and frames
                and history.shape == (self._n_obs, len(OBS_NAMES)) and np.all(np.isfinite(history))
                and np.all(np.isfinite(phase))):
            return _hold(t)
        times = np.array([f[0] for f in frames])
        targets = t - self._obs_dt_s * np.arange(self._n_obs - 1, -1, -1)
        picks = np.clip(np.searchsorted(times, targets + 1e-3, side="right") - 1, 0, len(frames) - 1)
        seed = (noise_seed * 1_000_003 + int(round(t * 1e6))) % (2**63)
        return _Request(session, t, tuple(frames[i] for i in picks), history, phase, seed)

    def _infer(self, request: _Request) -> tuple[ActionChunk, str]:
        """(chunk, error message or ""): a pure function of the request (the runner's feature cache is a
        memo keyed by frame content)."""
        try:
            with self._runner_lock:
                actions = self._runner(request.frames, request.history, request.phase[0], request.phase[1:],
                                       seed=request.seed, prefix=request.prefix, prefix_mask=request.prefix_mask)
        except Exception as e:  # a failed inference holds; the error is kept in the Context
            _log.exception("PolicySystem inference failed; holding")
            return _hold(request.anchor_time_s), f"{type(e).__name__}: {e}"
        if not np.all(np.isfinite(actions)):
            return _hold(request.anchor_time_s), ""
        return ActionChunk(anchor_time_s=request.anchor_time_s, actions=actions, valid=True), ""
