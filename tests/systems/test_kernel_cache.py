"""Specification of the compiled-kernel cache under hostile conditions
(systems.codegen.kernel_build, driven through the evaluators of systems.codegen.kernels): a damaged, truncated, foreign or wrong-kind
library is found without loading it into the run, removed and rebuilt once; a compiler that
hangs, lies or is stopped leaves nothing behind and the run goes on in numpy with one notice; a
cache folder that cannot be used is replaced by a private one; the environment is checked before
a run; the cache stays bounded; the key changes with every file the generated code depends on,
and the build side imports nothing of the evaluators. Every compiled answer is checked against
the numpy recursion."""

import ast
import dataclasses
import os
import shutil
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from limb_mpc import cli
from limb_mpc.systems.body.arm_parameters import ArmParameters
from limb_mpc.systems.codegen import kernel_build, kernels

pytestmark = [pytest.mark.slow, pytest.mark.kernel_cache,
              pytest.mark.skipif(kernel_build.compiler_available() is None,
                                 reason="the compiled backend needs a C compiler")]

LIMB = ArmParameters.upper_limb_50th()
POINT = (-0.1, 0.02, 0.0)


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """A fresh cache folder and a fresh process state (nothing loaded, no notice given)."""
    folder = tmp_path / "cache"
    monkeypatch.setenv("LIMB_MPC_CACHE", str(folder))
    for name in ("LIMB_MPC_KERNEL", "CC", "LIMB_MPC_COMPILE_TIMEOUT"):
        monkeypatch.delenv(name, raising=False)
    reset(monkeypatch)
    return folder


def reset(monkeypatch):
    """Forget what this process loaded and noticed, as a new process would."""
    for name, value in (("_NOTICES", set()), ("_BROKEN_COMPILERS", {}), ("_IDENTITIES", {}),
                        ("_LOADED", {}), ("_FOLDERS", {}), ("_PRIVATE", [])):
        monkeypatch.setattr(kernel_build, name, value)


def residual(backend=None):
    return kernels.ResidualEvaluator(LIMB, (1,), (POINT,), backend)


def assert_right(evaluator):
    """The evaluator's residual and Jacobian equal the numpy recursion's."""
    row = np.random.default_rng(3).normal(size=(2, evaluator.width))
    reference = kernels.ResidualEvaluator(LIMB, evaluator.links, evaluator.points, "numpy")
    for ours, theirs in zip(evaluator.evaluate(row), reference.evaluate(row)):
        np.testing.assert_allclose(ours, theirs, rtol=1e-10, atol=1e-10)


def replace_file(path: Path, content: bytes) -> None:
    """Write ``content`` at ``path`` as a new file (a library this process has mapped must never
    change under it)."""
    partial = path.with_name(path.name + ".new")
    partial.write_bytes(content)
    os.replace(partial, path)


def built_library(monkeypatch) -> Path:
    """A good residual library in a copy of the cache, and a fresh process state: the copy's
    paths are new to the dynamic loader, as in a new process (it returns a library it has
    loaded from a path again without reading the file)."""
    path = residual("compiled")._library.path
    copy = path.parent.with_name(path.parent.name + "-copy")
    shutil.copytree(path.parent, copy)
    monkeypatch.setenv("LIMB_MPC_CACHE", str(copy))
    reset(monkeypatch)
    return copy / path.name


def other_architecture_elf() -> bytes:
    """An ELF shared object header for aarch64 (e_machine 183), padded: not loadable here."""
    ident = b"\x7fELF" + bytes([2, 1, 1, 0]) + bytes(8)
    header = ident + struct.pack("<HHIQQQIHHHHHH", 3, 183, 1, 0, 64, 0, 0, 64, 56, 0, 64, 0, 0)
    return header + bytes(4096)


def foreign_library() -> bytes:
    for candidate in ("/lib/x86_64-linux-gnu/libz.so.1", "/usr/lib/x86_64-linux-gnu/libz.so.1",
                      "/lib/x86_64-linux-gnu/libm.so.6", "/lib64/libm.so.6"):
        if Path(candidate).is_file():
            return Path(candidate).read_bytes()
    pytest.skip("no system shared library found to copy")


