"""Long native calls (COLMAP's feature extraction, matching, mapping) in a worker process.

Python delivers a signal only between bytecodes: while pycolmap's incremental mapping runs
(minutes, one native call) Ctrl-C and SIGTERM wait for it to return, so an interrupted run
had to be killed and left its temporary folder behind. :func:`call_in_worker` runs the call
in a child process (a fresh interpreter: no copy of the parent's threads or locks)
while the parent waits in a short timeout loop, where KeyboardInterrupt arrives at once; the
parent then ends the child and its ``finally`` clauses clean up. The call and its arguments go to
the child as a pickle file in the caller's temporary folder, its result (or exception) comes
back as another; the child computes exactly what the parent would have (same code, same
inputs, same seeds), so results do not change.
"""

from __future__ import annotations

import contextlib
import itertools
import os
import pickle
import signal
import subprocess
import sys
import tempfile
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

from camlidar.errors import CamlidarError

_POLL_S = 0.1  # how often the parent looks at the child: the delay of a Ctrl-C at most
_STOP_GRACE_S = 5.0  # SIGTERM, then SIGKILL after this long
_SERIAL = itertools.count()


class WorkerError(CamlidarError):
    """The worker process ended without a result (killed, or crashed inside native code)."""


def _child(job: str, result: str) -> None:
    """The worker's entry: run the pickled (fn, args, kwargs, steps) of ``job``; pickle ("ok", value)
    or ("error", exception, traceback) to ``result``."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # only the parent decides; it ends this process
    _die_with_parent()
    with open(job, "rb") as fh:
        fn, args, kwargs, steps = pickle.load(fh)
    if steps is not None:
        kwargs = dict(kwargs, on_step=_StepWriter(steps))
    try:
        out: tuple = ("ok", fn(*args, **kwargs))
    except BaseException as exc:  # noqa: BLE001 - every failure goes back to the parent
        out = ("error", exc, traceback.format_exc())
    try:
        data = pickle.dumps(out)
        pickle.loads(data)  # an exception with its own __init__ (InputError) pickles but does not load
    except Exception:  # then its text, as the same kind of error to the user
        exc = out[1] if out[0] == "error" else None
        kind = CamlidarError if isinstance(exc, CamlidarError) else RuntimeError
        data = pickle.dumps(("error", kind(str(exc) if kind is CamlidarError else f"{type(exc).__name__}: {exc}"),
                             out[-1]))
    tmp = result + ".tmp"
    with open(tmp, "wb") as fh:
        fh.write(data)
    os.replace(tmp, result)  # the parent never reads half a result


def _die_with_parent() -> None:
    """Linux: SIGKILL this process when the parent dies (even by SIGKILL), so no worker is orphaned."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):
        pass


class _StepWriter:
    """``on_step`` in the child: one line per step into a file the parent reads as it waits."""

    def __init__(self, path: str) -> None:
        self.path = path

    def __call__(self, text: str) -> None:
        with open(self.path, "a", encoding="utf-8") as fh:
            fh.write(text.replace("\n", " ") + "\n")


def call_in_worker(fn: Callable[..., Any], *args: Any, work_dir: Path,
                   on_step: Callable[[str], None] | None = None, **kwargs: Any) -> Any:
    """``fn(*args, **kwargs)`` in a worker process; its result, or its exception raised here.

    ``fn`` must be a module-level function and its arguments picklable. ``work_dir`` (an
    existing temporary folder the caller removes) receives the job and result files. ``on_step``
    (optional) is called here with each text the worker's ``on_step`` gets (``fn`` must then
    take an ``on_step`` keyword). KeyboardInterrupt (Ctrl-C, or SIGTERM as the CLI maps it)
    ends the worker and propagates.
    """
    worker = Worker(fn, *args, work_dir=work_dir, steps=on_step is not None, **kwargs)
    try:
        return worker.wait(on_step)
    finally:
        worker.stop()


