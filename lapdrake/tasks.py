"""Independent tasks, one per process, on Ray: a local Ray by default, a cluster when given an address.

`TaskPool` takes tasks of several kinds as they become ready (a sweep's training cells, then its
evaluation episodes) and hands them back as they finish. `run_tasks(fn, arguments, cluster)` calls
`fn(*args)` once per entry of `arguments` and yields `(index, result)` as each finishes, in finishing
order. On Ray each call is a task (`ray.remote` of the same `fn`, with the `Resources` it asks for); with
one worker and no address it runs in this process, one call after the other, with no Ray at all. The
task function is the same either way, so a result cannot depend on the path taken. A task that no node
of the cluster can place (more GPUs than it has) fails at once rather than waiting forever.

- `Cluster(workers=N)`: a private local Ray with N CPUs (`ray.init(address="local")`: never another
  user's cluster that happens to run on the machine), shut down again afterwards. Its workers run at
  the niceness of the command that started it (Ray's default would renice them to 15).
- `Cluster(address="HOST:PORT")` (or "auto"): connect to a running cluster (`ray start --head` on one
  machine, `ray start --address=HOST:PORT` on the others). Every node needs the same lapdrake installed
  and the input files (scenario, checkpoints) at the same paths; results come back to the driver, which
  alone writes the outputs. `workers`, if given, caps the tasks in flight. Ray 2.60 clusters
  authenticate by token: give every node and the driver the cluster's (`RAY_AUTH_MODE=token` and
  `RAY_AUTH_TOKEN`, or the token file ~/.ray/auth_token), as tests/test_ray_cluster.py does.
- What listens: the local Ray starts no dashboard (`include_dashboard=False`). Its own services (GCS,
  raylet, workers) listen on every interface in Ray 2.60 whatever `_node_ip_address` says (Ray turns
  127.0.0.1 into the node's address, `services.resolve_ip_for_localhost`); Ray 2.60's token
  authentication, on by default, is what guards them.
- A Ray that this process already started (`ray.is_initialized()`, as a test fixture does) is used as is
  and left running.

A task that raises does not stop the others; its exception is yielded as its result (`TaskFailed`), so
the caller can keep what finished and name what did not.

Every Ray task first checks that its worker runs the driver's lapdrake (`code_digest`, a hash of the
package's Python sources): a worker started after a source file changed mid-run, or a cluster node with
another lapdrake installed, refuses the task in one line instead of running other code than the driver's.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import logging
import os
import pathlib
import time
import traceback
import typing


@dataclasses.dataclass(frozen=True)
class Cluster:
    """Where tasks run. workers: processes (local) or the cap on tasks in flight (cluster, None = no cap).
    address: a Ray cluster to connect to; None runs locally."""

    workers: int | None = 1
    address: str | None = None

    @property
    def in_process(self) -> bool:
        return self.address is None and (self.workers or 1) == 1

    @classmethod
    def from_arguments(cls, workers: int | None, address: str | None) -> "Cluster":
        """The Cluster of the apps' `--workers N` and `--ray-address ADDR` (evaluate, sweep, demos), checked
        before any work: N ≥ 1; ADDR "HOST:PORT" of a cluster that answers, "auto" or "ray://...";
        "local" is the private local Ray, as no address. Without an address and N, one worker in this
        process; with an address and no N, no cap on the tasks in flight. Raises ValueError naming the
        argument (lapdrake.cli: exit 2)."""
        if workers is not None and workers < 1:
            raise ValueError(f"--workers {workers} must be at least 1")
        if address is not None:
            address = address.strip()
            if not address:
                raise ValueError("--ray-address must not be empty")
            if address == "local":
                address = None
            else:
                try:
                    _check_reachable(address)
                except ConnectionError as e:
                    raise ValueError(f"--ray-address {address}: {e}") from None
        return cls(workers=workers if workers or address else 1, address=address)


@dataclasses.dataclass(frozen=True)
class Resources:
    """What one task asks Ray for (ignored in process). memory_bytes: Ray's logical memory resource."""

    num_cpus: float = 1.0
    num_gpus: float = 0.0
    memory_bytes: int | None = None


