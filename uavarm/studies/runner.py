"""One runner for every study: a list of independent cells, run on a local process pool or on
a Ray cluster, each finished cell kept in the study's directory as it completes.

A *cell* is a pure function of its arguments and seed: a module-level function ``fn`` called as
``fn(*args)`` that returns a JSON-able dict (or a :class:`CellOutput`, a dict and files). Its
``inputs`` describe it in JSON (they name it in error reports and enter the study's digest).

The study's directory (``out``)::

    study.json          kind, digest, inputs, the cells' keys
    cells/KEY.json      one per finished cell: {"key", "digest", "inputs", "result"}
    failures.json       the cells that failed, with their inputs and error (absent if none)
    ...                 files the cells returned, and what the verb writes at the end

Each file is written atomically (temporary file, then rename), so a study stopped at any
instant (Ctrl-C, SIGKILL, a lost node) leaves only whole cells; ``resume=True`` reads those and
runs the rest. A directory holding another study's cells (another digest) is refused, never
mixed. A result is always read back through its JSON (fresh or resumed alike), so a resumed
study gives the table of an uninterrupted one, to the bit.

Backends: ``"local"`` runs ``workers`` spawned processes (1: in this process); ``"ray"`` runs
one Ray task per cell (1 CPU each, retried by Ray when its worker dies) on the cluster at
``address``, or on a Ray instance started here on ``workers`` CPUs. Ray is the extra ``ray``.
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import socket
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from uavarm._io import atomic_open, unsafe_name, write_text_atomic
from uavarm.artifacts import plain
from uavarm.errors import UavarmError

BACKENDS = ("local", "ray")
RAY_HINT = 'the Ray backend needs the extra ray: uv sync --extra ray (pip install "uavarm[ray]")'
SCHEMA = 1  # of study.json and the cell files
RETRIES = 2  # a cell whose worker process dies is run again this many times
CONNECT_TIMEOUT_S = 5.0  # [s] to reach a Ray cluster's address before giving up
WORKER_START_S = 120.0  # [s] for a first Ray worker to start and import uavarm


class StudyError(UavarmError, ValueError):
    """A study that cannot start: a bad backend or address, a directory of another study."""


class StudyInterrupted(UavarmError):
    """Ctrl-C during a study: the finished cells are in its directory; resume to go on."""

    def __init__(self, message: str, done: int, total: int) -> None:
        super().__init__(message)
        self.done, self.total = done, total


class StudyIncomplete(RuntimeError):
    """Some cells failed; ``result`` holds the others and the failures (inputs and error)."""

    def __init__(self, result: StudyResult) -> None:
        lines = "; ".join(f.line() for f in result.failures)
        super().__init__(f"{len(result.failures)} of {result.total} cells failed: {lines}")
        self.result = result


@dataclass(frozen=True)
class CellOutput:
    """What a cell may return besides its result: files to write into the study's directory,
    by relative path (each component a safe name), as bytes."""

    result: dict[str, Any]
    files: Mapping[str, bytes] = field(default_factory=dict)


@dataclass(frozen=True)
class Cell:
    """One unit of a study. ``key``: its file stem, unique in the study (a safe name);
    ``fn(*args)``: the work, a module-level function (shipped by reference); ``inputs``: JSON
    that describes it."""

    key: str
    fn: Callable[..., dict[str, Any] | CellOutput]
    args: tuple
    inputs: Mapping[str, Any]

    def __post_init__(self) -> None:
        why = unsafe_name(self.key)
        if why:
            raise StudyError(f"study cell key {why}")


@dataclass(frozen=True)
class Study:
    """A named set of cells and the JSON ``inputs`` that fix their results (scenario, robots'
    digests, settings). Its :meth:`digest` is what a study directory is checked against."""

    kind: str
    inputs: Mapping[str, Any]
    cells: tuple[Cell, ...]

    def __post_init__(self) -> None:
        keys = [c.key for c in self.cells]
        if len(set(keys)) != len(keys):
            dup = next(k for k in keys if keys.count(k) > 1)
            raise StudyError(f"study {self.kind}: cell key {dup!r} is not unique")

    def digest(self) -> str:
        """The hex SHA-256 of the kind, the inputs and every cell's key and inputs."""
        text = canonical({"kind": self.kind, "inputs": self.inputs, "schema": SCHEMA,
                          "cells": [[c.key, c.inputs] for c in self.cells]})
        return hashlib.sha256(text.encode()).hexdigest()


@dataclass(frozen=True)
class CellFailure:
    """A cell that raised, or whose worker died more often than the retries allow."""

    key: str
    inputs: Mapping[str, Any]
    error: str

    def line(self) -> str:
        return f"cell {self.key} ({canonical(self.inputs)}) failed: {self.error}"


