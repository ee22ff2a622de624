"""Compiled kernels from plain recipes: code generation, the C compiler, the on-disk cache and
the self-test every library passes before a run uses it.

A :class:`KernelRecipe` says what one library is: its kind and sizes, the parts of its cache key
(what selects it besides this module: the arm, the links), the source files its generated code
is derived from, a CasADi ``Function [x, p] -> outputs`` made only when the library is built,
and its known answer (an input and the outputs a reference gives there) computed only when a
library is read from disk. :func:`load_library` returns the loaded, checked library or raises
:class:`KernelUnavailable` saying why none can be had. The seam runs one way:
``systems.codegen.kernels`` (the evaluators, the equations, the numpy fallback) builds recipes and
calls this module, which imports nothing of the dynamics, the arm or the evaluators; its only
limb-mpc import is ``systems.codegen.kernel_child``, the child process that runs the compiler and
checks a library (``python -I``, the standard library only).

The library
-----------
CasADi generates C code from the recipe's function; a batch driver appended to it evaluates the
function at ``k`` rows of ``x`` with one shared ``p``, each output at its own stride, and the
library carries a signature string (kind, sizes and key) that every load checks, so another
kernel's library under this one's name is refused before its entry point is called. The system C
compiler builds it into a shared library loaded with ``ctypes``.

The cache
---------
Libraries live in ``$LIMB_MPC_CACHE``, else ``$XDG_CACHE_HOME/limb-mpc``, else
``~/.cache/limb-mpc``, as ``<kind>_<n>j_<key>.so`` with ``<kind>_<n>j_<key>.so.sha256`` beside
it. The key hashes everything a library depends on: the kind and its sizes, the recipe's key
parts, the bytes of the recipe's source files and of this module's (:data:`BUILD_SOURCES`),
CasADi's and numpy's versions, the compiler's resolved path, its command words and its
``--version`` text, and the flags; a hit needs no code generation. A library is built in a
``.build-*`` folder, evaluated in a child process against the known answer (which also reads
its signature) and only then renamed into place with the SHA-256 of its bytes beside it. A
library is loaded into the run only when its bytes match that checksum; one that does not
(damaged, truncated, foreign, another kernel's) is checked in a child process first, so it can
never crash the run, and is removed and rebuilt once if it fails. A folder that cannot hold the
cache (read-only, a file, a dangling symlink or a loop, a path under a file) is replaced by a
private temporary one, removed at exit. The cache is trimmed by size after each build: past
:data:`CACHE_LIMIT_BYTES` the least recently used libraries go first, and build folders left by
a killed process are removed after an hour.

The environment
---------------
``CC`` is the compiler, a command whose words after the first are passed after limb-mpc's own
flags (so ``CC='gcc -O0'`` builds at -O0); else ``cc``, ``gcc`` or ``clang`` on the PATH.
``LIMB_MPC_COMPILE_TIMEOUT`` (s, default 300) bounds one compiler run.
:func:`check_build_environment` checks both and settles the cache folder before a run starts.
"""

from __future__ import annotations

import atexit
import contextlib
import ctypes
import hashlib
import importlib.metadata
import json
import math
import os
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from limb_mpc.systems.codegen import kernel_child

__all__ = ["KernelRecipe", "KnownAnswer", "Library", "load_library", "KernelUnavailable",
           "KernelWarning", "KernelEnvironmentError", "notice", "kernel_cache_folder",
           "compiler_available", "compiler_command", "compile_timeout", "compiler_problem",
           "check_build_environment", "trim_cache", "CACHE_LIMIT_BYTES", "BUILD_SOURCES"]

_COMPILE_FLAGS = ("-O1", "-shared", "-fPIC", "-std=c99")
DEFAULT_COMPILE_TIMEOUT_S = 300.0
# The cache's bound: past it, the least recently used libraries are removed. It holds a few
# hundred of the largest library, the 7-joint arm's residual (docs/formulation.md, "The
# compiled kernels", gives the sizes).
CACHE_LIMIT_BYTES = 200 * 2 ** 20
_STALE_BUILD_S = 3600.0  # a build folder this old was left by a process killed mid-build
# This module (the batch driver, the loader, the known-answer test) and the child that builds
# and checks every library: a cached library is as good as the code that made and checked it.
# tests/systems/test_kernel_cache.py checks they import no other limb_mpc module.
BUILD_SOURCES = (Path(__file__), Path(kernel_child.__file__))
_CHILD = Path(kernel_child.__file__)