DAMAGES = {
    "zero_bytes": lambda good: b"",
    "truncated": lambda good: good[:len(good) // 2],
    "truncated_to_its_headers": lambda good: good[:2048],
    "garbage": lambda good: bytes(np.random.default_rng(5).integers(0, 256, len(good),
                                                                     dtype=np.uint8)),
    "other_architecture": lambda good: other_architecture_elf(),
    "foreign_library": lambda good: foreign_library(),
}


@pytest.mark.parametrize("damage", DAMAGES)
def test_a_damaged_cached_library_is_rebuilt_with_one_notice(cache, monkeypatch, damage):
    path = built_library(monkeypatch)
    replace_file(path, DAMAGES[damage](path.read_bytes()))
    with pytest.warns(kernel_build.KernelWarning, match="removed and built again") as notices:
        evaluator = residual()
    assert len(notices) == 1 and path.name in str(notices[0].message)
    assert evaluator.backend == "compiled"
    assert_right(evaluator)
    assert kernel_build._sha256(path) == \
        kernel_build._checksum_path(path).read_text().split()[0]


@pytest.mark.parametrize("with_checksum", [False, True])
def test_another_kernels_library_under_a_kernels_name_is_refused_and_rebuilt(
        cache, monkeypatch, with_checksum):
    """A forward-dynamics library put where the residual's should be, with or without its own
    checksum beside it (which sends it to the in-process load, where the signature refuses it)."""
    path = built_library(monkeypatch)
    other = kernels.ForwardDynamicsEvaluator(LIMB, "compiled")._library.path
    reset(monkeypatch)
    replace_file(path, other.read_bytes())
    if with_checksum:
        replace_file(kernel_build._checksum_path(path),
                     kernel_build._checksum_path(other).read_bytes()
                     .replace(other.name.encode(), path.name.encode()))
    with pytest.warns(kernel_build.KernelWarning, match="another kernel"):
        evaluator = residual()
    assert evaluator.backend == "compiled"
    assert_right(evaluator)


def test_a_library_with_the_right_signature_and_wrong_answers_fails_the_known_answer_test(
        cache, monkeypatch):
    good = built_library(monkeypatch)
    evaluator = kernels.ResidualEvaluator(LIMB, (1,), (POINT,), "numpy")
    recipe = evaluator.recipe()
    key = kernel_build._cache_key(recipe, kernel_build.compiler_command())
    head, tail = kernel_build._source(recipe, key).rsplit("return 0;", 1)  # the batch driver's
    source = head + "out0[0] += 1.0; return 0;" + tail
    build = good.parent.parent / "lying"
    build.mkdir()
    (build / "k.c").write_text(source)
    subprocess.run(["cc", "-O1", "-shared", "-fPIC", "-std=c99", "-o", str(build / "k.so"),
                    str(build / "k.c"), "-lm"], check=True)
    replace_file(good, (build / "k.so").read_bytes())
    with pytest.warns(kernel_build.KernelWarning, match="known-answer test"):
        healed = residual()
    assert_right(healed)


def fake_compiler(folder: Path, body: str) -> Path:
    """A ``CC`` that answers ``--version`` and then runs ``body`` (sh)."""
    script = folder / "fake-cc"
    script.write_text("#!/bin/sh\nif [ \"$1\" = --version ]; then echo fake-cc 1.0; exit 0; fi\n"
                      + body + "\n")
    script.chmod(0o755)
    return script


def processes_with(marker: str, program: str = "") -> list[int]:
    """The live processes whose command line holds ``marker`` (and ``program``)."""
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                command = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
                if marker in command and program in command:
                    status = (entry / "stat").read_text().rsplit(")", 1)[1].split()[0]
                    if status != "Z":
                        found.append(int(entry.name))
            except OSError:
                continue
    return found


def build_folders(cache: Path) -> list[Path]:
    return [p for p in cache.iterdir() if p.name.startswith(".build-")] if cache.is_dir() else []


def test_a_hanging_compiler_is_killed_at_the_timeout_and_the_run_goes_on_in_numpy(
        cache, tmp_path, monkeypatch):
    marker = "3047.25"  # a sleep's argument no other process has
    runs = tmp_path / "compiler-runs"
    monkeypatch.setenv("CC", str(fake_compiler(
        tmp_path, f'echo run >> "{runs}"; sleep {marker} & sleep {marker}')))
    monkeypatch.setenv("LIMB_MPC_COMPILE_TIMEOUT", "1")
    with pytest.warns(kernel_build.KernelWarning, match="took more than 1 s") as notices:
        evaluators = kernels.compile_for(LIMB, [(1, POINT)], modelled=[(1, POINT)])
    assert runs.read_text().split() == ["run"]  # one timeout: the compiler is not tried again
    assert len(notices) == 1
    assert evaluators.residual.backend == evaluators.forward_dynamics.backend == "numpy"
    assert_right(evaluators.residual)
    assert processes_with(marker) == []
    assert build_folders(cache) == []
    assert not list(cache.glob("*.so"))


def test_a_lying_compiler_never_puts_its_library_in_the_cache(cache, tmp_path, monkeypatch):
    """Exit 0 and a broken library: refused by the known-answer test, the run goes on in numpy;
    the next process with a good compiler builds a good library."""
    body = 'while [ $# -gt 0 ]; do if [ "$1" = -o ]; then printf "\\177ELFbroken" > "$2"; fi; ' \
           'shift; done; exit 0'
    monkeypatch.setenv("CC", str(fake_compiler(tmp_path, body)))
    with pytest.warns(kernel_build.KernelWarning, match="built .*numpy") as notices:
        evaluator = residual()
    assert len(notices) == 1
    assert evaluator.backend == "numpy"
    assert not list(cache.glob("*.so")) and build_folders(cache) == []
    monkeypatch.delenv("CC")
    reset(monkeypatch)
    healed = residual("compiled")
    assert_right(healed)


def test_a_failing_compiler_gives_numpy_with_one_notice_naming_it(cache, tmp_path, monkeypatch):
    monkeypatch.setenv("CC", str(fake_compiler(tmp_path, "echo 'fatal: no' >&2; exit 1")))
    with pytest.warns(kernel_build.KernelWarning, match="fake-cc failed .*fatal: no") as notices:
        evaluators = kernels.compile_for(LIMB, [(1, POINT)], modelled=[(1, POINT)],
                                         observer=True)
    assert len(notices) == 1
    assert evaluators.momentum.backend == "numpy"


def cache_problems(tmp_path: Path) -> dict:
    plain = tmp_path / "plain-file"
    plain.write_text("not a folder")
    dangling = tmp_path / "dangling"
    dangling.symlink_to(tmp_path / "nowhere" / "at-all")
    loop = tmp_path / "loop"
    loop.symlink_to(loop)
    return {"a_file": plain, "under_a_file": plain / "cache", "dangling_symlink": dangling,
            "symlink_loop": loop, "under_a_symlink_loop": loop / "cache"}


@pytest.mark.parametrize("problem", ["a_file", "under_a_file", "dangling_symlink",
                                     "symlink_loop", "under_a_symlink_loop"])
def test_a_cache_folder_that_cannot_be_used_gives_a_private_cache_with_one_notice(
        cache, tmp_path, monkeypatch, problem):
    """A path under a regular file is unwritable even for root: the read-only cache too."""
    folder = cache_problems(tmp_path)[problem]
    monkeypatch.setenv("LIMB_MPC_CACHE", str(folder))
    with pytest.warns(kernel_build.KernelWarning, match="private temporary cache") as notices:
        evaluators = kernels.compile_for(LIMB, [(1, POINT)], modelled=[(1, POINT)])
    assert len(notices) == 1 and str(folder) in str(notices[0].message)
    assert evaluators.residual.backend == "compiled"
    assert_right(evaluators.residual)
    private = kernel_build._PRIVATE[0]
    assert evaluators.residual._library.path.parent == private


def test_an_empty_folder_where_a_library_should_be_is_replaced(cache, monkeypatch):
    path = built_library(monkeypatch)
    path.unlink()
    path.mkdir()
    with pytest.warns(kernel_build.KernelWarning, match="not a regular file"):
        evaluator = residual()
    assert path.is_file() and evaluator.backend == "compiled"
    assert_right(evaluator)


def test_a_full_folder_where_a_library_should_be_gives_a_private_cache(cache, monkeypatch):
    path = built_library(monkeypatch)
    path.unlink()
    path.mkdir()
    (path / "something").write_text("a user's file")
    with pytest.warns(kernel_build.KernelWarning, match="cannot be removed"):
        evaluator = residual()
    assert (path / "something").read_text() == "a user's file"
    assert evaluator._library.path.parent == kernel_build._PRIVATE[0]
    assert_right(evaluator)


STOPPED_BUILD = """
import sys
from limb_mpc.systems.codegen import kernels
from limb_mpc.systems.body.arm_parameters import ArmParameters
from limb_mpc.diagrams.stopping import stop_signals_raise
with stop_signals_raise():
    try:
        kernels.ResidualEvaluator(ArmParameters.upper_limb_50th(), (1,), ((-0.1, 0.0, 0.0),))
    except KeyboardInterrupt:
        sys.exit(130)
"""


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM, signal.SIGKILL])
def test_a_stop_during_a_compile_leaves_no_compiler_and_no_temporary_file(
        cache, tmp_path, monkeypatch, signum):
    """SIGINT and SIGTERM as the command line handles them; SIGKILL as a pool worker dies (the
    compiler's supervisor follows its parent)."""
    marker = f"4099.{int(signum)}"
    scratch = tmp_path / "tmpdir"
    scratch.mkdir()
    monkeypatch.setenv("TMPDIR", str(scratch))
    # The compiler writes a temporary file where TMPDIR says, then works for a long while.
    body = f'touch "$TMPDIR/cc-temporary.s"; sleep {marker} & sleep {marker}'
    monkeypatch.setenv("CC", str(fake_compiler(tmp_path, body)))
    process = subprocess.Popen([sys.executable, "-c", STOPPED_BUILD], start_new_session=True,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while len(processes_with(marker)) < 2:
        assert process.poll() is None and time.monotonic() < deadline, process.stderr.read()
        time.sleep(0.1)
    assert build_folders(cache)
    process.send_signal(signum)
    process.wait(timeout=60)
    deadline = time.monotonic() + 20
    while (processes_with(marker) or build_folders(cache)) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert processes_with(marker) == []
    assert build_folders(cache) == []
    assert list(scratch.iterdir()) == []
    assert not list(cache.glob("*.so"))


@pytest.mark.parametrize("variable, value", [
    ("LIMB_MPC_KERNEL", "bogus"), ("CC", "/nonexistent/cc"), ("CC", "no-such-compiler-here"),
    ("CC", "gcc 'unclosed"), ("LIMB_MPC_COMPILE_TIMEOUT", "soon"),
    ("LIMB_MPC_COMPILE_TIMEOUT", "0")])
@pytest.mark.parametrize("command", ["run", "sweep"])
def test_a_bad_environment_variable_is_exit_2_naming_it_before_anything_runs(
        cache, tmp_path, monkeypatch, capsys, variable, value, command):
    monkeypatch.setenv(variable, value)
    out = tmp_path / "out"
    arguments = (["run", "case1", "--out", str(out)] if command == "run"
                 else ["sweep", "push_magnitude", "--out", str(out)])
    assert cli.main(arguments) == 2
    error = capsys.readouterr().err.strip().splitlines()
    assert len(error) == 1 and error[0].startswith(f"error: {variable}: ")
    assert repr(value) in error[0]
    assert not out.exists()


def test_limb_mpc_kernel_compiled_without_a_working_compiler_is_exit_2(cache, monkeypatch,
                                                                       capsys, tmp_path):
    monkeypatch.setenv("LIMB_MPC_KERNEL", "compiled")
    monkeypatch.setenv("CC", "false")
    assert cli.main(["run", "case1", "--out", str(tmp_path / "out")]) == 2
    assert "error: LIMB_MPC_KERNEL: compiled needs a working C compiler" in capsys.readouterr().err


def test_a_compiler_with_flags_is_honoured_and_keyed_apart(cache, monkeypatch):
    plain = residual("compiled")._library.path
    monkeypatch.setenv("CC", "gcc -O0")
    reset(monkeypatch)
    assert kernel_build.compiler_command() == [shutil.which("gcc"), "-O0"]
    unoptimised = residual("compiled")
    assert unoptimised._library.path != plain
    assert_right(unoptimised)


def test_limb_mpc_kernel_numpy_overrides_a_scenarios_compiled_residual(cache, monkeypatch):
    from limb_mpc.diagrams.simulation import build_diagram
    from limb_mpc.scenarios.closed_loop import ClosedLoop
    from limb_mpc.systems.control.mpc import MpcSettings
    from limb_mpc.systems.plant.disturbances import Disturbance

    monkeypatch.setenv("LIMB_MPC_KERNEL", "numpy")
    push = Disturbance(kind="measured", magnitude=4.0, direction_deg=90.0, link=1,
                       distance=0.2, start=0.1, end=0.4)
    handles = build_diagram(ClosedLoop.of(
        LIMB, np.zeros(3), np.zeros(3), np.zeros(3), disturbances=[push],
        settings=MpcSettings(residual_evaluator="compiled")))
    assert handles.controller.problem.residual_evaluator.backend == "numpy"
    assert not cache.exists() or not list(cache.glob("*.so"))


def test_pushes_at_many_points_of_a_link_share_one_library(cache):
    """A sweep over a push's distance: one Jacobian and one residual library per link."""
    for distance in np.linspace(-0.25, 0.0, 5):
        point = (float(distance), 0.0, 0.0)
        evaluators = kernels.compile_for(LIMB, [(1, point)], modelled=[(1, point)])
        assert_right(evaluators.residual)
    names = sorted(path.name.split("_3j_")[0] for path in cache.glob("*.so"))
    assert names == ["forward_dynamics", "point_jacobian", "residual"]


def test_a_warm_cache_loads_its_libraries_without_importing_casadi(cache):
    """CasADi generates a kernel's code and nothing else: a process whose every library is in
    the cache never imports it (its import costs a run's start more than loading every library:
    docs/formulation.md, "The compiled kernels")."""
    point = (-0.1, 0.0, 0.0)
    code = ("import sys\n"
            "from limb_mpc.systems.codegen import kernels\n"
            "from limb_mpc.systems.body.arm_parameters import ArmParameters\n"
            f"found = kernels.compile_for(ArmParameters.upper_limb_50th(), [(1, {point})],\n"
            f"                            modelled=[(1, {point})], observer=True)\n"
            "print(found.forward_dynamics.backend, found.residual.backend,\n"
            "      found.momentum.backend, 'casadi' in sys.modules)\n")
    runs = [subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                           check=True).stdout.split() for _ in range(2)]
    assert runs[0] == ["compiled", "compiled", "compiled", "True"]  # built: CasADi generated it
    assert runs[1] == ["compiled", "compiled", "compiled", "False"]


