"""Ray, the one scheduler of long work: every stage (a training, a task model, a family member, a scoring job,
publishing) is a Ray task, handed to Ray once the stages it needs have finished and the cluster has a CPU free
for it.

Which ready stage goes first is the scheduler's choice, not Ray's: the one with the most long stages (trainings:
``add(..., long=True)``) on its longest chain of stages still to run, and among those the one that became ready
first; the short stages (scoring, a task model, publishing) fill the CPUs the trainings leave. Ray has no task
priorities (ray-project/ray#52865) and runs the tasks it holds about in the order they became ready, so handed every
stage at once it can leave one long training alone at the end while the scoring jobs that could have filled the
other CPUs ran early (what the order gains, and what Ray costs against the process pools it replaced:
docs/measurements.md#ray-scheduler). The scheduler asks for no more CPUs than the cluster has, so an autoscaling
cluster grows to its own minimum, not to this queue.

Local by default: with no address (and no ``RAY_ADDRESS``) :class:`Scheduler` starts an embedded one-machine Ray
cluster of ``workers`` CPUs and stops it at the end; ``address`` (``"host:port"``, ``"auto"`` or a Ray Client
``"ray://host:port"``) sends the same stages to a running cluster, whose nodes must have this package installed.
One worker and no address runs the stages in this process, in the order they were added, with no Ray start-up.

Faults: a task whose worker process dies (killed, out of memory, its node lost) is retried up to ``retries``
times; every stage resumes from what its earlier attempt left on disk (a training from its checkpoint, a scoring
job from the records it wrote), and everything is written atomically, so a retry never sees a half-written file
and never writes a record twice. An exception a stage raises is not retried: it is reported, the stages that
need it are skipped and the others go on.

Stopping: the first Ctrl-C (SIGINT) asks every task to stop: the scheduler creates a stop file that each task's
worker watches, a running task then gets a SIGINT in its own process, which a training takes as a request to stop
at its next checkpoint (:class:`~baselines.checkpoint.StopRequest`) and any other stage as ``KeyboardInterrupt``,
a task Ray still holds that starts after it stops before doing anything, and no other stage is handed to Ray.
Ray's own cancel is not the channel: a cancel that meets the end of the task it cancels (a training stopping at
its checkpoint just then) can crash Ray's driver with a check failure inside its task manager
(ray-project/ray#54846). The stop file lives in a temporary directory on a local cluster and in ``shared`` on
another one; a cluster given without ``shared`` has no such channel, so there the first Ctrl-C stops the tasks at
once. A second Ctrl-C, an exception or SIGTERM (``SystemExit`` from the command's handler) kills the tasks at once
(Ray's forced cancel). Either way the cluster this scheduler started is shut down, and no process of it is left.

Where files live: every stage reads and writes the run directories and result records under its output
directory itself, so on a cluster that directory must be on a filesystem that every node mounts at the same
path (NFS, a cloud file share). Gathering records to the driver as JSON would not do: a retried training, maybe on
another node, resumes from the checkpoint its first attempt left, and a member trains from its RL2 run's files.
``shared`` names that directory, and before any stage starts a task on each node checks that it sees the
driver's files there.

The tasks ask for one CPU each and no GPU: the learners run small networks on the CPU
(``torch.set_num_threads`` from their configs), where a GPU would sit idle.
"""

from __future__ import annotations

import _thread
import dataclasses
import os
import pathlib
import secrets
import shutil
import signal
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterable
from typing import Any

from baselines.checkpoint import Interrupted, StopRequest
from baselines.progress import Progress
from baselines.stages import ReadyStages, Stage, chains, needed_by

__all__ = ["RETRIES", "Outcome", "Scheduler", "check_address", "ray_address"]

#: How many times a task is tried again after its worker process died (Ray's ``max_retries``, its default for
#: tasks); what Ray costs against the process pools it replaced: docs/measurements.md#ray-scheduler.
RETRIES = 3

#: The object store a local cluster gets (bytes): stages pass paths and small dicts, never arrays.
_OBJECT_STORE = 128 * 1024**2