class KernelWarning(UserWarning):
    """The compiled kernels are not used as asked, or a damaged cached library was rebuilt: the
    reason, once per process."""


class KernelEnvironmentError(ValueError):
    """A bad ``CC``, ``LIMB_MPC_COMPILE_TIMEOUT`` or (``systems.codegen.kernels``)
    ``LIMB_MPC_KERNEL``: the message names it."""


class KernelUnavailable(Exception):
    """A library that cannot be had (the message says why); the caller falls back to numpy."""


@dataclass(frozen=True)
class KnownAnswer:
    """The self-test of a library: its outputs at ``input`` (input_size,) with ``parameters``
    (parameter_size,) must equal ``outputs`` (one flat array per output, in the generated
    layout) to 1e-8 relative."""

    input: np.ndarray
    parameters: np.ndarray
    outputs: list[np.ndarray]


@dataclass(frozen=True)
class KernelRecipe:
    """What one library is, in plain terms (see the module docstring).

    ``function`` and ``known_answer`` are callables because they cost: the function needs
    CasADi (whose import a run with a warm cache is spared) and is made only to build; the
    known answer runs the reference and is computed only when a library is read from disk.
    """

    kind: str  # the library's name and signature, e.g. "residual"
    joints: int
    input_size: int
    parameter_size: int
    output_sizes: tuple[int, ...]  # one or two outputs
    key_parts: tuple[bytes, ...]  # what besides this module selects the library
    sources: tuple[Path, ...]  # the files the generated code is derived from
    function: Callable[[], Any]  # -> casadi.Function [x, p] -> outputs
    known_answer: Callable[[], KnownAnswer]


@dataclass
class Library:
    """A loaded, checked library: ``batch(k, x, p, out0, out1)`` (C addresses; ``out1`` None
    for a kernel of one output) evaluates ``k`` rows and returns nonzero on failure."""

    path: Path
    handle: ctypes.CDLL
    batch: Any  # the ctypes entry point limb_mpc_batch


# ------------------------------------------------------------------------- the environment
def compiler_command() -> list[str] | None:
    """The C compiler as a command, its first word resolved to a path: ``$CC`` (shell words;
    a name that is not found is an error, never replaced by another compiler), else ``cc``,
    ``gcc`` or ``clang`` on the PATH, else None."""
    text = os.environ.get("CC", "").strip()
    if text:
        try:
            words = shlex.split(text)
        except ValueError as error:
            raise KernelEnvironmentError(f"CC: must be a C compiler command ({error}), "
                                         f"got {text!r}") from None
        path = shutil.which(words[0]) if words else None
        if path is None:
            raise KernelEnvironmentError(f"CC: must be a C compiler on the PATH or the path of "
                                         f"one (no executable {words[0]!r}), got {text!r}")
        return [path, *words[1:]]
    for name in ("cc", "gcc", "clang"):
        path = shutil.which(name)
        if path:
            return [path]
    return None


def compiler_available() -> str | None:
    """The path of the C compiler :func:`compiler_command` names, or None (also for a bad
    ``CC``)."""
    try:
        command = compiler_command()
    except KernelEnvironmentError:
        return None
    return command[0] if command else None


def compile_timeout() -> float:
    """``LIMB_MPC_COMPILE_TIMEOUT`` (s), the longest one compiler run may take."""
    text = os.environ.get("LIMB_MPC_COMPILE_TIMEOUT", "").strip()
    if not text:
        return DEFAULT_COMPILE_TIMEOUT_S
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise KernelEnvironmentError(f"LIMB_MPC_COMPILE_TIMEOUT: must be a number of seconds "
                                     f"> 0, got {text!r}")
    return value


def check_build_environment(use_cache: bool = True) -> None:
    """Check ``CC`` and ``LIMB_MPC_COMPILE_TIMEOUT`` before a run starts (a
    :class:`KernelEnvironmentError` naming the variable for a bad value); with ``use_cache``,
    replace an unusable cache folder by a private one for this process and those it starts
    (one notice)."""
    compiler_command()
    compile_timeout()
    if use_cache:
        # Replaced here, once, by a private folder the run's worker processes inherit, rather
        # than by one of their own in each.
        folder = _cache_folder()
        if _PRIVATE and folder == _PRIVATE[0]:
            os.environ["LIMB_MPC_CACHE"] = str(folder)
            _FOLDERS[str(folder)] = folder