@dataclass(frozen=True)
class StudyResult:
    """Every finished cell's result by key (in the study's order), the failures, how many cells
    were read back from the directory, the backend, and the wall time [s] of this run."""

    results: dict[str, dict[str, Any]]
    failures: tuple[CellFailure, ...]
    resumed: int
    backend: str
    seconds: float
    total: int

    @property
    def complete(self) -> bool:
        """Every cell finished."""
        return len(self.results) == self.total


def canonical(data: Any) -> str:
    """Compact JSON with sorted keys (what digests are taken of)."""
    return json.dumps(plain(data, nonfinite_as_null=False), sort_keys=True,
                      separators=(",", ":"), default=str)


def to_json(data: Any) -> str:
    """The text of a cell file: exact floats (NaN and infinities kept, as Python reads them)."""
    return json.dumps(plain(data, nonfinite_as_null=False), indent=1, allow_nan=True)


# ---------------------------------------------------------------- the work, in any process


def execute(fn: Callable, args: tuple) -> tuple[str, Any]:
    """Run one cell: ``("ok", result or CellOutput)`` or ``("error", "Type: message")``."""
    try:
        return "ok", fn(*args)
    except Exception as exc:  # a cell's failure is reported with its inputs; the study goes on
        text = "; ".join(s.strip() for s in str(exc).splitlines() if s.strip())
        return "error", f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _worker_init(parent: int) -> None:
    """A local pool worker: Ctrl-C is the driver's to handle, and the worker ends when the
    driver is gone (killed) instead of waiting for work for ever."""
    from planners.ompl_planner import exit_with_parent

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    exit_with_parent(parent)


# ---------------------------------------------------------------- the study's directory


class StudyDir:
    """The directory of one study: checked against the study's digest, cells written whole."""

    def __init__(self, root: str | os.PathLike[str], study: Study, digest: str,
                 resume: bool) -> None:
        self.root = Path(root)
        self.cells = self.root / "cells"
        head = self.root / "study.json"
        if self.root.is_symlink():
            raise StudyError(f"{self.root}: is a symbolic link; give the folder it points to")
        if self.root.exists() and not self.root.is_dir():
            raise StudyError(f"{self.root}: is a file, not a study folder")
        if head.is_file():
            try:
                old = json.loads(head.read_text(encoding="utf-8"))
                other = old["digest"]
            except (OSError, ValueError, KeyError, TypeError):
                raise StudyError(f"{head}: not a study file uavarm can read; give another "
                                 f"--out") from None
            if other != digest:
                raise StudyError(
                    f"{self.root}: holds cells of another study (kind {old.get('kind')!r}, "
                    f"inputs digest {str(other)[:12]}, this one {digest[:12]}); give another "
                    f"--out, they are not mixed")
            done = len(list(self.cells.glob("*.json"))) if self.cells.is_dir() else 0
            if done and not resume:
                raise StudyError(f"{self.root}: already holds {done} of {len(study.cells)} "
                                 f"cells of this study; --resume runs the rest")
        elif self.root.is_dir() and any(self.root.iterdir()):
            raise StudyError(f"{self.root}: holds files that are not a uavarm study; give a new "
                             f"or empty folder (this one is left as it is)")
        try:
            self.cells.mkdir(parents=True, exist_ok=True)
            write_text_atomic(head, to_json({
                "schema": SCHEMA, "kind": study.kind, "digest": digest,
                "inputs": study.inputs, "cells": [c.key for c in study.cells]}) + "\n")
        except OSError as exc:
            raise StudyError(f"{self.root}: cannot write here ({exc.strerror})") from None
        self.digest = digest

    def done(self, cell: Cell) -> dict[str, Any] | None:
        """The result kept for ``cell``, or None (absent, unreadable or of another study)."""
        path = self.cells / f"{cell.key}.json"
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None
        if not isinstance(data, dict) or data.get("digest") != self.digest:
            return None
        return data.get("result")

    def keep(self, cell: Cell, out: dict[str, Any] | CellOutput) -> dict[str, Any]:
        """Write the cell's files, then its cell file (last: it marks the cell done); return
        its result as read back from the JSON."""
        result, files = (out.result, out.files) if isinstance(out, CellOutput) else (out, {})
        for rel, data in files.items():
            parts = rel.split("/")  # relative, each component one safe name
            bad = [why for why in map(unsafe_name, parts) if why]
            if bad:
                raise StudyError(f"cell {cell.key}: output file {rel!r}: a component {bad[0]}")
            path = self.root.joinpath(*parts)
            path.parent.mkdir(parents=True, exist_ok=True)
            with atomic_open(path, "wb") as fh:
                fh.write(data)
        text = to_json({"key": cell.key, "digest": self.digest, "inputs": cell.inputs,
                        "result": result})
        write_text_atomic(self.cells / f"{cell.key}.json", text + "\n")
        return json.loads(text)["result"]

    def failures(self, failures: Sequence[CellFailure]) -> None:
        path = self.root / "failures.json"
        if failures:
            write_text_atomic(path, to_json([{"key": f.key, "inputs": f.inputs,
                                               "error": f.error} for f in failures]) + "\n")
        elif path.is_file():
            path.unlink()