def test_the_cache_is_trimmed_to_its_size_least_recently_used_first(cache, monkeypatch):
    first = kernels.ForwardDynamicsEvaluator(LIMB, "compiled")._library.path
    second = kernels.MomentumEvaluator(LIMB, "compiled")._library.path
    os.utime(first, (time.time() - 100, time.time() - 100))
    stale = cache / ".build-left-by-a-killed-process"
    stale.mkdir()
    os.utime(stale, (time.time() - 7200, time.time() - 7200))
    fresh = cache / ".build-in-progress"
    fresh.mkdir()
    limit = second.stat().st_size + first.stat().st_size // 2
    monkeypatch.setattr(kernel_build, "CACHE_LIMIT_BYTES", limit)
    third = kernels.PointJacobianEvaluator(LIMB, 2, "compiled")._library.path
    # Over the limit: the least recently used (first) goes, the one just built never.
    assert not first.exists() and not kernel_build._checksum_path(first).exists()
    assert third.exists()
    assert not stale.exists() and fresh.exists()


def limb_mpc_imports(path: Path) -> list[tuple[str, set[str]]]:
    """Each limb_mpc import of the source ``path``: the module and, per imported name, the
    stems it may be (the module's last part, or the name for a module of a package)."""
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("limb_mpc"):
            found += [(f"{node.module} {alias.name}",
                       {node.module.rsplit(".", 1)[-1], alias.name}) for alias in node.names]
        elif isinstance(node, ast.Import):
            found += [(alias.name, {alias.name.rsplit(".", 1)[-1]}) for alias in node.names
                      if alias.name.startswith("limb_mpc")]
    return found