def ray_address(address: str | None) -> str | None:
    """The cluster to use: ``address``, else the ``RAY_ADDRESS`` environment variable, else ``None`` (local)."""
    return check_address(address) or check_address(os.environ.get("RAY_ADDRESS") or None, "RAY_ADDRESS")


def check_address(address: str | None, name: str = "address") -> str | None:
    """``address`` checked: ``None``, ``"auto"``, ``"host:port"`` or ``"ray://host:port"``."""
    if address is None:
        return None
    if not isinstance(address, str) or not address.strip():
        raise ValueError(f"{name} must be 'auto', 'host:port' or 'ray://host:port', got {address!r}")
    if address == "auto":
        return address
    host, _, port = address.removeprefix("ray://").rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536 or any(c.isspace() for c in host):
        raise ValueError(f"{name} must be 'auto', 'host:port' or 'ray://host:port', got {address!r}")
    return address


@dataclasses.dataclass
class Outcome:
    """What :meth:`Scheduler.run` did.

    Attributes:
        results: per finished stage, ``{"value": what it returned, "seconds": its wall time in its process,
            "node": the Ray node id it ran on ("driver" when run in this process), "pid": its process}``.
        failed: per failed stage, the exception it raised (or Ray's, when its worker died ``RETRIES + 1`` times).
        skipped: stages not run because one they need failed.
        interrupted: Ctrl-C stopped the run (trainings at their checkpoints).
    """

    results: dict[str, dict[str, Any]] = dataclasses.field(default_factory=dict)
    failed: dict[str, BaseException] = dataclasses.field(default_factory=dict)
    skipped: list[str] = dataclasses.field(default_factory=list)
    interrupted: bool = False

    def raise_failure(self) -> None:
        """Raise the first failed stage's exception (a refusal stays a ``ValueError``), naming how many failed."""
        if not self.failed:
            return
        label, error = next(iter(self.failed.items()))
        if len(self.failed) > 1 or self.skipped:
            others = ", ".join([*list(self.failed)[1:], *(f"{s} (skipped)" for s in self.skipped)])
            print(f"also not done: {others}", file=sys.stderr)
        if isinstance(error, Exception) and not _is_ray_error(error):
            raise error
        raise RuntimeError(f"stage {label} failed: {error}") from error


def _is_ray_error(error: BaseException) -> bool:
    return type(error).__module__.startswith("ray.")


def _execute(func: Callable[[Any], Any], arg: Any, stop_file: str | None = None) -> dict[str, Any]:
    """One stage: ``func(arg)``, with its wall time and where it ran. ``stop_file``: the scheduler's stop request
    (:class:`_StopWatch`), ``None`` in the driver's process."""
    start = time.perf_counter()
    if stop_file is None:
        value = func(arg)
    else:
        with _StopWatch(stop_file):
            value = func(arg)
    return {"value": value, "seconds": time.perf_counter() - start, "node": _node_id(), "pid": os.getpid()}


#: How often the driver counts the cluster's CPUs (seconds): nodes may join or leave while a run goes on.
_CPUS_EVERY_S = 10.0

#: How often a task's worker looks for the scheduler's stop file (seconds).
_STOP_POLL_S = 0.2


class _StopWatch:
    """In a Ray worker, the scheduler's request to stop (its stop file appearing) as one SIGINT to this process's
    main thread, where the stage runs: a training's :class:`~baselines.checkpoint.StopRequest` takes it as a
    request to stop at its next checkpoint, any other stage gets ``KeyboardInterrupt``. A stage whose stop file is
    already there when it starts raises :class:`~baselines.checkpoint.Interrupted` before doing anything."""

    def __init__(self, file: str) -> None:
        self.file, self._done = file, threading.Event()
        self._thread = threading.Thread(target=self._watch, name="shiftbench-stop-watch", daemon=True)

    def _watch(self) -> None:
        while not self._done.wait(_STOP_POLL_S):
            if os.path.exists(self.file):
                _thread.interrupt_main(signal.SIGINT)
                return

    def __enter__(self) -> _StopWatch:
        if os.path.exists(self.file):
            raise Interrupted("stopped before it started: the run was asked to stop")
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._done.set()
        self._thread.join()


def _node_id() -> str:
    import ray

    return ray.get_runtime_context().get_node_id() if ray.is_initialized() else "driver"