_NOTICES: set[str] = set()


def notice(message: str) -> None:
    """One :class:`KernelWarning` per distinct message and process, shown on one line (as
    ``limb-mpc kernels:0: KernelWarning: ...``, with no source line after it)."""
    if message not in _NOTICES:
        _NOTICES.add(message)
        warnings.warn_explicit(message, KernelWarning, "limb-mpc kernels", 0,
                               module=__name__)


_BROKEN_COMPILERS: dict[str, str] = {}  # command -> why it gives no usable library
_IDENTITIES: dict[str, str] = {}


def compiler_problem(probe: bool = False) -> str | None:
    """Why no kernel can be compiled here, or None. ``probe``: also build an empty library."""
    try:
        command = compiler_command()
    except KernelEnvironmentError as error:
        return str(error)
    if command is None:
        return "no C compiler found (set CC)"
    if _casadi_version() is None:
        return "casadi is not installed"
    key = " ".join(command)
    if key not in _BROKEN_COMPILERS:
        try:
            _compiler_identity(command)
            if probe:
                with tempfile.TemporaryDirectory(prefix="limb-mpc-probe-") as build:
                    source = Path(build) / "probe.c"
                    source.write_text("int limb_mpc_probe(void) { return 0; }\n")
                    _compile(command, source, Path(build) / "probe.so", Path(build))
        except KernelUnavailable as failure:
            _BROKEN_COMPILERS[key] = str(failure)
    return _BROKEN_COMPILERS.get(key)


def _compiler_identity(command: list[str]) -> str:
    """The resolved path, the command and its ``--version`` text: part of every cache key."""
    key = " ".join(command)
    if key not in _IDENTITIES:
        timeout = compile_timeout()
        process = subprocess.Popen([*command, "--version"], stdin=subprocess.DEVNULL,
                                   stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                   start_new_session=True)
        try:
            output, _ = process.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            kernel_child.kill_group(process)
            raise KernelUnavailable(f"the C compiler {key} took more than {timeout:g} s to say "
                                    f"its version (LIMB_MPC_COMPILE_TIMEOUT)") from None
        except BaseException:
            kernel_child.kill_group(process)
            raise
        if process.returncode:
            raise KernelUnavailable(f"the C compiler {key} does not work ('--version' exits "
                                    f"{process.returncode})")
        _IDENTITIES[key] = "\n".join([os.path.realpath(command[0]), key,
                                      output.decode(errors="replace")])
    return _IDENTITIES[key]


def _child(arguments: list[str], request: str | None, timeout: float):
    """Run ``kernel_child.py`` (see there) in a session of its own; stopped with this process
    (a stop signal here sends it SIGTERM, on which it kills what it started)."""
    process = subprocess.Popen(
        [sys.executable, "-I", str(_CHILD), *arguments], stdin=subprocess.PIPE,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True, text=True)
    try:
        output, errors = process.communicate(request, timeout=timeout)
    except BaseException:  # a timeout, or a stop of this process: the child cleans up
        process.terminate()
        try:
            process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            kernel_child.kill_group(process)
        raise
    return process.returncode, output, errors


def _last_line(text: str) -> str:
    lines = [line.strip() for line in (text or "").splitlines() if line.strip()]
    return lines[-1] if lines else ""


def _compile(command: list[str], source: Path, library: Path, build: Path) -> None:
    """Compile ``source`` into ``library`` in the build folder ``build``, bounded in time."""
    timeout = compile_timeout()
    words = [command[0], *_COMPILE_FLAGS, *command[1:], "-o", str(library), str(source), "-lm"]
    try:
        code, _, errors = _child(["run", repr(timeout), str(os.getpid()), str(build), "--",
                                  *words], None, timeout + 30)
    except subprocess.TimeoutExpired:
        raise KernelUnavailable(f"the C compiler {' '.join(command)} took more than "
                                f"{timeout:g} s (LIMB_MPC_COMPILE_TIMEOUT)") from None
    if code == 124:
        raise KernelUnavailable(f"the C compiler {' '.join(command)} took more than "
                                f"{timeout:g} s (LIMB_MPC_COMPILE_TIMEOUT)")
    if code:
        raise KernelUnavailable(f"the C compiler {' '.join(command)} failed (exit {code}"
                                f"{': ' + _last_line(errors) if _last_line(errors) else ''})")
    if not library.is_file():
        raise KernelUnavailable(f"the C compiler {' '.join(command)} exited 0 but wrote no "
                                f"library")


