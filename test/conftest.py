"""Shared pytest fixtures: an isolated ROS 2 environment for subprocesses and a spawner for them.

Tests that start ROS processes must not hear, or be heard by, any other ROS graph on
the machine (other test runs, other developers). Use:

``ros_domain_id`` (int)
    A ROS domain id that no other test of any test run on this machine holds while this
    test runs: claimed with an exclusive ``flock`` on ``$TMPDIR/e2depth_ros_test_domains/<id>``,
    released at teardown with its release time, and not handed out again for 20 s (Fast DDS's
    participant lease: a killed process's endpoints stay discoverable that long). Two suites
    run at once (a CI clone beside a checkout) used to share ids, and with them fixed topic
    names such as ``/davis/left/events``: the playback tests then heard the other suite's
    messages (4 failures in 6 runs of two at once on one forced id). In-process nodes pass
    it to ``rclpy.init(domain_id=...)``.

``ros_env`` (dict)
    A copy of ``os.environ`` for ``subprocess`` with the test's ``ros_domain_id`` as
    ``ROS_DOMAIN_ID``, ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (loopback only),
    ``ROS_LOG_DIR`` in the test's ``tmp_path`` and the repository on ``PYTHONPATH``. Pass it
    as ``env=`` to every process of one graph. The same discovery range is set in this
    process's environment, for in-process nodes.

``ros_spawn`` (factory)
    ``proc = ros_spawn([sys.executable, "-m", "e2depth_ros.node.depth_node", "--ros-args", ...])``
    starts a process with ``ros_env`` (or ``env=`` given), stdout and stderr merged and
    read in the background. ``proc.wait_for(r"regex", timeout=20)`` returns the first
    matching line (raises ``AssertionError`` with the output so far on timeout or exit),
    ``proc.output()`` is everything read so far, ``proc.stop()`` sends SIGINT, waits,
    kills if needed and returns the exit code. Every spawned process is stopped at
    teardown, so a failing test leaves nothing running.

SIGINT ignored by whoever started pytest (a background job) is handled again, so that the
children's SIGINT works as it does in a foreground run.

``unique_topic(name)``
    ``/e2d_<pid>_<n>/<name>``: a topic name no other test run uses.

In-process torch runs on one intra-op thread in every test module (autouse): on a
shared 2-core machine two spinning OpenMP threads were tens of times slower under load.
Module scope, so module-scoped fixtures that train or infer get it too.

At the end of a session that gave out a ``ros_env``, Fast DDS's own ``fastdds shm clean``
removes the shared-memory files of participants that are gone: processes this suite
killed, or that left through ``os._exit``, leave theirs in ``/dev/shm`` (hundreds after a
day of runs). It removes only files no live process holds locked.

Every test file has a unique basename (pytest runs with ``--import-mode=importlib``).
"""

from __future__ import annotations

import fcntl
import itertools
import os
import queue
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent

# A suite started in the background of a non-interactive shell (`make test &`, `nohup ...`)
# inherits SIGINT ignored, and ignored signals stay ignored across exec: every node, launch
# and playback process would then shrug off ``RosProcess.stop``'s SIGINT. Handling it here
# makes exec reset it to the default in the children.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


@pytest.fixture(autouse=True, scope="module")
def _one_torch_thread() -> Iterator[None]:
    from e2depth_ros.evaluation.runtime import torch_threads

    with torch_threads(1):
        yield


#: ROS 2 domain ids that map to valid UDP ports on Linux (0..101); 0 is left to interactive use
_DOMAIN_IDS = 101
_DOMAIN_LOCKS = Path(tempfile.gettempdir()) / "e2depth_ros_test_domains"
_DOMAIN_COOLDOWN_S = 20.0
_counter = itertools.count()
_ros_used = False

# in-process nodes (rclpy.init in this process) discover on loopback only, as the subprocesses do
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.pop("ROS_LOCALHOST_ONLY", None)  # deprecated in Jazzy; conflicts with the range above
os.environ.pop("ROS_STATIC_PEERS", None)


@pytest.fixture
def ros_domain_id() -> Iterator[int]:
    """A domain id held by this test alone among every test run on the machine (see the module doc)."""
    global _ros_used
    _ros_used = True
    _DOMAIN_LOCKS.mkdir(exist_ok=True)
    start = (os.getpid() * 7 + next(_counter)) % _DOMAIN_IDS
    for k in range(_DOMAIN_IDS):
        domain = 1 + (start + k) % _DOMAIN_IDS
        lock = (_DOMAIN_LOCKS / str(domain)).open("a+")
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            lock.close()
            continue
        lock.seek(0)
        try:
            released = float(lock.read().strip() or "0")
        except ValueError:  # not written by this fixture: free
            released = 0.0
        if time.time() - released < _DOMAIN_COOLDOWN_S:
            lock.close()
            continue
        try:
            yield domain
        finally:
            lock.seek(0)
            lock.truncate()
            lock.write(f"{time.time()}\n")
            lock.close()  # flushes, then releases the flock
        return
    pytest.fail(f"every ROS domain id 1..{_DOMAIN_IDS} is held by another test run ({_DOMAIN_LOCKS})")