def _sees(path: str, token: str) -> bool:
    """On one node: whether the driver's token file under ``path`` is there, with its content."""
    file = pathlib.Path(path) / ".shiftbench-shared"
    try:
        return file.read_text() == token
    except OSError:
        return False


class _Signals:
    """Ctrl-C and SIGTERM while Ray waits, noted rather than raised: Ray turns an exception that a signal handler
    raises inside its wait into ``SystemExit(1)``. The first Ctrl-C asks the tasks to stop (:attr:`interrupts`);
    a second one or SIGTERM stops them at once (:attr:`now`), and :meth:`raise_now` then exits as the signal
    would have (``KeyboardInterrupt``, ``SystemExit(128 + SIGTERM)``)."""

    def __init__(self) -> None:
        self.interrupts, self.terminated, self._previous = 0, False, {}

    @property
    def now(self) -> bool:
        return self.terminated or self.interrupts > 1

    def _interrupt(self, signum, frame) -> None:
        self.interrupts += 1
        if self.interrupts == 1:
            print("stopping at the next checkpoint (Ctrl-C again to stop at once)", file=sys.stderr, flush=True)

    def _terminate(self, signum, frame) -> None:
        self.terminated = True

    def __enter__(self) -> _Signals:
        if threading.current_thread() is threading.main_thread():
            for signum, handler in ((signal.SIGINT, self._interrupt), (signal.SIGTERM, self._terminate)):
                self._previous[signum] = signal.signal(signum, handler)
        return self

    def __exit__(self, *exc) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)

    def raise_now(self) -> None:
        if self.terminated:
            raise SystemExit(128 + signal.SIGTERM)
        if self.interrupts > 1:
            raise KeyboardInterrupt


