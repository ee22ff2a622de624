"""The two jobs ``systems.codegen.kernel_build`` hands to a child process, run as a script (standard
library only, so it starts at once); ``kernel_build`` imports it only for its path and
:func:`kill_group`. It is the build side of the kernels' seam and imports no limb_mpc module.

    python -I kernel_child.py run TIMEOUT_S PARENT_PID FOLDER -- COMMAND...
    python -I kernel_child.py check PARENT_PID < request.json

``run`` runs the C compiler in a process group of its own, with ``$TMPDIR`` inside the build
folder ``FOLDER``. It kills that whole group (the driver, ``cc1``, ``as``, ``ld``) when the
compiler outlasts ``TIMEOUT_S`` (exit 124), when this process is told to stop (SIGTERM, SIGINT,
SIGHUP) or when the parent dies, however it dies, ``kill -9`` included (Linux's parent-death
signal), and then removes ``FOLDER``: a stopped run leaves no compiler running and no temporary
file. Otherwise it exits with the compiler's code.

``check`` loads a library with ``ctypes`` and evaluates it on the input in the request, so a
damaged, truncated or foreign file (which can kill the process that loads it with SIGBUS or
SIGSEGV) is found here, never in the run. The library must export ``limb_mpc_signature``
returning the request's signature (so another kernel's library under this one's name is refused
before its entry point is called) and ``limb_mpc_batch``. Prints the outputs as JSON; exit 3
with a reason on standard error for a library that loads but is not the one asked for.
"""

import ctypes
import json
import os
import shutil
import signal
import subprocess
import sys

_PR_SET_PDEATHSIG = 1  # linux/prctl.h
_STOP_SIGNALS = tuple(getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP")
                      if hasattr(signal, name))


class _Stop(Exception):
    def __init__(self, signum):
        super().__init__(signum)
        self.signum = signum


def _raise_stop(signum, frame):
    for each in _STOP_SIGNALS:  # once: a second signal must not interrupt the cleanup
        signal.signal(each, signal.SIG_IGN)
    raise _Stop(signum)


def _follow_parent(parent: int) -> None:
    """Take the stop signals (a pool worker starts us with them blocked) and get SIGTERM when
    the parent dies."""
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, _STOP_SIGNALS)
    for each in _STOP_SIGNALS:
        signal.signal(each, _raise_stop)
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent:  # the parent died before the line above ran
        raise _Stop(signal.SIGTERM)


def kill_group(process) -> None:
    """Kill ``process``'s whole process group (the compiler and what it started) and reap it."""
    try:
        os.killpg(process.pid, signal.SIGKILL)
    except OSError:
        pass
    process.wait()


def run(timeout: float, parent: int, folder: str, command: list) -> int:
    compiler = None
    try:
        _follow_parent(parent)
        scratch = os.path.join(folder, "tmp")
        os.makedirs(scratch, exist_ok=True)
        # The compiler's own temporary files (gcc's cc*.s, cc*.o) go into the build folder.
        environment = dict(os.environ, TMPDIR=scratch, TMP=scratch, TEMP=scratch)
        compiler = subprocess.Popen(command, cwd=folder, env=environment, stdin=subprocess.DEVNULL,
                                    start_new_session=True)
        try:
            return compiler.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            kill_group(compiler)
            print(f"the C compiler took more than {timeout:g} s (LIMB_MPC_COMPILE_TIMEOUT)",
                  file=sys.stderr)
            return 124
    except _Stop as stop:
        if compiler is not None:
            kill_group(compiler)
        shutil.rmtree(folder, ignore_errors=True)
        return 128 + int(stop.signum)


def check(parent: int) -> int:
    try:
        _follow_parent(parent)
        request = json.load(sys.stdin)
        try:
            library = ctypes.CDLL(request["library"])
        except OSError as error:
            print(f"does not load ({error})", file=sys.stderr)
            return 3
        try:
            signature = library.limb_mpc_signature
            batch = library.limb_mpc_batch
        except AttributeError as error:
            print(f"not a limb-mpc kernel ({error})", file=sys.stderr)
            return 3
        signature.restype, signature.argtypes = ctypes.c_char_p, []
        found = (signature() or b"").decode(errors="replace")
        if found != request["signature"]:
            print(f"another kernel: its signature is {found!r}", file=sys.stderr)
            return 3
        batch.restype = ctypes.c_int
        batch.argtypes = [ctypes.c_int] + [ctypes.c_void_p] * 4
        x = (ctypes.c_double * max(1, len(request["input"])))(*request["input"])
        p = (ctypes.c_double * max(1, len(request["parameters"])))(*request["parameters"])
        out0 = (ctypes.c_double * max(1, request["sizes"][0]))()
        out1 = (ctypes.c_double * max(1, request["sizes"][1]))()
        if batch(1, x, p, out0, out1 if request["sizes"][1] else None):
            print("its entry point reported a failure", file=sys.stderr)
            return 3
        json.dump([list(out0)[:request["sizes"][0]], list(out1)[:request["sizes"][1]]],
                  sys.stdout)
        return 0
    except _Stop as stop:
        return 128 + int(stop.signum)


if __name__ == "__main__":
    if sys.argv[1] == "run":
        separator = sys.argv.index("--")
        sys.exit(run(float(sys.argv[2]), int(sys.argv[3]), sys.argv[4],
                     sys.argv[separator + 1:]))
    sys.exit(check(int(sys.argv[2])))
