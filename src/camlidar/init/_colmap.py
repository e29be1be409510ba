"""pycolmap, imported here for every module that uses it (``from camlidar.init._colmap import pycolmap``).

Importing pycolmap installs glog's failure-signal handler, which also takes SIGTERM: a ``kill``
then printed a native stack dump and ended the process at once (exit -15), past the CLI's
handler and every ``finally`` (temporary folders, staged results left behind). SIGTERM's
handler from before the import is put back; glog keeps the crash signals (SIGSEGV, SIGABRT...).
"""

import signal

_SIGTERM_BEFORE = signal.getsignal(signal.SIGTERM)

import pycolmap  # noqa: E402

try:
    # None: a handler not set from Python (there was none before the import): the default, death quietly
    signal.signal(signal.SIGTERM, signal.SIG_DFL if _SIGTERM_BEFORE is None else _SIGTERM_BEFORE)
except ValueError:  # imported outside the main thread: signals cannot be set there
    pass

__all__ = ["pycolmap"]