@pytest.fixture
def ros_env(tmp_path: Path, ros_domain_id: int) -> dict[str, str]:
    """Environment for the ROS subprocesses of one test: own domain, loopback discovery, own log dir."""
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(ros_domain_id)
    log_dir = tmp_path / "ros_log"
    log_dir.mkdir(exist_ok=True)
    env["ROS_LOG_DIR"] = str(log_dir)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), *filter(None, [env.get("PYTHONPATH")])])
    env["PYTHONUNBUFFERED"] = "1"
    return env


@pytest.fixture
def unique_topic() -> Callable[[str], str]:
    """Make topic names unique to this test run (``/e2d_<pid>_<n>/<name>``)."""
    prefix = f"/e2d_{os.getpid()}_{next(_counter)}"
    return lambda name: f"{prefix}/{name.lstrip('/')}"


class RosProcess:
    """A subprocess whose merged stdout/stderr is collected line by line in a background thread."""

    def __init__(self, argv: Sequence[str | os.PathLike[str]], env: dict[str, str], cwd: Path | None = None) -> None:
        self.argv = [str(a) for a in argv]
        self.proc = subprocess.Popen(
            self.argv,
            env=env,
            cwd=cwd,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            bufsize=1,
            start_new_session=True,
        )
        self._lines: queue.Queue[str | None] = queue.Queue()
        self._seen: list[str] = []
        self._ended = False
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self._lines.put(line.rstrip("\n"))
        self._lines.put(None)

    def _drain(self, timeout: float) -> str | None:
        """The next line, ``None`` once the output has ended; ``queue.Empty`` if none came in time."""
        if self._ended:
            return None
        line = self._lines.get(timeout=timeout)
        if line is None:
            self._ended = True
        else:
            self._seen.append(line)
        return line

    def output(self) -> str:
        """Everything the process printed so far."""
        while True:
            try:
                if self._drain(0) is None:
                    break
            except queue.Empty:
                break
        return "\n".join(self._seen)

    def wait_for(self, pattern: str, timeout: float = 30.0) -> str:
        """The first new line matching ``pattern``; fail with the output if it exits or time runs out."""
        regex = re.compile(pattern)
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(
                    f"no line matching {pattern!r} within {timeout} s from {self.argv}:\n{self.output()}"
                )
            try:
                line = self._drain(min(left, 0.5))
            except queue.Empty:
                continue
            if line is None:
                raise AssertionError(
                    f"{self.argv} exited ({self.proc.wait()}) before printing {pattern!r}:\n{self.output()}"
                )
            if regex.search(line):
                return line

    def wait(self, timeout: float = 30.0) -> int:
        """Exit code once the process ends by itself (killed and failed if it takes longer)."""
        try:
            return self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.stop()
            raise AssertionError(f"{self.argv} still running after {timeout} s:\n{self.output()}") from None

    def stop(self, timeout: float = 10.0) -> int:
        """SIGINT (a clean rclpy shutdown), then SIGKILL after ``timeout`` s; the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()
        self._reader.join(timeout=5)
        return self.proc.returncode


@pytest.fixture
def ros_spawn(ros_env: dict[str, str]) -> Iterator[Callable[..., RosProcess]]:
    """Factory for ``RosProcess``es sharing this test's ``ros_env``; all are stopped at teardown."""
    started: list[RosProcess] = []

    def spawn(
        argv: Sequence[str | os.PathLike[str]], env: dict[str, str] | None = None, cwd: Path | None = None
    ) -> RosProcess:
        proc = RosProcess(argv, env if env is not None else ros_env, cwd)
        started.append(proc)
        return proc

    yield spawn
    for proc in reversed(started):
        proc.stop()


@pytest.fixture(scope="session")
def tiny_checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A saved checkpoint (our layout) of a seeded random E2DepthNet with 4 base channels."""
    import torch

    from e2depth_ros.model import E2DepthNet, ModelConfig, save_checkpoint

    torch.manual_seed(7)
    model = E2DepthNet(ModelConfig(base_num_channels=4))
    path = tmp_path_factory.mktemp("ckpt") / "tiny.pth.tar"
    save_checkpoint(path, model, meta={"purpose": "tests"})
    return path


def pytest_sessionfinish(session: pytest.Session) -> None:
    """Clean the Fast DDS shared-memory files of participants that no longer exist (see the module doc)."""
    if not _ros_used:
        return
    # The wheels' ``fastdds`` is a shell script that runs ``python3`` from PATH: this interpreter's first.
    path = os.pathsep.join([str(Path(sys.executable).parent), os.environ.get("PATH", "")])
    tool = shutil.which("fastdds", path=path)
    if tool is None:
        return
    env = {**os.environ, "PATH": path}
    try:
        subprocess.run([tool, "shm", "clean"], capture_output=True, timeout=60, check=False, env=env)
    except (OSError, subprocess.TimeoutExpired):
        return