# ---------------------------------------------------------------- backends


def check_backend(backend: str, address: str | None = None) -> None:
    """Refuse an unknown backend, ``address`` without Ray, or Ray when it is not installed
    (:class:`StudyError`, one line)."""
    if backend not in BACKENDS:
        raise StudyError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if address is not None and backend != "ray":
        raise StudyError("--address joins a Ray cluster: it needs --backend ray")
    if backend == "ray":
        import importlib.util

        if importlib.util.find_spec("ray") is None:
            raise StudyError(RAY_HINT)


def check_address(address: str, timeout: float = CONNECT_TIMEOUT_S) -> None:
    """Refuse a Ray address (``HOST:PORT``, ``ray://HOST:PORT`` or ``auto``) whose port does
    not answer within ``timeout`` seconds, in one line, before Ray would retry for minutes."""
    if address == "auto":
        return
    hostport = address.split("://", 1)[-1]
    host, sep, port = hostport.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise StudyError(f"--address must be HOST:PORT (the head node's, e.g. 10.0.0.5:6379) "
                         f"or auto, got {address!r}")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout):
            pass
    except OSError as exc:
        why = "timed out" if isinstance(exc, TimeoutError | socket.timeout) else \
            (exc.strerror or type(exc).__name__)
        raise StudyError(f"--address {address}: no Ray cluster answers there ({why} within "
                         f"{timeout:g} s); start one with 'ray start --head' on that "
                         f"node") from None


def _run_local(cells: list[Cell], workers: int, on_done: Callable) -> None:
    if workers == 1:
        for cell in cells:
            on_done(cell, execute(cell.fn, cell.args))
        return
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    ctx = multiprocessing.get_context("spawn")
    todo, tries = list(cells), {c.key: 0 for c in cells}
    while todo:
        pool = ProcessPoolExecutor(max_workers=min(workers, len(todo)), mp_context=ctx,
                                   initializer=_worker_init, initargs=(os.getpid(),))
        try:
            pending = {pool.submit(execute, c.fn, c.args): c for c in todo}
            todo = []
            while pending:
                finished, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in finished:
                    cell = pending.pop(fut)
                    try:
                        out = fut.result()
                    except BrokenProcessPool:  # a worker died: every cell in flight again
                        tries[cell.key] += 1
                        if tries[cell.key] > RETRIES:
                            out = ("error", f"its worker process died {tries[cell.key]} times")
                        else:
                            todo.append(cell)
                            continue
                    on_done(cell, out)
            pool.shutdown(wait=True)
        except BaseException:
            for proc in list(getattr(pool, "_processes", {}).values()):
                proc.terminate()  # Ctrl-C: the cells in flight are dropped, not waited for
            pool.shutdown(wait=False, cancel_futures=True)
            raise


def quiet_uv_hook() -> None:
    """Make Ray start its workers with this interpreter. Ray 2.61, run under ``uv run``, would
    otherwise start each worker with ``uv run`` in a copy of the working directory, an
    environment without the project's extras (so without Ray itself): they never start. The
    variable is read when Ray is imported; the constant covers a Ray imported before. Ray's
    usage statistics stay off unless ``RAY_USAGE_STATS_ENABLED`` says otherwise."""
    os.environ["RAY_ENABLE_UV_RUN_RUNTIME_ENV"] = "0"
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # nothing sent out unless asked
    try:
        import ray  # noqa: F401
        from ray._private import ray_constants
    except ImportError:
        raise StudyError(RAY_HINT) from None
    ray_constants.RAY_ENABLE_UV_RUN_RUNTIME_ENV = False


def _worker_version() -> str:
    from importlib import metadata

    return metadata.version("uavarm")