def key_sources(recipe) -> tuple[Path, ...]:
    return tuple(recipe.sources) + kernel_build.BUILD_SOURCES


def test_the_cache_key_covers_every_module_the_generated_code_is_derived_from():
    """The generator's and the builder's sources import no limb_mpc module outside the key's
    sources, so an edit anywhere the generated C (or its check and loading) depends on gives a
    new key."""
    sources = key_sources(residual("numpy").recipe())
    stems = {path.stem for path in sources}
    assert stems >= {"dynamics", "arm_parameters", "kernels", "kernel_build", "kernel_child"}
    for path in sources:
        for module, candidates in limb_mpc_imports(path):
            assert candidates & stems, f"{path.name} imports {module}, not a source of the key"


def test_the_build_side_imports_nothing_of_the_evaluators():
    """The seam runs one way: kernel_build and its child import no limb_mpc module but the
    child."""
    for path in kernel_build.BUILD_SOURCES:
        for module, candidates in limb_mpc_imports(path):
            assert candidates & {"kernel_child"}, f"{path.name} imports {module}"


def test_an_edit_of_any_file_the_key_covers_changes_the_key(tmp_path, monkeypatch):
    """The key hashes the bytes of every source: a copy of them gives the same key, a copy with
    one file edited another, for each file (the residual kernel's, as every kernel's)."""
    recipe = residual("numpy").recipe()
    command = kernel_build.compiler_command()
    build_sources = kernel_build.BUILD_SOURCES

    def key_with_sources_copied(edited: str | None) -> str:
        folder = tmp_path / f"edited-{edited}"
        folder.mkdir()
        for path in key_sources(recipe):
            text = path.read_bytes() + (b"\n# an edit\n" if path.name == edited else b"")
            (folder / path.name).write_bytes(text)
        monkeypatch.setattr(kernel_build, "BUILD_SOURCES",
                            tuple(folder / path.name for path in build_sources))
        copied = dataclasses.replace(recipe, sources=tuple(folder / path.name
                                                           for path in recipe.sources))
        return kernel_build._cache_key(copied, command)

    unedited = key_with_sources_copied(None)
    monkeypatch.setattr(kernel_build, "BUILD_SOURCES", build_sources)
    assert unedited == kernel_build._cache_key(recipe, command)
    for path in key_sources(recipe):
        assert key_with_sources_copied(path.name) != unedited, path.name