@dataclasses.dataclass(frozen=True)
class TaskFailed:
    """A task that raised: its exception's one-line message and the traceback text."""

    message: str
    traceback: str


# These keep a task at one thread per CPU it asked for (BLAS, torch), as the tests and the 2-core machines
# need: a cluster's workers get them as the job's runtime_env, a local Ray's by inheriting the environment
# its raylet was started in (_start_ray).
# DRAKE_NUM_THREADS caps the SimStation's FEM threads (station.fem_threads: 0 = auto) at one per task.
_TASK_ENV = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "DRAKE_NUM_THREADS": "1"}


@functools.cache
def code_digest() -> str:
    """A short sha256 of lapdrake's Python sources (relative paths and contents) as this process first
    sees them: computed once per process, so a driver and a worker that read the same files agree."""
    import lapdrake

    root = pathlib.Path(lapdrake.__file__).resolve().parent  # the installed package, wherever it is
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        digest.update(path.relative_to(root).as_posix().encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()[:16]


class CodeMismatch(RuntimeError):
    """A Ray worker's lapdrake differs from the driver's."""


def _checked_task(driver_digest: str, fn: typing.Callable, args: tuple):
    """fn(*args) in a Ray worker whose lapdrake sources are the driver's."""
    mine = code_digest()
    if mine != driver_digest:
        raise CodeMismatch(f"this worker's lapdrake sources (digest {mine}) are not the driver's ({driver_digest}): "
                           "a file changed after the run started, or this node has another lapdrake; "
                           "run again once the sources are the same everywhere")
    return fn(*args)


def _check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """Raises ConnectionError when nothing listens at HOST:PORT (ray.init would retry for minutes)."""
    import socket

    if address in ("auto", "local") or address.startswith("ray://"):
        return
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ConnectionError(f"{address!r} is not HOST:PORT, 'auto' or ray://HOST:PORT")
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as e:
        raise ConnectionError(f"no Ray cluster answers at {address} ({e.strerror or e})") from None


def _start_ray(cluster: Cluster) -> bool:
    """Initialises Ray for `cluster` unless it already is; returns whether this call started it."""
    import ray

    if cluster.address is not None:
        _check_reachable(cluster.address)
    if ray.is_initialized():
        return False
    env = {k: os.environ.get(k, v) for k, v in _TASK_ENV.items()}
    if cluster.address is not None:
        ray.init(address=cluster.address, runtime_env={"env_vars": env}, log_to_driver=False)
    else:
        # A local Ray's raylet and the workers it starts inherit this process's environment, so the task
        # environment is set for the length of ray.init instead of as a job runtime_env: with one, Ray
        # cannot use the workers it prestarts (one per CPU, started during ray.init) and starts new ones
        # through its runtime-env agent when the first tasks arrive (~2 s later on the loaded 2-core
        # machine; benchmarks/results/protocol_overhead_4x15_cuts.json). RAY_worker_niceness 0: Ray renices
        # its workers to 15 by default, so an evaluation's episodes ran at the background corpus's
        # priority and yielded to everything else on the machine; now they run at the command's niceness
        # (`nice -n 10 lapdrake evaluate` still yields).
        with _environment({**env, "RAY_worker_niceness": os.environ.get("RAY_worker_niceness", "0")}):
            ray.init(address="local", num_cpus=int(cluster.workers or 1), include_dashboard=False,
                     log_to_driver=False, logging_level=logging.WARNING)
    return True


@contextlib.contextmanager
def _environment(env: dict):
    """os.environ with `env` set, restored afterwards (this process's own threads were fixed at import)."""
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


class TaskPool:
    """Tasks of any kind, submitted as they become ready, taken back in finishing order.

    `submit(tag, fn, args, resources)` queues fn(*args); `next()` blocks until one finishes and returns
    `(tag, result or TaskFailed)`. With `cluster.in_process` a task runs when `next()` asks for it, in
    submission order. On Ray at most `cluster.workers` tasks are in flight (None: as many as Ray places);
    Ray places each by its `Resources`. Use it as a context manager: it starts Ray if needed and shuts
    down a Ray it started.
    """

    def __init__(self, cluster: Cluster = Cluster()):
        self.cluster = cluster
        self._queue: list = []
        self._in_flight: dict = {}
        self._remotes: dict = {}
        self._refused: list = []   # (tag, TaskFailed) of tasks no node of the cluster can place
        self._started = False
        self.start_s = 0.0  # wall seconds __enter__ took (Ray's start-up, when it starts one)

    def __enter__(self):
        t0 = time.perf_counter()
        if not self.cluster.in_process:
            code_digest()  # the driver's sources, before any task can start a worker
            self._started = _start_ray(self.cluster)
        self.start_s = time.perf_counter() - t0
        return self

    def __exit__(self, *exc):
        if self._started:
            import ray
            ray.shutdown()
            self._started = False

    def submit(self, tag, fn: typing.Callable, args: tuple, resources: Resources = Resources()) -> None:
        if not self.cluster.in_process:
            problem = self._infeasible(resources)
            if problem:  # Ray would keep it pending forever on a cluster that cannot place it
                self._refused.append((tag, TaskFailed(problem, "")))
                return
        self._queue.append((tag, fn, tuple(args), resources))

    def _infeasible(self, resources: Resources) -> str | None:
        import ray

        total = ray.cluster_resources()
        for name, key, want in (("CPU", "CPU", resources.num_cpus), ("GPU", "GPU", resources.num_gpus)):
            have = float(total.get(key, 0.0))
            if want > have:
                return (f"the task asks for {want:g} {name}(s) and the Ray cluster has {have:g}: "
                        f"{'give --ray-address of a cluster with one, or ask for none' if name == 'GPU' else 'ask for fewer'}")
        return None

    def pending(self) -> int:
        """Tasks submitted and not yet taken back by next()."""
        return len(self._queue) + len(self._in_flight) + len(self._refused)

    def _remote(self, fn, resources: Resources):
        import ray

        if "checked" not in self._remotes:
            self._remotes["checked"] = ray.remote(_checked_task)
        options = {"num_cpus": resources.num_cpus, "num_gpus": resources.num_gpus, "max_retries": 0,
                   # named after the task's function, as Ray's process titles and dashboard show it
                   "name": getattr(fn, "__qualname__", "task")}
        if resources.memory_bytes:
            options["memory"] = int(resources.memory_bytes)
        return self._remotes["checked"].options(**options)

    def next(self):
        if not self.pending():
            raise RuntimeError("TaskPool.next(): no task pending")
        if self._refused:
            return self._refused.pop(0)
        if self.cluster.in_process:
            tag, fn, args, _ = self._queue.pop(0)
            try:
                return tag, fn(*args)
            except Exception as e:  # noqa: BLE001 - reported per task, as on Ray
                return tag, TaskFailed(f"{type(e).__name__}: {e}".splitlines()[0], traceback.format_exc())
        import ray

        cap = self.cluster.workers or float("inf")
        while self._queue and len(self._in_flight) < cap:
            tag, fn, args, resources = self._queue.pop(0)
            self._in_flight[self._remote(fn, resources).remote(code_digest(), fn, args)] = tag
        (ref,), _ = ray.wait(list(self._in_flight), num_returns=1)
        tag = self._in_flight.pop(ref)
        try:
            return tag, ray.get(ref)
        except ray.exceptions.RayTaskError as e:
            cause = e.cause if getattr(e, "cause", None) is not None else e
            return tag, TaskFailed(f"{type(cause).__name__}: {cause}".splitlines()[0], str(e))
        except ray.exceptions.RayError as e:  # a worker or a node died
            return tag, TaskFailed(f"{type(e).__name__}: {e}".splitlines()[0], str(e))


def run_tasks(fn: typing.Callable, arguments: list[tuple], cluster: Cluster = Cluster(),
              resources: Resources = Resources()) -> typing.Iterator[tuple[int, typing.Any]]:
    """Yields (index into `arguments`, fn(*arguments[index]) or a TaskFailed) as each task finishes."""
    if not arguments:
        return
    with TaskPool(cluster) as pool:
        for i, args in enumerate(arguments):
            pool.submit(i, fn, args, resources)
        while pool.pending():
            yield pool.next()