def _run_ray(cells: list[Cell], workers: int, address: str | None, on_done: Callable) -> None:
    quiet_uv_hook()
    import ray

    started = not ray.is_initialized()
    if started:
        kw: dict[str, Any] = {"address": address} if address else {"num_cpus": workers}
        ray.init(include_dashboard=False, log_to_driver=False, logging_level="ERROR", **kw)
    pending: dict = {}
    try:
        probe = ray.remote(num_cpus=0)(_worker_version).remote()
        try:
            ray.get(probe, timeout=WORKER_START_S)
        except ray.exceptions.GetTimeoutError:
            raise StudyError(f"no Ray worker started within {WORKER_START_S:g} s (see "
                             f"raylet.err in the Ray session's logs)") from None
        except ray.exceptions.RayError as exc:
            first = next((s for s in str(exc).splitlines() if "Error" in s), str(exc))
            raise StudyError(f"the Ray workers cannot run uavarm ({first.strip()}); install "
                             f"it on every node, as on this one") from None
        remote = ray.remote(num_cpus=1, max_retries=RETRIES)(execute)
        pending = {remote.remote(c.fn, c.args): c for c in cells}
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                cell = pending.pop(ref)
                try:
                    out = ray.get(ref)
                except ray.exceptions.RayError as exc:  # the worker died more than RETRIES
                    first = next((s for s in str(exc).splitlines() if s.strip()), "")
                    out = ("error", f"{type(exc).__name__} after {RETRIES} retries: {first}")
                on_done(cell, out)
    finally:
        for ref in pending:
            ray.cancel(ref, force=True)
        if started:
            ray.shutdown()


# ---------------------------------------------------------------- the runner


def run_study(study: Study, *, backend: str = "local", workers: int = 1,
              address: str | None = None, out: str | os.PathLike[str] | None = None,
              resume: bool = False, progress: bool = False,
              say: Callable[[str], Any] = lambda line: None) -> StudyResult:
    """Run every cell of ``study`` that its directory ``out`` does not already hold.

    Parameters
    ----------
    backend, workers, address
        ``"local"``: ``workers`` spawned processes (1: this process). ``"ray"``: the Ray cluster
        at ``address``, or a Ray instance started here on ``workers`` CPUs.
    out
        The study's directory (module docstring); None keeps nothing.
    resume
        Read the cells ``out`` holds and run only the others (without it, a directory that
        holds cells of this study is refused).
    progress
        A progress bar on stderr: cells done / total, failed, ETA.
    say
        Receives one line per failed cell (its inputs and error); the study goes on.

    Raises
    ------
    StudyError
        Before any cell runs: a bad backend or address, Ray not installed, ``out`` not usable.
    StudyInterrupted
        On Ctrl-C, after the finished cells are written.
    """
    check_backend(backend, address)
    if address is not None:
        check_address(address)
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise StudyError(f"workers must be an integer >= 1, got {workers!r}")
    digest = study.digest()
    folder = StudyDir(out, study, digest, resume) if out is not None else None
    results: dict[str, dict[str, Any]] = {}
    if folder is not None:
        for cell in study.cells:
            kept = folder.done(cell)
            if kept is not None:
                results[cell.key] = kept
    resumed = len(results)
    todo = [c for c in study.cells if c.key not in results]
    failures: list[CellFailure] = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(study.cells), initial=resumed, unit="cell", file=sys.stderr,
                   desc=f"{study.kind} ({backend})", leave=False, dynamic_ncols=True)

    def on_done(cell: Cell, outcome: tuple[str, Any]) -> None:
        status, value = outcome
        if status == "ok":
            if folder is not None:
                results[cell.key] = folder.keep(cell, value)
            else:
                result = value.result if isinstance(value, CellOutput) else value
                results[cell.key] = json.loads(to_json(result))
        else:
            failures.append(CellFailure(cell.key, cell.inputs, str(value)))
            if folder is not None:
                folder.failures(failures)
            say(failures[-1].line())
        if bar is not None:
            bar.update(1)
            if failures:
                bar.set_postfix(failed=len(failures))

    began = time.perf_counter()
    try:
        if todo:
            if backend == "local":
                _run_local(todo, workers, on_done)
            else:
                _run_ray(todo, workers, address, on_done)
    except KeyboardInterrupt:
        where = f" kept in {folder.root}; --resume runs the rest" if folder is not None else ""
        raise StudyInterrupted(f"study interrupted: {len(results)} of {len(study.cells)} cells "
                               f"done{where}", len(results), len(study.cells)) from None
    finally:
        if bar is not None:
            bar.close()
    if folder is not None:
        folder.failures(failures)
    ordered = {c.key: results[c.key] for c in study.cells if c.key in results}
    return StudyResult(ordered, tuple(failures), resumed, backend,
                       time.perf_counter() - began, len(study.cells))


