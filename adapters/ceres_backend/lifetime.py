"""Nothing of a helper call outlives the process that made it, however that process ends.

The Ceres helper runs as a child of the run's process -- a sweep's forked run, ``rbench
run``, any script -- and that process can end without running any Python: SIGKILL from the
sweep's hard limit (which kills the run's process group), from a user or the OOM killer, or
the death of the sweep (its runs die with it, ``PR_SET_PDEATHSIG``).  Two mechanisms make
that leave nothing behind, and neither needs the dying process to do anything:

* **Processes: a kept process group** (:class:`Group`).  The helper runs in a process group
  of its own, led by a *keeper*: ``/bin/sh`` blocked reading a pipe whose only writer is
  the calling process.  When that process ends, the kernel closes the pipe, the keeper's
  ``read`` returns and it SIGKILLs its group -- the helper, anything the helper started,
  itself.  A group of its own (not the run's) so that the adapter's own time limit can kill
  the helper and its children without killing the run.  Not ``PR_SET_PDEATHSIG`` on the
  helper: that reaches the helper only, not what it started; it fires when the *thread*
  that started the helper ends, not the process; and it needs a ``preexec_fn``, which is
  unsafe in a threaded process (BLAS and OpenMP threads).
* **Files: unnamed** (:func:`unnamed`).  The graph, spec, result and the helper's stderr are
  ``tempfile.TemporaryFile`` files (``O_TMPFILE``: no directory entry), handed to the
  helper as ``/dev/fd/N`` (inherited with ``pass_fds``).  The kernel frees such a file when
  the last process holding it ends, so nothing is ever left in ``TMPDIR``: there is no
  folder to remove, by anyone.

Linux (``/dev/fd`` re-opens the file; the helper is built on Debian).
"""
from __future__ import annotations

import os
import signal
import subprocess
import tempfile
from typing import IO

KEEPER = ("/bin/sh", "-c", "read _; kill -KILL 0")
"""Waits for its stdin to end (this process closing it, or ending), then kills its group."""


class Group:
    """A process group that dies with this process (module doc).  Start the helper in it
    with :meth:`popen`; :meth:`close` kills the whole group, the keeper included."""

    def __init__(self):
        self._keeper = subprocess.Popen(KEEPER, stdin=subprocess.PIPE,
                                        stdout=subprocess.DEVNULL,
                                        stderr=subprocess.DEVNULL, process_group=0)
        self.pgid = self._keeper.pid

    def popen(self, cmd: list[str], **kwargs) -> subprocess.Popen:
        """``subprocess.Popen(cmd, **kwargs)`` in this group."""
        return subprocess.Popen(cmd, process_group=self.pgid, **kwargs)

    def close(self) -> None:
        """SIGKILL every process of the group and reap the keeper (idempotent: once the
        keeper is reaped its pid, the group's id, may belong to someone else)."""
        if self._keeper.returncode is not None:
            return
        try:
            os.killpg(self.pgid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        try:
            self._keeper.stdin.close()
        except OSError:
            pass
        self._keeper.wait()

    def __enter__(self) -> "Group":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def unnamed(text: str | None = None) -> IO[bytes]:
    """An unnamed temporary file (module doc) holding ``text``; the helper opens it by
    :func:`path` when started with ``pass_fds=[f.fileno()]``."""
    f = tempfile.TemporaryFile()
    if text is not None:
        f.write(text.encode("utf-8"))
        f.flush()
        f.seek(0)
    return f


def path(f: IO) -> str:
    """The name a child started with ``pass_fds=[f.fileno()]`` opens ``f`` by."""
    return f"/dev/fd/{f.fileno()}"


def contents(f: IO) -> str:
    """Everything in ``f`` (from its start, whatever its offset: a child writing to it by
    :func:`path` or as its stderr may share or not share the offset)."""
    fd = f.fileno()
    return os.pread(fd, os.fstat(fd).st_size, 0).decode("utf-8", "replace")
