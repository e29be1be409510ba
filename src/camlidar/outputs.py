"""Result folders that are written all at once or not at all.

A run stages its files in a hidden folder beside the destination and moves them into
place only when everything is written; an interrupted run leaves no partial result,
and an earlier result is never overwritten unless the caller asks for it.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import platform
import shutil
import signal
import tempfile
import threading
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from camlidar import __version__
from camlidar.data.calibration import atomic_write_text
from camlidar.errors import CamlidarError


def check_output_dir(out: Path, products: Iterable[str], force: bool) -> None:
    """Refuse to overwrite an earlier result in ``out`` unless ``force``."""
    if out.exists() and not out.is_dir():
        raise CamlidarError(f"{out}: exists and is not a folder")
    # Said before the work, not when its results are written (minutes later, as a traceback before).
    existing = next(p for p in (out, *out.parents) if p.exists())
    if not os.access(existing, os.W_OK | os.X_OK):
        raise CamlidarError(f"{out}: cannot write there ({existing} is not writable)")
    if force or not out.is_dir():
        return
    present = [p for p in products if (out / p).exists()]
    if present:
        raise CamlidarError(f"{out}: already holds a result ({present[0]}); use --force to overwrite it")


@contextmanager
def staged_output(out: Path, force: bool = False, products: Iterable[str] = ()) -> Iterator[Path]:
    """Yield a staging folder; on success move its contents into ``out``, else delete it."""
    out = Path(out)
    products = list(products)
    check_output_dir(out, products, force)
    created = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    done = False
    try:
        stage = Path(tempfile.mkdtemp(prefix=".camlidar-partial-", dir=out))
        try:
            yield stage
            # A signal half-way through these moves would leave part of a result: it waits until they end.
            with _signals_deferred():
                for item in sorted(stage.iterdir()):
                    target = out / item.name
                    if target.is_dir() and not target.is_symlink():
                        shutil.rmtree(target)
                    os.replace(item, target)
                done = True
        finally:
            shutil.rmtree(stage, ignore_errors=True)
    finally:
        if created and not done:
            # A failed or interrupted run leaves no --out folder it made (empty now; kept if not).
            with contextlib.suppress(OSError):
                out.rmdir()


@contextmanager
def _signals_deferred() -> Iterator[None]:
    """SIGINT and SIGTERM noted, not acted on, inside the block; the first is handled as usual after it."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    got: list[int] = []
    sigs = (signal.SIGINT, signal.SIGTERM)
    old = {s: signal.signal(s, lambda signum, frame: got.append(signum)) for s in sigs}
    try:
        yield
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)
        if got:
            handler = old[got[0]]
            if callable(handler):
                handler(got[0], None)  # Python's or the CLI's handler: raises KeyboardInterrupt
            elif handler == signal.SIG_DFL:
                signal.raise_signal(got[0])


def jsonable(obj: Any) -> Any:
    """Plain JSON types for numpy values; non-finite floats become null (JSON has no NaN)."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def write_json(path: Path, data: Any) -> None:
    """``data`` as indented JSON, written atomically."""
    atomic_write_text(path, json.dumps(jsonable(data), indent=2))


def environment() -> dict[str, str]:
    """The versions a result was made with, for its log."""
    return {"camlidar": __version__, "python": platform.python_version(), "machine": platform.machine()}