class Worker:
    """``fn(*args, **kwargs)`` started in a worker process now, its result collected by :meth:`wait`.

    The caller goes on meanwhile: on two cores the SfM's SIFT features of KITTI drive 0009 (57 s,
    one thread) run beside the LiDAR pose refinement (54 s) instead of after it. ``steps``: ``fn``
    takes an ``on_step`` keyword, whose texts :meth:`wait` hands on. :meth:`stop` (also when the
    caller fails or is interrupted before waiting) ends the process; the caller removes
    ``work_dir``.
    """

    def __init__(self, fn: Callable[..., Any], *args: Any, work_dir: Path, steps: bool = False,
                 **kwargs: Any) -> None:
        self.name = getattr(fn, "__name__", "the native call")
        work_dir = Path(work_dir)
        stem = f"worker-{os.getpid()}-{next(_SERIAL)}"  # several may share work_dir (the render workers)
        job, self.result = work_dir / f"{stem}.job.pkl", work_dir / f"{stem}.result.pkl"
        self.steps = work_dir / f"{stem}.steps" if steps else None
        self.read = 0
        self.proc: subprocess.Popen | None = None
        with open(job, "wb") as fh:
            pickle.dump((fn, args, kwargs, None if self.steps is None else str(self.steps)), fh)
        # A plain interpreter running this module, not multiprocessing's spawn: that re-imports the
        # caller's __main__, which reran a script without a main guard. Its own session: a Ctrl-C in
        # the terminal reaches only the parent, which then ends the worker.
        env = dict(os.environ)
        package_root = str(Path(__file__).resolve().parents[2])  # the camlidar in use, not another installed one
        env["PYTHONPATH"] = os.pathsep.join([package_root, *filter(None, [env.get("PYTHONPATH")])])
        self.proc = subprocess.Popen([sys.executable, "-m", "camlidar.init.worker", str(job), str(self.result)],
                                     env=env, start_new_session=True)

    def wait(self, on_step: Callable[[str], None] | None = None) -> Any:
        """Wait for the worker (in short timeouts, where Ctrl-C arrives at once); its result, or its
        exception raised here."""
        proc = self.proc
        try:
            while proc.poll() is None:
                with contextlib.suppress(subprocess.TimeoutExpired):
                    proc.wait(_POLL_S)
                self.read = _forward_steps(self.steps, self.read, on_step)
            self.read = _forward_steps(self.steps, self.read, on_step)
        finally:
            exitcode = self.stop()
        result = self.result
        if not result.exists():
            raise WorkerError(f"{self.name}'s worker process ended with exit code {exitcode} and no result")
        with open(result, "rb") as fh:
            out = pickle.load(fh)
        result.unlink()
        if out[0] == "ok":
            return out[1]
        exc = out[1]
        if isinstance(exc, BaseException) and not isinstance(exc, (CamlidarError, KeyboardInterrupt)):
            exc.add_note(f"in the worker process:\n{out[2]}")
        raise exc

    def running(self, on_step: Callable[[str], None] | None = None) -> bool:
        """Hand on the texts written so far to ``on_step``; whether the worker still runs (no wait)."""
        self.read = _forward_steps(self.steps, self.read, on_step)
        return self.proc is not None and self.proc.poll() is None

    def stop(self) -> int | None:
        """End the worker if it still runs; its exit code (None: it never started)."""
        return _stop(self.proc)


class Prefetch:
    """Work started ahead in a worker process, in a temporary folder of its own, for a later step.

    A subclass fills :attr:`folder` and calls :meth:`start`; the later step checks that the
    work is what it would have done, and takes the worker's result from :meth:`wait`.
    :meth:`close` (also on leaving it as a context manager) ends the worker and removes the
    folder; it may be called more than once.
    """

    def __init__(self, prefix: str) -> None:
        self._tmp = tempfile.TemporaryDirectory(prefix=prefix)
        self.folder = Path(self._tmp.name)
        self.worker: Worker | None = None

    def start(self, fn: Callable[..., Any], *args: Any, steps: bool = False, **kwargs: Any) -> None:
        self.worker = Worker(fn, *args, work_dir=self.folder, steps=steps, **kwargs)

    def wait(self, on_step: Callable[[str], None] | None = None) -> Any:
        """The worker's result once it is done (its error raised here); once only."""
        if self.worker is None:
            raise WorkerError("the work started ahead was closed before it was used")
        try:
            return self.worker.wait(on_step)
        finally:
            self.worker = None

    def close(self) -> None:
        if self.worker is not None:
            self.worker.stop()
            self.worker = None
        self._tmp.cleanup()

    def __enter__(self):
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _forward_steps(steps: Path | None, read: int, on_step: Callable[[str], None] | None) -> int:
    """Hand the step lines the worker wrote since offset ``read`` to ``on_step``; the new offset."""
    if steps is None or on_step is None or not steps.exists():
        return read
    with open(steps, "rb") as fh:
        fh.seek(read)
        chunk = fh.read()
    end = chunk.rfind(b"\n") + 1  # whole lines only
    for line in chunk[:end].decode("utf-8").splitlines():
        on_step(line)
    return read + end


def _stop(proc: subprocess.Popen | None) -> int | None:
    """End the worker if it still runs (SIGTERM, then SIGKILL), reap it; its exit code."""
    if proc is None:
        return None  # interrupted before it started
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(_STOP_GRACE_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


if __name__ == "__main__":
    _child(sys.argv[1], sys.argv[2])