def test_the_compiler_identity_is_part_of_the_key(cache, tmp_path, monkeypatch):
    """The same compiler under another version text is another library."""
    gcc = shutil.which("gcc") or shutil.which("cc")
    wrapper = tmp_path / "cc-wrapper"
    wrapper.write_text(f"#!/bin/sh\nif [ \"$1\" = --version ]; then echo other 2.0; exit 0; fi\n"
                       f"exec {gcc} \"$@\"\n")
    wrapper.chmod(0o755)
    monkeypatch.setenv("CC", gcc)
    first = residual("compiled")._library.path
    monkeypatch.setenv("CC", str(wrapper))
    reset(monkeypatch)
    second = residual("compiled")
    assert second._library.path != first
    assert_right(second)


REAL_COMPILE = """
import sys
from pathlib import Path
from limb_mpc.systems.codegen import kernel_build
from limb_mpc.diagrams.stopping import stop_signals_raise
build = Path(sys.argv[1])
with stop_signals_raise():
    try:
        kernel_build._compile(kernel_build.compiler_command(), build / "slow.c",
                              build / "slow.so", build)
    except KeyboardInterrupt:
        sys.exit(143)
"""


def test_sigterm_during_a_real_compile_kills_cc1_and_removes_the_build_folder(cache, tmp_path):
    """The system compiler on a source that keeps cc1 busy for seconds: SIGTERM to the process
    that runs it leaves no cc1 (nor any process naming the source) and no build folder."""
    build = tmp_path / ".build-slow"
    build.mkdir()
    lines = "\n".join(f"  x = x * 1.000001 + {i}.5 / (x + {i + 1});" for i in range(40000))
    (build / "slow.c").write_text(f"double slow(double x) {{\n{lines}\n  return x;\n}}\n")
    process = subprocess.Popen([sys.executable, "-c", REAL_COMPILE, str(build)],
                               start_new_session=True)
    marker = str(build / "slow.c")
    deadline = time.monotonic() + 120
    while not processes_with(marker, program="cc1"):
        assert process.poll() is None and time.monotonic() < deadline
        time.sleep(0.05)
    process.send_signal(signal.SIGTERM)
    assert process.wait(timeout=60) == 143
    deadline = time.monotonic() + 20
    while processes_with(marker) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert processes_with(marker) == []
    assert not build.exists()


CACHED_LOAD = """
import sys
from limb_mpc.systems.codegen import kernels
from limb_mpc.systems.body.arm_parameters import ArmParameters
evaluator = kernels.ForwardDynamicsEvaluator(ArmParameters.upper_limb_50th(), "compiled")
print(evaluator.backend, "casadi" in sys.modules)
"""


def test_a_cached_kernel_loads_without_importing_the_code_generator(cache):
    """A process whose kernels are all in the cache never needs CasADi (see the test above):
    the first process builds and imports it, the second only loads."""
    runs = [subprocess.run([sys.executable, "-c", CACHED_LOAD], capture_output=True, text=True,
                           check=True).stdout.split() for _ in range(2)]
    assert runs == [["compiled", "True"], ["compiled", "False"]]


def test_the_generator_version_in_the_key_is_the_imported_modules():
    import importlib.metadata

    import casadi
    assert (importlib.metadata.version("casadi") == casadi.__version__
            == kernel_build._casadi_version())