# ------------------------------------------------------------------------- the cache folder
def kernel_cache_folder() -> Path:
    """Where compiled kernels are kept (see the module docstring)."""
    if os.environ.get("LIMB_MPC_CACHE"):
        return Path(os.environ["LIMB_MPC_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "limb-mpc"


_FOLDERS: dict[str, Path] = {}  # the configured folder -> the folder used
_PRIVATE: list[Path] = []


def _private_cache() -> Path:
    """A temporary cache of this process's own, removed when it exits."""
    if not _PRIVATE:
        folder = Path(tempfile.mkdtemp(prefix="limb-mpc-kernels-"))
        owner = os.getpid()

        def remove():
            if os.getpid() == owner:
                shutil.rmtree(folder, ignore_errors=True)

        atexit.register(remove)
        _PRIVATE.append(folder)
    return _PRIVATE[0]


def _cache_folder() -> Path:
    """The configured cache folder if it can hold libraries, else a private temporary one (with
    one notice): read-only, a file, a dangling symlink, a symlink loop, a path under a file."""
    configured = kernel_cache_folder()
    if str(configured) not in _FOLDERS:
        try:
            configured.mkdir(parents=True, exist_ok=True)
            if not configured.is_dir():
                raise NotADirectoryError(f"not a folder: {configured}")
            descriptor, probe = tempfile.mkstemp(dir=configured, prefix=".probe-")
            os.close(descriptor)
            os.unlink(probe)
            _FOLDERS[str(configured)] = configured
        except (OSError, RuntimeError) as error:  # RuntimeError: pathlib's symlink loop
            notice(f"the kernel cache {configured} cannot be used "
                   f"({type(error).__name__}: {error}); using a private temporary cache")
            _FOLDERS[str(configured)] = _private_cache()
    return _FOLDERS[str(configured)]


# ------------------------------------------------------------------------- the key
_LOADED: dict[str, Library] = {}  # cache folder and key -> the library this process loaded
_OPENED: set[str] = set()  # the paths this process has opened libraries from
_SOURCE_DIGESTS: dict[tuple[str, ...], bytes] = {}


def _sources_digest(paths: tuple[Path, ...]) -> bytes:
    """The SHA-256 of the files ``paths``, in order, read once per process."""
    names = tuple(str(path) for path in paths)
    if names not in _SOURCE_DIGESTS:
        digest = hashlib.sha256()
        for path in paths:
            digest.update(Path(path).read_bytes())
        _SOURCE_DIGESTS[names] = digest.digest()
    return _SOURCE_DIGESTS[names]


def _casadi_version() -> str | None:
    """CasADi's version, or None if it is not installed. Read from the installed metadata, so
    that a run whose libraries are all cached never imports CasADi, whose import costs a run's
    start more than loading every library (docs/formulation.md, "The compiled kernels"): it is
    needed only to generate a kernel's code."""
    try:
        return importlib.metadata.version("casadi")
    except importlib.metadata.PackageNotFoundError:
        pass
    try:  # installed without metadata
        import casadi
    except ImportError:
        return None
    return casadi.__version__


def _cache_key(recipe: KernelRecipe, command: list[str]) -> str:
    digest = hashlib.sha256()
    digest.update(repr((recipe.kind, recipe.joints, recipe.input_size, recipe.parameter_size,
                        recipe.output_sizes)).encode())
    for part in recipe.key_parts:
        digest.update(part)
    digest.update(_sources_digest(tuple(recipe.sources) + BUILD_SOURCES))
    digest.update(f"casadi {_casadi_version()} numpy {np.__version__}".encode())
    digest.update(_compiler_identity(command).encode())
    digest.update(" ".join(_COMPILE_FLAGS).encode())
    return digest.hexdigest()


def _signature(recipe: KernelRecipe, key: str) -> str:
    sizes = ",".join(str(size) for size in recipe.output_sizes)
    return (f"limb_mpc {recipe.kind} n={recipe.joints} in={recipe.input_size} "
            f"p={recipe.parameter_size} out={sizes} key={key}")


def _library_name(recipe: KernelRecipe, key: str) -> str:
    return f"{recipe.kind}_{recipe.joints}j_{key[:24]}.so"


def _checksum_path(path: Path) -> Path:
    return path.with_name(path.name + ".sha256")


# ------------------------------------------------------------------------- loading
def load_library(recipe: KernelRecipe) -> Library:
    """The checked library of ``recipe``: loaded once per process, from the cache, or built;
    a :class:`KernelUnavailable` says why there is none (no working compiler, no CasADi, a
    compiler that fails, hangs or builds a library that fails its known-answer test)."""
    reason = compiler_problem()
    if reason is not None:
        raise KernelUnavailable(reason)
    command = compiler_command()
    if command is None:  # compiler_problem says so first
        raise KernelUnavailable("no C compiler found (set CC)")
    key = _cache_key(recipe, command)
    loaded = f"{kernel_cache_folder()} {key}"
    library = _LOADED.get(loaded) or _cached_or_built(recipe, key, command)
    _LOADED[loaded] = library
    return library


def _cached_or_built(recipe: KernelRecipe, key: str, command: list[str]) -> Library:
    folder = _cache_folder()
    path = folder / _library_name(recipe, key)
    if os.path.lexists(path):
        try:
            return _load_cached(recipe, key, path)
        except KernelUnavailable as failure:
            if not _remove_entry(path):
                notice(f"the cached kernel {path} {failure} and cannot be removed; building "
                       f"it in a private temporary cache")
                folder = _private_cache()
                path = folder / path.name
            else:
                notice(f"the cached kernel {path} {failure}: removed and built again")
    return _build(recipe, key, command, folder, path)


def _remove_entry(path: Path) -> bool:
    """Remove what sits at a library's name (a file, a link, an empty folder) and its checksum."""
    for each in (path, _checksum_path(path)):
        try:
            if each.is_dir() and not each.is_symlink():
                each.rmdir()
            elif os.path.lexists(each):
                each.unlink()
        except OSError:
            if each == path:
                return False
    return True


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _load_cached(recipe: KernelRecipe, key: str, path: Path) -> Library:
    """A cached library, loaded only when its bytes are those checked when it was built, else
    checked in a child process first; a :class:`KernelUnavailable` says what is wrong with it."""
    if path.is_symlink() or not path.is_file():
        raise KernelUnavailable("is not a regular file")
    try:
        checksum = _sha256(path)
        recorded = _checksum_path(path).read_text().split()[0] \
            if _checksum_path(path).is_file() else ""
    except (OSError, IndexError) as error:
        raise KernelUnavailable(f"cannot be read ({error})") from None
    if checksum != recorded:
        _check_in_child(recipe, key, path)
        _write_checksum(path, checksum)
    library = _load(recipe, key, path)
    try:
        os.utime(path)  # its last use, for the trim
    except OSError:
        pass
    return library


def _write_checksum(path: Path, checksum: str) -> None:
    partial = path.with_name(f".{path.name}.{os.getpid()}.sha256")
    try:
        partial.write_text(f"{checksum}  {path.name}\n")
        os.replace(partial, _checksum_path(path))
    except OSError:  # a read-only cache still serves what it holds, checked in a child
        with contextlib.suppress(OSError):
            partial.unlink()


def _known_answer(recipe: KernelRecipe) -> KnownAnswer:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return recipe.known_answer()


def _agrees(outputs, expected) -> str:
    """Why ``outputs`` differ from the known answer's ``expected``, or ""."""
    for index, (ours, reference) in enumerate(zip(outputs, expected)):
        ours, reference = np.asarray(ours, float), np.asarray(reference, float)
        if ours.shape != reference.shape:
            return f"output {index} has {ours.size} entries, not {reference.size}"
        scale = 1.0 + np.max(np.abs(reference), initial=0.0)
        error = np.max(np.abs(ours - reference), initial=0.0)
        if not error <= 1e-8 * scale:  # NaN fails too
            return f"output {index} is {error:.3g} off the numpy recursion"
    return ""


def _check_in_child(recipe: KernelRecipe, key: str, path: Path) -> None:
    """Load ``path`` in a child process and compare its answer on the known answer's input with
    the known outputs; a :class:`KernelUnavailable` says how it failed."""
    answer = _known_answer(recipe)
    sizes = list(recipe.output_sizes) + [0] * (2 - len(recipe.output_sizes))
    request = json.dumps({"library": str(path), "signature": _signature(recipe, key),
                          "input": np.asarray(answer.input, float).tolist(),
                          "parameters": np.asarray(answer.parameters, float).tolist(),
                          "sizes": sizes})
    try:
        code, output, errors = _child(["check", str(os.getpid())], request, 60.0)
    except subprocess.TimeoutExpired:
        raise KernelUnavailable("hangs when loaded") from None
    if code < 0:
        raise KernelUnavailable(f"crashes the process that loads it "
                                f"({signal.Signals(-code).name})")
    if code:
        raise KernelUnavailable(_last_line(errors) or f"fails its check (exit {code})")
    try:
        outputs = json.loads(output)
    except ValueError:
        raise KernelUnavailable("gives no answer when loaded") from None
    difference = _agrees(outputs[:len(answer.outputs)], answer.outputs)
    if difference:
        raise KernelUnavailable(f"fails its known-answer test ({difference})")


def _evaluate_once(recipe: KernelRecipe, batch, answer: KnownAnswer) -> list[np.ndarray]:
    """The library's outputs at the known answer's input, one row."""
    x = np.array(answer.input, dtype=float).reshape(1, recipe.input_size)
    p = np.zeros(max(1, recipe.parameter_size))
    p[:recipe.parameter_size] = answer.parameters
    outputs = [np.empty(size) for size in recipe.output_sizes]
    addresses = [x.ctypes.data, p.ctypes.data] + [output.ctypes.data for output in outputs]
    if batch(1, *(addresses + [None] * (4 - len(addresses)))):
        raise KernelUnavailable("its entry point reported a failure")
    return outputs


def _load(recipe: KernelRecipe, key: str, path: Path) -> Library:
    """Load a checked library into this process and check its signature and answer again."""
    where = path
    if str(path) in _OPENED:
        # The dynamic loader returns what it once loaded from a path without reading the file
        # again: a library rebuilt at a path this process has opened is opened under a new name.
        where = Path(tempfile.mkdtemp(dir=_private_cache())) / path.name
        shutil.copyfile(path, where)
    _OPENED.add(str(where))
    try:
        handle = ctypes.CDLL(str(where))
        signature, batch = handle.limb_mpc_signature, handle.limb_mpc_batch
    except (OSError, AttributeError) as error:
        raise KernelUnavailable(f"does not load ({error})") from None
    signature.restype, signature.argtypes = ctypes.c_char_p, []
    if (signature() or b"").decode(errors="replace") != _signature(recipe, key):
        raise KernelUnavailable("is another kernel (its signature differs)")
    batch.restype = ctypes.c_int
    batch.argtypes = [ctypes.c_int] + [ctypes.c_void_p] * 4
    answer = _known_answer(recipe)
    difference = _agrees(_evaluate_once(recipe, batch, answer), answer.outputs)
    if difference:
        raise KernelUnavailable(f"fails its known-answer test ({difference})")
    return Library(path, handle, batch)


# ------------------------------------------------------------------------- building
# The batch driver: evaluate the generated function at k rows of its input x with the shared
# parameters p, each output at its own stride; and the signature the loader checks. Generic glue,
# the same for every kernel.
_BATCH_DRIVER = """
const char* limb_mpc_signature(void) {{ return "{signature}"; }}

int limb_mpc_batch(int k, const casadi_real* x, const casadi_real* p, casadi_real* out0,
                   casadi_real* out1) {{
  casadi_int sz_arg, sz_res, sz_iw, sz_w;
  limb_mpc_kernel_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  const casadi_real* arg[sz_arg > 2 ? sz_arg : 2];
  casadi_real* res[sz_res > 2 ? sz_res : 2];
  casadi_int iw[sz_iw > 0 ? sz_iw : 1];
  casadi_real w[sz_w > 0 ? sz_w : 1];
  for (int y = 0; y < k; ++y) {{
    arg[0] = x + (long)y * {input_size};
    arg[1] = p;
    res[0] = out0 + (long)y * {size0};
    res[1] = out1 ? out1 + (long)y * {size1} : 0;
    if (limb_mpc_kernel(arg, res, iw, w, 0)) return 1;
  }}
  return 0;
}}
"""


def _source(recipe: KernelRecipe, key: str) -> str:
    """The library's C source: the recipe's function, named ``limb_mpc_kernel``, as CasADi
    generates it, and the batch driver."""
    import casadi

    function = recipe.function()
    generator = casadi.CodeGenerator("limb_mpc_kernel.c", {"with_header": False})
    generator.add(function)
    sizes = list(recipe.output_sizes) + [0]
    return generator.dump() + _BATCH_DRIVER.format(
        signature=_signature(recipe, key), input_size=recipe.input_size, size0=sizes[0],
        size1=sizes[1])


def _build(recipe: KernelRecipe, key: str, command: list[str], folder: Path,
           path: Path) -> Library:
    """Generate, compile and check a library in a build folder, then rename it into place."""
    broken = _BROKEN_COMPILERS.get(" ".join(command))
    if broken:
        raise KernelUnavailable(broken)
    source = _source(recipe, key)
    try:
        build = Path(tempfile.mkdtemp(dir=folder, prefix=".build-"))
    except OSError as error:
        notice(f"the kernel cache {folder} cannot hold a build ({error}); using a private "
               f"temporary cache")
        folder = _private_cache()
        path = folder / path.name
        build = Path(tempfile.mkdtemp(dir=folder, prefix=".build-"))
    try:
        source_path, built = build / "kernel.c", build / "kernel.so"
        source_path.write_text(source)
        # A compiler that fails, hangs or writes a wrong library fails every kernel alike.
        try:
            _compile(command, source_path, built, build)
        except KernelUnavailable as failure:
            _BROKEN_COMPILERS[" ".join(command)] = str(failure)
            raise
        try:
            _check_in_child(recipe, key, built)
        except KernelUnavailable as failure:
            reason = f"the library the C compiler {' '.join(command)} built {failure}"
            _BROKEN_COMPILERS[" ".join(command)] = reason
            raise KernelUnavailable(reason) from None
        checksum = _sha256(built)
        try:
            os.replace(built, path)  # atomic: a concurrent build leaves one whole library
        except OSError as error:
            notice(f"the kernel cache {folder} cannot take {path.name} ({error}); using a "
                   f"private temporary cache")
            path = _private_cache() / path.name
            shutil.copyfile(built, path)
        _write_checksum(path, checksum)
    finally:
        shutil.rmtree(build, ignore_errors=True)
    trim_cache(folder, keep=path)
    return _load(recipe, key, path)


def trim_cache(folder: Path, keep: Path | None = None, limit: int | None = None) -> list[Path]:
    """Bound the cache: remove the least recently used libraries (and their checksums) while the
    libraries take more than ``limit`` bytes (:data:`CACHE_LIMIT_BYTES`), never ``keep``, and
    build folders older than an hour. Returns the libraries removed."""
    limit = CACHE_LIMIT_BYTES if limit is None else limit
    removed = []
    try:
        entries = list(Path(folder).iterdir())
    except OSError:
        return removed
    now = time.time()
    libraries = []
    for entry in entries:
        try:
            status = entry.lstat()
        except OSError:
            continue
        if entry.name.startswith(".build-") and now - status.st_mtime > _STALE_BUILD_S:
            shutil.rmtree(entry, ignore_errors=True)
        elif entry.suffix == ".so" and entry.is_file() and not entry.is_symlink():
            libraries.append((status.st_mtime, status.st_size, entry))
    total = sum(size for _, size, _ in libraries)
    for _, size, entry in sorted(libraries, key=lambda item: item[0]):
        if total <= limit:
            break
        if keep is not None and entry == keep:
            continue
        with contextlib.suppress(OSError):
            entry.unlink()
            total -= size
            removed.append(entry)
        with contextlib.suppress(OSError):
            _checksum_path(entry).unlink()
    return removed