class Scheduler:
    """The stages of one command, run as Ray tasks (see the module docstring).

    Args:
        desc: what the progress line says (``"reproduce PointNav-OOS"``).
        workers: CPUs of the local cluster (ignored on a cluster given by ``address``); 1 with no address runs the
            stages in this process.
        address: a running cluster (:func:`ray_address`; default ``RAY_ADDRESS``, else local).
        progress: show the stages done, running, failed and the ETA.
        unit: what a stage is called in the progress line.
        on_done: called in this process with ``(label, result)`` as each stage finishes.
        shared: the output directory every node must see (checked on a cluster before any stage starts).
        retries: Ray's ``max_retries`` per task (worker deaths only).
    """

    def __init__(
        self,
        desc: str,
        workers: int = 2,
        address: str | None = None,
        progress: bool = True,
        unit: str = "task",
        on_done: Callable[[str, dict[str, Any]], None] | None = None,
        shared: str | os.PathLike | None = None,
        retries: int = RETRIES,
    ) -> None:
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
        if isinstance(retries, bool) or not isinstance(retries, int) or retries < 0:
            raise ValueError(f"retries must be an integer >= 0, got {retries!r}")
        self.desc, self.workers, self.address = desc, workers, ray_address(address)
        self.progress, self.unit, self.on_done, self.retries = progress, unit, on_done, retries
        self.shared = None if shared is None else pathlib.Path(shared)
        self.stages: dict[str, Stage] = {}

    def add(
        self, label: str, func: Callable[[Any], Any], arg: Any, after: Iterable[str | None] = (), long: bool = False
    ) -> str:
        """Add stage ``label``: ``func(arg)`` once the stages ``after`` have finished (labels not added, or
        ``None``, are stages done before this run and need no waiting). ``func`` must be a module-level function
        (Ray imports it by name in the worker) and ``arg`` picklable. ``long``: a training (an RL2 run, a family
        member), which the order of ready stages puts first (see the module docstring). Returns ``label``."""
        if label in self.stages:
            raise ValueError(f"stage {label!r} was added twice")
        deps = tuple(dict.fromkeys(a for a in after if a is not None and a in self.stages))
        self.stages[label] = Stage(label, func, arg, deps, bool(long))
        return label

    def needed_by(self) -> dict[str, list[str]]:
        """Per stage, the stages that need it directly (:func:`baselines.stages.needed_by`)."""
        return needed_by(self.stages)

    def chains(self) -> dict[str, int]:
        """Per stage, the long stages on its longest chain (:func:`baselines.stages.chains`)."""
        return chains(self.stages)

    def ready_stages(self, by_chain: bool = True) -> ReadyStages:
        """The queue of the stages whose needs have finished, in the order they are handed out (``by_chain``
        false: in the order they became ready alone, what Ray does with the tasks it holds)."""
        return ReadyStages(self.stages, by_chain)

    @property
    def inline(self) -> bool:
        """Whether the stages run in this process (one worker, no cluster)."""
        return self.workers == 1 and self.address is None

    def run(self) -> Outcome:
        """Run every stage added; with none, start nothing (no Ray)."""
        outcome = Outcome()
        if not self.stages:
            return outcome
        bar = Progress(len(self.stages), self.desc, self.unit, enabled=self.progress, every_s=0)
        try:
            if self.inline:
                self._run_inline(outcome, bar)
            else:
                self._run_ray(outcome, bar)
        finally:
            bar.close()
        self._skip_dependents(outcome)
        return outcome

    # ------------------------------------------------------------------------------------------- in process
    def _run_inline(self, outcome: Outcome, bar: Progress) -> None:
        with StopRequest() as stop:  # Ctrl-C between stages: the next one does not start
            for index, stage in enumerate(self.stages.values()):
                if stop.requested:
                    outcome.interrupted = True
                    return
                if any(a in outcome.failed or a in outcome.skipped for a in stage.after):
                    outcome.skipped.append(stage.label)
                    continue
                try:
                    result = _execute(stage.func, stage.arg)
                except Interrupted:  # a training stopped at its checkpoint
                    outcome.interrupted = True
                    return
                except Exception as e:
                    outcome.failed[stage.label] = e
                    continue
                self._finished(stage.label, result, outcome, bar, running=int(index + 1 < len(self.stages)))

    # ------------------------------------------------------------------------------------------------- Ray
    def _run_ray(self, outcome: Outcome, bar: Progress) -> None:
        import ray

        started = self._connect()
        pending: dict[Any, str] = {}
        stop_file, stop_dir = self._stop_file()
        try:
            if self.address is not None and self.shared is not None:
                self._check_shared()
            remote = ray.remote(_execute)
            watch = None if stop_file is None else str(stop_file)
            ready = self.ready_stages()
            cpus, counted = 1, -float("inf")
            with _Signals() as signals:
                while (ready or pending) and not signals.now and not (signals.interrupts and stop_file is None):
                    if not outcome.interrupted:
                        if time.monotonic() - counted > _CPUS_EVERY_S:  # nodes may join or leave a cluster
                            cpus, counted = max(1, int(ray.cluster_resources().get("CPU", 1))), time.monotonic()
                        while ready and len(pending) < cpus:
                            label = ready.pop()
                            stage = self.stages[label]
                            options = {"name": label, "num_cpus": 1, "num_gpus": 0, "max_retries": self.retries}
                            ref = remote.options(**options, retry_exceptions=False).remote(stage.func, stage.arg, watch)
                            pending[ref] = label
                    if not pending:  # stopping, and nothing is running
                        break
                    done, _ = ray.wait(list(pending), num_returns=1, timeout=0.5)
                    if signals.interrupts and not outcome.interrupted:
                        if stop_file is not None:  # running tasks stop at their checkpoints, ready ones never start
                            stop_file.touch()
                        outcome.interrupted = True
                    for ref in done:
                        label = pending.pop(ref)
                        result = self._collect(label, ref, outcome, stopping=outcome.interrupted)
                        if result is None:  # failed (what needs it is skipped at the end) or stopped
                            continue
                        ready.finished(label)
                        running = len(pending) + (0 if outcome.interrupted else len(ready))
                        self._finished(label, result, outcome, bar, running=min(running, cpus))
            outcome.interrupted = outcome.interrupted or signals.interrupts > 0  # one that came after the last wait
            signals.raise_now()
        finally:
            if pending:  # an exception, a second Ctrl-C, SIGTERM, or Ctrl-C with no stop file: stop the rest at once
                for ref in pending:
                    ray.cancel(ref, force=True)
            if stop_dir is not None:
                shutil.rmtree(stop_dir, ignore_errors=True)
            elif stop_file is not None:
                stop_file.unlink(missing_ok=True)
            if started:
                ray.shutdown()

    def _stop_file(self) -> tuple[pathlib.Path | None, pathlib.Path | None]:
        """Where the stop request goes (a file every worker can see, not there yet) and the temporary directory
        made for it (``None`` where it is in ``shared``): see the module docstring."""
        if self.address is None:
            folder = pathlib.Path(tempfile.mkdtemp(prefix="shiftbench-stop-"))
            return folder / "stop", folder
        if self.shared is not None:
            return self.shared / f".shiftbench-stop-{secrets.token_hex(8)}", None
        return None, None

    def _connect(self) -> bool:
        """Connect to the cluster or start a local one; whether this call started it (and so stops it)."""
        import ray

        if ray.is_initialized():
            return False
        main_thread = threading.current_thread() is threading.main_thread()
        sigterm = signal.getsignal(signal.SIGTERM) if main_thread else None
        if self.address is None:
            ray.init(
                address="local",  # a cluster of our own, even where another runs here (ray start, a reproduce)
                num_cpus=self.workers,
                include_dashboard=False,
                object_store_memory=_OBJECT_STORE,
                logging_level="warning",
            )
        else:
            ray.init(address=self.address, logging_level="warning")
        if sigterm is not None:  # Ray's core installs its own (a stack dump, exit 1): the command's comes back
            signal.signal(signal.SIGTERM, sigterm)
        return True

    def _check_shared(self) -> None:
        """Refuse a cluster any of whose nodes does not see the output directory at the same path."""
        import ray
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

        token, file = secrets.token_hex(8), self.shared / ".shiftbench-shared"
        file.write_text(token)
        try:
            nodes = [n["NodeID"] for n in ray.nodes() if n["Alive"] and n.get("Resources", {}).get("CPU")]
            check = ray.remote(_sees)
            sees = ray.get(
                [
                    check.options(scheduling_strategy=NodeAffinitySchedulingStrategy(node, soft=False)).remote(
                        str(self.shared.resolve()), token
                    )
                    for node in nodes
                ]
            )
        finally:
            file.unlink(missing_ok=True)
        blind = [node for node, ok in zip(nodes, sees, strict=True) if not ok]
        if blind:
            raise ValueError(
                f"the output directory {self.shared.resolve()} must be on a filesystem every node of the cluster "
                f"mounts at that path; nodes {', '.join(blind)} do not see it"
            )

    def _collect(self, label: str, ref, outcome: Outcome, stopping: bool) -> dict[str, Any] | None:
        """A finished task's result, or ``None`` with its error in ``outcome.failed`` (none for a task stopped
        while ``stopping``)."""
        import ray
        from ray.exceptions import RayTaskError, TaskCancelledError

        try:
            return ray.get(ref)
        except TaskCancelledError:
            return None  # queued when Ctrl-C came
        except RayTaskError as e:
            cause = e.cause if e.cause is not None else e
            if not (stopping and isinstance(cause, (Interrupted, KeyboardInterrupt, TaskCancelledError))):
                outcome.failed[label] = cause  # else stopped at its checkpoint (a training) or interrupted
            return None
        except ray.exceptions.RayError as e:  # its worker died more often than it was retried
            if not stopping:
                outcome.failed[label] = e
            return None

    # ------------------------------------------------------------------------------------------------ both
    def _finished(self, label: str, result: dict[str, Any], outcome: Outcome, bar: Progress, running: int) -> None:
        outcome.results[label] = result
        if self.on_done is not None:
            self.on_done(label, result)
        bar.update(1, done=label, running=running, failed=len(outcome.failed))

    def _skip_dependents(self, outcome: Outcome) -> None:
        """The stages not run because one they need failed or was skipped, as skipped, in the order added."""
        for stage in self.stages.values():
            lost = set(outcome.failed) | set(outcome.skipped)
            if stage.label not in outcome.results and stage.label not in lost and any(a in lost for a in stage.after):
                outcome.skipped.append(stage.label)
