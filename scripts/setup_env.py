#!/usr/bin/env python3
"""Create and update ``.venv`` for e2depth_ros: the engine behind ``make setup``.

Runs with the machine's ``python3`` (stdlib only; the venv may not exist yet).  Steps,
each printed by name, each skipped while its inputs are unchanged (a hash per step is
kept in ``<venv>/.e2depth_setup.json``, so a second run does nothing and takes seconds):

``venv``          create ``.venv`` or check that the existing one runs
``torch``         ``pip install torch==2.13.0`` first, so nothing pulls in a CUDA build
``ros-wheels``    the ROS 2 wheels of ``scripts/requirements-ros.txt``
``requirements``  ``requirements.txt``
``package``       this repository in editable mode
``ament-layout``  the ament layout under the venv prefix (``lib/e2depth_ros/<exe>``,
                  ``share/e2depth_ros``, the ament index marker) and a ``.pth`` that
                  puts the venv on ``AMENT_PREFIX_PATH``, which the wheels leave unset
``interfaces``    build ``msg_adapters/interfaces/*`` with cmake + ninja + rosidl into the
                  venv, unless they are importable from elsewhere (apt, a workspace)
``verify``        import everything and resolve the ament index from a clean environment
``vendor``        test-only: the Jazzy launch / ros2cli tooling from ``../shared/vendor`` (``ros2 launch``,
                  ``ros2 run``) and its ``composition_interfaces``; skipped when that folder is absent
``numba-cache``   compile the msg_adapters scans into numba's disk cache (``python -m msg_adapters.precompile``)
                  and check that a new process loads them without compiling

A failure prints ``setup failed at step <name>: <reason>`` and the log file, and exits 1.
"""

from __future__ import annotations

import argparse
import hashlib
import importlib.util
import json
import os
import shutil
import subprocess
import sys
import time
import traceback
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
TORCH_REQUIREMENT = "torch==2.13.0"
PACKAGE = "e2depth_ros"
#: built from msg_adapters/interfaces/<name> where not importable; tf2_msgs (TFMessage only, for the
#: ``ground_frame`` mounting from /tf_static) has no PyPI wheel, and its COLCON_IGNORE keeps it out of workspaces
INTERFACE_PACKAGES = ("dvs_msgs", "event_camera_msgs", "tf2_msgs")
#: executable kept on the venv's PATH; every other console script of the package moves to lib/e2depth_ros
PATH_EXECUTABLE = "e2depth"
STAMP_NAME = ".e2depth_setup.json"
PTH_NAME = "e2depth_ros_ament_prefix.pth"
#: one line, run by ``site`` at every start of the venv's Python: append sys.prefix to AMENT_PREFIX_PATH,
#: so that the venv is the underlay (like /opt/ros/<distro>) of any workspace sourced on top of it
PTH_LINE = (
    "import os, sys; _e2d = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]; "
    "sys.prefix in _e2d or os.environ.__setitem__('AMENT_PREFIX_PATH', os.pathsep.join([*_e2d, sys.prefix]))\n"
)
#: share/e2depth_ros entries linked to the source tree (editable: edits show up without re-running setup)
SHARE_LINKS = ("package.xml", "params", "models", "launch")
#: folders linked file by file (``_link_files``): ``ros2 launch`` does not look inside a linked folder
SHARE_FILE_LINKS = ("launch",)
#: test-only ROS 2 Jazzy tooling (unmodified upstream archives, see its README); users never need it
VENDOR_DIR = REPO.parent / "shared" / "vendor"
#: their PyPI dependencies (lark comes with the rosidl wheels); everything else is installed with --no-deps
VENDOR_REQUIREMENTS = ("osrf-pycommon==2.0.2", "psutil==7.2.2")
#: archive -> its Python package folders, in install order
VENDOR_PYTHON = (
    ("ros2-launch-jazzy.tar.gz", ("launch/launch", "launch/launch_xml", "launch/launch_yaml", "launch/launch_testing")),
    (
        "ros2-launch_ros-jazzy.tar.gz",
        ("launch_ros/launch_ros", "launch_ros/ros2launch", "launch_ros/launch_testing_ros"),
    ),
    # ros2 topic / service / param / lifecycle / interface import rosidl_runtime_py, which has no PyPI wheel
    ("ros2-ros2cli-jazzy.tar.gz", ("ros2cli/ros2cli", "ros2cli/ros2pkg", "ros2cli/ros2run", "ros2cli/ros2node")),
)
#: archive -> the interface package inside it, built like msg_adapters/interfaces/* (launch_ros imports it)
VENDOR_INTERFACES = (("ros2-composition_interfaces-jazzy.tar.gz", "rcl_interfaces/composition_interfaces"),)
WHEEL_FIXUPS = REPO / "msg_adapters" / "interfaces" / "pypi_wheel_fixups.cmake"


def _load_setup_error() -> type[Exception]:
    """``e2depth_ros.errors.SetupError``, loaded by path so that the package ``__init__`` never runs here."""
    spec = importlib.util.spec_from_file_location("_e2depth_errors", REPO / PACKAGE / "errors.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.SetupError


SetupError = _load_setup_error()


@dataclass
class Context:
    """Paths and options shared by the steps."""

    venv: Path
    build_dir: Path
    log_dir: Path
    force: bool = False

    @property
    def python(self) -> Path:
        return self.venv / "bin" / "python"

    def log(self, step: str) -> Path:
        return self.log_dir / f"{step}.log"


@dataclass(frozen=True)
class Step:
    """One named setup step: ``inputs`` feed its hash, ``run`` does the work."""

    name: str
    inputs: Callable[[Context], Iterable[str | Path]]
    run: Callable[[Context], None]
    after: tuple[str, ...] = ()  # steps whose hash is part of this one's (rebuild when they rebuild)


# --------------------------------------------------------------------------- subprocesses


def child_env(ctx: Context) -> dict[str, str]:
    """Environment for tools run against the venv.

    Drops the wheels' re-exec guard and library paths of other venvs so that the venv's
    Python bootstraps its own ``LD_LIBRARY_PATH`` instead of inheriting a foreign one.
    """
    env = dict(os.environ)
    env.pop("_ROS_WHEELS_BOOTSTRAP_COMPLETE", None)
    kept = [p for p in env.get("LD_LIBRARY_PATH", "").split(os.pathsep) if p and not _is_other_venv_lib(p, ctx)]
    env["LD_LIBRARY_PATH"] = os.pathsep.join(kept)
    env.update({"PIP_NO_INPUT": "1", "PIP_DISABLE_PIP_VERSION_CHECK": "1"})
    return env


def _is_other_venv_lib(path: str, ctx: Context) -> bool:
    p = Path(path)
    in_venv = (p.parent / "pyvenv.cfg").exists() or (p.name.startswith("ros_") and p.name.endswith(".libs"))
    return in_venv and ctx.venv.resolve() not in p.resolve().parents


def _reason(output: str, fallback: str) -> str:
    """The most telling lines of a failed tool's output (pip ERROR lines, the first CMake error)."""
    lines = [line.rstrip() for line in output.splitlines() if line.strip()]
    cmake = [i for i, line in enumerate(lines) if line.startswith("CMake Error")]
    if cmake:
        return " ".join(line.strip() for line in lines[cmake[0] : cmake[0] + 4])
    errors = [line for line in lines if line.startswith(("ERROR:", "error:", "ninja: error", "FAILED:"))]
    if errors:
        return " ".join(errors[-3:])
    return lines[-1] if lines else fallback


def run(
    ctx: Context,
    step: str,
    cmd: Sequence[str | Path],
    *,
    what: str,
    cwd: Path | None = None,
    env: dict[str, str] | None = None,
) -> str:
    """Run ``cmd``, appending its output to the step's log; raise ``SetupError`` naming ``what`` on failure."""
    argv = [str(c) for c in cmd]
    with ctx.log(step).open("a") as log:
        log.write(f"\n$ {' '.join(argv)}\n")
        log.flush()
        try:
            proc = subprocess.run(
                argv,
                cwd=cwd,
                env=env or child_env(ctx),
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
                check=False,
            )
        except OSError as err:
            raise SetupError(f"{what}: cannot run {argv[0]}: {err.strerror}") from err
        log.write(proc.stdout)
    if proc.returncode != 0:
        raise SetupError(f"{what} failed (exit {proc.returncode}): {_reason(proc.stdout, 'no output')}")
    return proc.stdout


def venv_python_runs(ctx: Context) -> str | None:
    """``None`` when the venv's Python starts, else why it does not."""
    if not ctx.python.exists():
        return f"{ctx.python} is missing or a dangling link"
    try:
        proc = subprocess.run(
            [str(ctx.python), "-c", "import sys; print(sys.prefix)"],
            env=child_env(ctx),
            stdin=subprocess.DEVNULL,
            capture_output=True,
            text=True,
            timeout=120,
            check=False,
        )
    except (OSError, subprocess.TimeoutExpired) as err:
        return f"{ctx.python} does not run: {err}"
    if proc.returncode != 0:
        return f"{ctx.python} exits {proc.returncode}: {_reason(proc.stderr, 'no output')}"
    return None


def venv_eval(ctx: Context, step: str, expr: str, *, what: str, setup_code: str = "") -> str:
    """Evaluate ``expr`` in the venv's Python (after ``setup_code``) and return its ``str``."""
    marker = "E2DEPTH_SETUP_RESULT="
    out = run(ctx, step, [ctx.python, "-c", f"{setup_code}\nprint({marker!r} + str({expr}))"], what=what)
    results = [line[len(marker) :] for line in out.splitlines() if line.startswith(marker)]
    if not results:
        raise SetupError(f"{what}: the venv's Python printed no result")
    return results[-1]


def pip(ctx: Context, step: str, *args: str) -> None:
    run(ctx, step, [ctx.python, "-m", "pip", "install", *args], what=f"pip install {' '.join(args)}", cwd=REPO)


# --------------------------------------------------------------------------- steps


def step_venv(ctx: Context) -> None:
    if ctx.venv.exists():
        problem = venv_python_runs(ctx)
        if problem:
            raise SetupError(
                f"existing venv {ctx.venv} is broken ({problem}); remove it (rm -rf {ctx.venv}) "
                "and run `make setup` again"
            )
        return
    run(
        ctx,
        "venv",
        [sys.executable, "-m", "venv", ctx.venv],
        what=f"{sys.executable} -m venv (on Debian: apt-get install python3-venv)",
    )
    problem = venv_python_runs(ctx)
    if problem:
        raise SetupError(f"the new venv does not work: {problem}")


def step_torch(ctx: Context) -> None:
    pip(ctx, "torch", TORCH_REQUIREMENT)


def step_ros_wheels(ctx: Context) -> None:
    pip(ctx, "ros-wheels", "-r", str(REPO / "scripts" / "requirements-ros.txt"))


def step_requirements(ctx: Context) -> None:
    pip(ctx, "requirements", "-r", str(REPO / "requirements.txt"))


def step_package(ctx: Context) -> None:
    pip(ctx, "package", "setuptools>=64", "wheel")
    pip(ctx, "package", "--no-deps", "--no-build-isolation", "-e", str(REPO))


def step_ament_layout(ctx: Context) -> None:
    """Mirror what colcon installs, inside the venv prefix (links into the tree, as the install is editable)."""
    expr = f"json.dumps(sorted(e.name for e in distribution('{PACKAGE}').entry_points if e.group == 'console_scripts'))"
    names = json.loads(
        venv_eval(
            ctx,
            "ament-layout",
            expr,
            what="reading the package's console scripts",
            setup_code="import json; from importlib.metadata import distribution",
        )
    )
    bin_dir, lib_dir = ctx.venv / "bin", ctx.venv / "lib" / PACKAGE
    lib_dir.mkdir(parents=True, exist_ok=True)
    for name in names:
        src, dst = bin_dir / name, lib_dir / name
        if name == PATH_EXECUTABLE:
            _link(dst, Path("..", "..", "bin", name))
        elif src.exists():
            os.replace(src, dst)
        elif not dst.exists():
            raise SetupError(f"pip created no console script {src}")
    marker = ctx.venv / "share" / "ament_index" / "resource_index" / "packages" / PACKAGE
    marker.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(REPO / "resource" / PACKAGE, marker)
    share = ctx.venv / "share" / PACKAGE
    share.mkdir(parents=True, exist_ok=True)
    for entry in SHARE_LINKS:
        if entry in SHARE_FILE_LINKS and (REPO / entry).is_dir():
            _link_files(share / entry, REPO / entry)
        elif (REPO / entry).exists():
            _link(share / entry, REPO / entry)
    purelib = Path(
        venv_eval(
            ctx,
            "ament-layout",
            "sysconfig.get_path('purelib')",
            what="locating site-packages",
            setup_code="import sysconfig",
        )
    )
    (purelib / PTH_NAME).write_text(PTH_LINE)


def _link_files(folder: Path, source: Path) -> None:
    """A real folder of links to ``source``'s entries, as colcon's --symlink-install makes: ``ros2 launch``
    finds launch files with ``os.walk``, which does not enter a linked folder."""
    if folder.is_symlink() or folder.is_file():
        folder.unlink()
    folder.mkdir(parents=True, exist_ok=True)
    wanted = {p.name for p in source.iterdir()}
    for stale in folder.iterdir():
        if stale.is_symlink() and stale.name not in wanted:
            stale.unlink()
    for name in sorted(wanted):
        _link(folder / name, source / name)


def _link(path: Path, target: Path) -> None:
    if path.is_symlink() or path.is_file():
        path.unlink()
    elif path.is_dir():
        raise SetupError(f"{path} is a directory, expected a link to {target}; remove it and re-run")
    path.symlink_to(target)


def step_interfaces(ctx: Context) -> None:
    for pkg in INTERFACE_PACKAGES:
        origin = venv_eval(
            ctx,
            "interfaces",
            "s.origin if s else ''",
            what=f"looking for an installed {pkg}",
            setup_code=f"import importlib.util; s = importlib.util.find_spec('{pkg}')",
        )
        if origin and ctx.venv.resolve() not in Path(origin).resolve().parents:
            print(f"    {pkg}: using the one already installed at {origin}")
            continue
        build_interface(ctx, pkg)


def find_compiler() -> str | None:
    """``None`` when a C and a C++ compiler are found (``$CC``/``$CXX`` or the usual names), else what is missing."""
    missing = []
    for var, names in (("CC", ("cc", "gcc", "clang")), ("CXX", ("c++", "g++", "clang++"))):
        candidates = [os.environ[var]] if os.environ.get(var) else list(names)
        if not any(shutil.which(name) for name in candidates):
            missing.append(f"{var} ({' / '.join(candidates)})")
    return "no " + " and no ".join(missing) + " compiler on PATH" if missing else None


def build_interface(
    ctx: Context, pkg: str, source: Path | None = None, step: str = "interfaces", cmake_args: Sequence[str] = ()
) -> None:
    """cmake + ninja + rosidl from the wheels; installs headers, libraries, Python modules into the venv.

    ``source`` defaults to ``msg_adapters/interfaces/<pkg>``; ``cmake_args`` are added to the configure call.
    """
    problem = find_compiler()
    if problem:
        raise SetupError(f"{problem}; building {pkg} needs one (on Debian: apt-get install g++)")
    source = source or REPO / "msg_adapters" / "interfaces" / pkg
    build = ctx.build_dir / pkg
    shutil.rmtree(build, ignore_errors=True)
    env = child_env(ctx)
    prefix_path = [p for p in env.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    env["AMENT_PREFIX_PATH"] = os.pathsep.join([str(ctx.venv), *prefix_path])
    env["PATH"] = os.pathsep.join([str(ctx.venv / "bin"), env.get("PATH", "")])
    cmake = ctx.venv / "bin" / "cmake"
    run(
        ctx,
        step,
        [
            cmake,
            "-G",
            "Ninja",
            "-S",
            source,
            "-B",
            build,
            f"-DCMAKE_INSTALL_PREFIX={ctx.venv}",
            f"-DCMAKE_PREFIX_PATH={ctx.venv}",
            f"-DPython3_EXECUTABLE={ctx.python}",
            "-DBUILD_TESTING=OFF",
            "-DCMAKE_BUILD_TYPE=Release",
            *cmake_args,
        ],
        what=f"cmake configure of {pkg}",
        env=env,
    )
    run(ctx, step, [cmake, "--build", build], what=f"build of {pkg}", env=env)
    run(ctx, step, [cmake, "--install", build], what=f"install of {pkg}", env=env)
    print(f"    {pkg}: built and installed into {ctx.venv}")


VERIFY_CODE = """
import rclpy, dvs_msgs.msg, event_camera_msgs.msg, sensor_msgs.msg, tf2_msgs.msg
from ament_index_python.packages import get_package_prefix, get_package_share_directory
for name in ("e2depth_ros", "dvs_msgs", "event_camera_msgs", "tf2_msgs"):
    get_package_share_directory(name)
print(get_package_prefix("e2depth_ros"))
"""


def step_verify(ctx: Context) -> None:
    """Import and resolve from an environment as bare as a new shell's.

    Only the variables a user's own ROS install may have set are kept (``PYTHONPATH``,
    ``AMENT_PREFIX_PATH``, ``LD_LIBRARY_PATH``); in a plain shell they are unset and the
    venv must resolve by itself.
    """
    keep = {"PATH", "HOME", "LANG", "TMPDIR", "PYTHONPATH", "AMENT_PREFIX_PATH", "LD_LIBRARY_PATH"}
    env = {k: v for k, v in child_env(ctx).items() if k in keep and v}
    out = run(ctx, "verify", [ctx.python, "-c", VERIFY_CODE], what="importing rclpy and the interfaces", env=env)
    prefix = Path(out.strip().splitlines()[-1])
    if prefix.resolve() == ctx.venv.resolve():
        return
    if "AMENT_PREFIX_PATH" not in env:
        raise SetupError(f"ament index resolves e2depth_ros to {prefix}, not to {ctx.venv}")
    print(f"    note: e2depth_ros resolves to {prefix}, which your AMENT_PREFIX_PATH puts before {ctx.venv}")


def _vendor_archives() -> list[Path]:
    return [VENDOR_DIR / name for name, _ in (*VENDOR_PYTHON, *VENDOR_INTERFACES)]


def _vendor_inputs(ctx: Context) -> list[str | Path]:
    """The archives when ``../shared/vendor`` is there, else a marker (the step then only says it skips)."""
    return [*VENDOR_REQUIREMENTS, *_vendor_archives()] if VENDOR_DIR.is_dir() else ["vendor absent"]


def _extract(archive: Path, dest: Path) -> Path:
    import tarfile

    shutil.rmtree(dest, ignore_errors=True)
    dest.mkdir(parents=True)
    try:
        with tarfile.open(archive) as tar:
            tar.extractall(dest, filter="data")
    except (OSError, tarfile.TarError) as err:
        raise SetupError(f"cannot unpack {archive}: {err}") from err
    return dest


def step_vendor(ctx: Context) -> None:
    """Install the vendored Jazzy tooling so tests can run ``ros2 launch`` / ``ros2 run`` as a user would."""
    if not VENDOR_DIR.is_dir():
        print(f"    vendor: {VENDOR_DIR} not found, skipping the test-only ROS 2 tooling (its tests will skip)")
        return
    missing = [str(a) for a in _vendor_archives() if not a.is_file()]
    if missing:
        raise SetupError(f"vendored archives missing: {', '.join(missing)}")
    pip(ctx, "vendor", *VENDOR_REQUIREMENTS)
    src = ctx.build_dir / "vendor"
    folders = []
    for name, packages in VENDOR_PYTHON:
        root = _extract(VENDOR_DIR / name, src / name.removesuffix(".tar.gz"))
        folders += [str(root / p) for p in packages]
    # --no-deps: their setup.py names ament_index_python, which the wheels provide under another name
    pip(ctx, "vendor", "--no-deps", "--no-build-isolation", *folders)
    # the upstream CMakeLists has no hook for the wheel fix-up: run it at the end of the top directory,
    # after every find_package and before generation
    hook = ctx.build_dir / "vendor" / "wheel_fixups_hook.cmake"
    hook.write_text(f'cmake_language(DEFER CALL include "{WHEEL_FIXUPS.as_posix()}")\n')
    for name, folder in VENDOR_INTERFACES:
        root = _extract(VENDOR_DIR / name, src / name.removesuffix(".tar.gz"))
        build_interface(
            ctx, Path(folder).name, root / folder, step="vendor", cmake_args=[f"-DCMAKE_PROJECT_INCLUDE={hook}"]
        )
    out = run(ctx, "vendor", [ctx.venv / "bin" / "ros2", "pkg", "prefix", PACKAGE], what="ros2 pkg prefix")
    if Path(out.strip().splitlines()[-1]).resolve() != ctx.venv.resolve():
        raise SetupError(f"ros2 pkg prefix {PACKAGE} gives {out.strip()}, not {ctx.venv}")


def step_numba_cache(ctx: Context) -> None:
    """Fill numba's cache, so that no test, node or replay pays the first compile (15 to 40 s); then check it loads."""
    for args in ([], ["--check"]):
        out = run(
            ctx,
            "numba-cache",
            [ctx.python, "-m", "msg_adapters.precompile", *args],
            cwd=REPO,
            what="precompiling the msg_adapters scans" + (" (reload check)" if args else ""),
        )
        print(f"    {out.strip().splitlines()[-1] if out.strip() else 'no output'}")


def _tree(*patterns: str) -> list[Path]:
    """Files matching ``patterns``: their paths and contents feed a step's hash."""
    return sorted({p for pattern in patterns for p in REPO.glob(pattern) if p.is_file()})


def _names(*patterns: str) -> list[str]:
    """Paths (files or folders) matching ``patterns``: only their existence feeds a step's hash."""
    return sorted({str(p.relative_to(REPO)) for pattern in patterns for p in REPO.glob(pattern)})


STEPS: tuple[Step, ...] = (
    Step("venv", lambda ctx: [str(ctx.venv)], step_venv),
    Step("torch", lambda ctx: [TORCH_REQUIREMENT], step_torch, after=("venv",)),
    Step("ros-wheels", lambda ctx: [REPO / "scripts" / "requirements-ros.txt"], step_ros_wheels, after=("torch",)),
    Step("requirements", lambda ctx: [REPO / "requirements.txt"], step_requirements, after=("ros-wheels",)),
    # the editable finder maps the top-level packages that exist at install time: a new one reinstalls
    Step(
        "package",
        lambda ctx: [*_tree("setup.py", "setup.cfg", "pyproject.toml"), *_names("*/__init__.py")],
        step_package,
        after=("requirements",),
    ),
    Step(
        "ament-layout",
        lambda ctx: [
            PTH_LINE,
            *_tree("resource/*"),
            *_names(*SHARE_LINKS),
            *_names(*(f"{e}/*" for e in SHARE_FILE_LINKS)),
        ],
        step_ament_layout,
        after=("package",),
    ),
    Step("interfaces", lambda ctx: _tree("msg_adapters/interfaces/**/*"), step_interfaces, after=("ros-wheels",)),
    Step("verify", lambda ctx: [], step_verify, after=("ament-layout", "interfaces")),
    Step("vendor", _vendor_inputs, step_vendor, after=("ros-wheels",)),
    Step("numba-cache", lambda ctx: _tree("msg_adapters/*.py"), step_numba_cache, after=("package",)),
)


def _digest(items: Iterable[str | Path]) -> str:
    h = hashlib.sha256()
    for item in items:
        if isinstance(item, Path):
            h.update(str(item.relative_to(REPO) if item.is_relative_to(REPO) else item).encode())
            h.update(item.read_bytes() if item.exists() else b"<missing>")
        else:
            h.update(item.encode())
        h.update(b"\0")
    return h.hexdigest()


def step_keys(ctx: Context) -> dict[str, str]:
    """Hash per step of its inputs, of this script and of the steps it comes after."""
    script = Path(__file__).resolve().read_bytes()
    keys: dict[str, str] = {}
    for step in STEPS:
        own = _digest(step.inputs(ctx))
        keys[step.name] = _digest([hashlib.sha256(script).hexdigest(), own, *(keys[a] for a in step.after)])
    return keys


def read_stamp(ctx: Context) -> dict[str, str]:
    try:
        data = json.loads((ctx.venv / STAMP_NAME).read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def write_stamp(ctx: Context, done: dict[str, str]) -> None:
    (ctx.venv / STAMP_NAME).write_text(json.dumps(done, indent=1, sort_keys=True) + "\n")


def setup(ctx: Context, only: Sequence[str] | None = None) -> int:
    """Run the steps whose inputs changed since the last successful run; 0 on success, 1 on failure."""
    keys = step_keys(ctx)
    done = {} if ctx.force else read_stamp(ctx)
    if done and venv_python_runs(ctx):  # a stamp in a venv that no longer runs counts for nothing
        done = {}
    selected = [s for s in STEPS if only is None or s.name in only]
    pending = [s for s in selected if done.get(s.name) != keys[s.name]]
    if not pending:
        print(f"setup: {ctx.venv} is up to date")
        return 0
    ctx.log_dir.mkdir(parents=True, exist_ok=True)
    for index, step in enumerate(selected, 1):
        if step not in pending:
            print(f"[{index}/{len(selected)}] {step.name}: up to date")
            continue
        print(f"[{index}/{len(selected)}] {step.name} ...", flush=True)
        ctx.log(step.name).write_text(f"# setup step {step.name}\n")
        start = time.monotonic()
        try:
            step.run(ctx)
        except SetupError as err:
            print(f"setup failed at step {step.name}: {err}\n  log: {ctx.log(step.name)}", file=sys.stderr)
            return 1
        except Exception as err:  # any surprise becomes one line; the traceback goes to the log
            with ctx.log(step.name).open("a") as log:
                log.write(traceback.format_exc())
            print(
                f"setup failed at step {step.name}: unexpected {type(err).__name__}: {err}\n"
                f"  log (with traceback): {ctx.log(step.name)}",
                file=sys.stderr,
            )
            return 1
        print(f"    {step.name}: done in {time.monotonic() - start:.1f} s", flush=True)
        if ctx.venv.exists():
            done[step.name] = keys[step.name]
            write_stamp(ctx, done)
    print(f"setup: {ctx.venv} is ready (activate with `source {ctx.venv}/bin/activate`, or run {ctx.venv}/bin/e2depth)")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="steps: " + ", ".join(s.name for s in STEPS),
    )
    parser.add_argument("--venv", type=Path, default=REPO / ".venv", help="virtual environment (default: .venv)")
    parser.add_argument(
        "--build-dir",
        type=Path,
        default=REPO / "build" / "setup",
        help="cmake build trees and logs (default: build/setup)",
    )
    parser.add_argument("--steps", help="comma-separated subset of steps to consider (default: all)")
    parser.add_argument("--force", action="store_true", help="ignore the stamp and run every selected step")
    args = parser.parse_args(argv)
    only = None
    if args.steps:
        only = [s.strip() for s in args.steps.split(",") if s.strip()]
        unknown = sorted(set(only) - {s.name for s in STEPS})
        if unknown:
            parser.error(f"unknown step(s) {', '.join(unknown)}; known: {', '.join(s.name for s in STEPS)}")
    venv = args.venv.absolute()
    build_dir = args.build_dir.absolute()
    ctx = Context(venv=venv, build_dir=build_dir, log_dir=build_dir / "logs", force=args.force)
    try:
        return setup(ctx, only)
    except KeyboardInterrupt:
        print("setup interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
