"""Which decoder implementation runs: the compiled scans of :mod:`msg_adapters.kernels`, or the numpy fallback.

numba is imported lazily, by the first :class:`~msg_adapters.StreamDecoder` (or
:func:`warmup`), so that importing ``msg_adapters`` stays cheap for code that
only encodes.  Without numba, or with ``E2DEPTH_NO_NUMBA=1``, the numpy
decoders run; either way one log line says so.

The scans are compiled ahead of the first message (explicit signatures, so a
live message can never trigger a compile) and cached on disk.  numba's cache
sits next to the sources (``msg_adapters/__pycache__``); when that is not
writable (a read-only or system install), ``NUMBA_CACHE_DIR`` is pointed to a
per-user directory before numba is imported, unless the user set it.
"""

from __future__ import annotations

import functools
import logging
import os
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Mapping, MutableMapping
from pathlib import Path
from types import ModuleType

import numpy as np

__all__ = [
    "ARENA_EVENTS",
    "NO_NUMBA_ENV",
    "Arena",
    "Scan",
    "cache_dir_for",
    "enabled",
    "kernels",
    "run_scan",
    "scan",
    "warmup",
]

log = logging.getLogger("msg_adapters")

#: set to 1 to run the numpy decoders even when numba is installed (tests, debugging)
NO_NUMBA_ENV = "E2DEPTH_NO_NUMBA"
CACHE_ENV = "NUMBA_CACHE_DIR"
#: where the cache goes when the package directory is read-only, under the user cache root
USER_CACHE_SUBDIR = Path("e2depth_ros", "numba")
PACKAGE_DIR = Path(__file__).resolve().parent
#: events per output block: the compiled decoders hand out consecutive slices of one block per stream
ARENA_EVENTS = 1 << 16
#: scan return codes and the layout of the ``state`` array (see msg_adapters.kernels, which imports them)
NEED_SPACE = -1
BAD_WORD = -2
OUT = 6  # first result slot, after the largest carried state (evt3's six fields)
REGS = OUT + 2  # scratch: the token scans' register file, one slot per 4-bit code
STATE_SIZE = REGS + 16


def writable(path: Path) -> bool:
    """Whether numba can write its cache files into ``path/__pycache__``.

    ``os.access`` sees a read-only mount for every user, root included, but
    mode bits only for other users (root writes anyway, so it needs no fallback).
    """
    pycache = path / "__pycache__"
    target = pycache if pycache.exists() else path
    return os.access(target, os.W_OK | os.X_OK)


def usable(path: Path) -> bool:
    """Whether ``path`` exists, or can be created, as a directory numba can write into."""
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return False
    return os.access(path, os.W_OK | os.X_OK)


def cache_dir_for(
    package_dir: Path,
    environ: Mapping[str, str],
    is_writable: Callable[[Path], bool] = writable,
    is_usable: Callable[[Path], bool] = usable,
) -> Path | None:
    """The cache directory to give numba, or None to keep its choice (set by the user, or in-tree writable).

    For a read-only package: the user cache directory, else a per-user one
    under the temporary directory, whichever exists or can be created first;
    None when neither can (numba then tries its own, else compiles in memory).
    """
    if environ.get(CACHE_ENV) or is_writable(package_dir):
        return None
    root = environ.get("XDG_CACHE_HOME") or str(Path(environ.get("HOME") or Path.home(), ".cache"))
    user = f"{os.getuid()}" if hasattr(os, "getuid") else environ.get("USERNAME", "user")
    temporary = Path(environ.get("TMPDIR") or tempfile.gettempdir(), f"{USER_CACHE_SUBDIR.parts[0]}-{user}", "numba")
    return next((path for path in (Path(root, USER_CACHE_SUBDIR), temporary) if is_usable(path)), None)


def _configure_cache(environ: MutableMapping[str, str]) -> None:
    """Point numba's cache to a user directory when the package directory is read-only (one log line)."""
    if environ.get(CACHE_ENV) or writable(PACKAGE_DIR):
        return
    target = cache_dir_for(PACKAGE_DIR, environ)
    if target is None:
        log.warning("msg_adapters: %s is read-only and no user cache directory can be created", PACKAGE_DIR)
        return
    environ[CACHE_ENV] = str(target)
    config = sys.modules.get("numba.core.config")
    if config is not None:  # numba was imported by someone else: its config has already read the environment
        config.CACHE_DIR = str(target)
    log.info("msg_adapters: %s is read-only; numba compile cache in %s", PACKAGE_DIR, target)


@functools.cache
def kernels() -> ModuleType | None:
    """:mod:`msg_adapters.kernels` (numba imported, cache configured), or None when numba is missing (logged once)."""
    _configure_cache(os.environ)
    try:
        from msg_adapters import kernels as module
    except ImportError as err:
        log.warning("msg_adapters: numba is not available (%s); using the slower numpy decoders", err)
        return None
    return module


def enabled() -> bool:
    """Whether the compiled scans run: numba importable and ``E2DEPTH_NO_NUMBA`` unset (read per decoder)."""
    if os.environ.get(NO_NUMBA_ENV, "") not in ("", "0"):
        _note_disabled()
        return False
    return kernels() is not None


@functools.cache
def _note_disabled() -> None:
    log.info("msg_adapters: %s is set; using the numpy decoders", NO_NUMBA_ENV)


class Scan:
    """A compiled scan: its numba ``dispatcher`` and the entry points of its two overloads.

    Why: :func:`run_scan` calls an overload's entry point directly, which skips
    the dispatcher's resolution of nine argument types (about 0.5 µs, a tenth
    of a small message).  The entry points still check what they unbox (an
    array of another item size, or a non-array, raises TypeError);
    ``on_bytes`` takes ``bytes``, ``on_array`` a C-contiguous uint8 array.
    """

    __slots__ = ("dispatcher", "on_array", "on_bytes")

    def __init__(self, dispatcher: Callable[..., int], on_bytes: Callable[..., int], on_array: Callable[..., int]):
        self.dispatcher, self.on_bytes, self.on_array = dispatcher, on_bytes, on_array


#: compiled scans by name, filled by :func:`warmup` / :func:`scan`
_SCANS: dict[str, Scan] = {}


def scan(name: str) -> Scan | None:
    """The compiled scan ``name`` (see :mod:`msg_adapters.kernels`), or None for the numpy fallback.

    The first request compiles it or loads it from the disk cache; :func:`warmup` does that ahead of time.
    """
    if not enabled():
        return None
    found = _SCANS.get(name)
    if found is None:
        module = kernels()  # not None: enabled() imported it
        dispatcher = module.compile_scan(name)
        found = _SCANS[name] = Scan(dispatcher, *module.entry_points(dispatcher))
    return found


#: scans used per message type name (an EventPacket stream learns its encoding only from its first message)
SCANS_BY_TYPE = {
    "dvs_msgs/msg/EventArray": ("dvs",),
    "event_camera_msgs/msg/EventPacket": ("evt3", "libcaer_cmp", "libcaer", "mono"),
    "dvs_msgs/EventArray": (),
}


def warmup(type_names: Iterable[str] | None = None) -> dict[str, float]:
    """Compile, or load from the disk cache, the scans of ``type_names`` (default: all) before any message.

    Returns the seconds each scan took to become ready in this call (empty
    when all were ready, or with the numpy fallback).  Cheap once done;
    :class:`~msg_adapters.StreamDecoder` calls it on construction.
    """
    spent: dict[str, float] = {}
    for type_name in SCANS_BY_TYPE if type_names is None else type_names:
        for name in SCANS_BY_TYPE[type_name]:
            if name not in _SCANS:
                t0 = time.perf_counter()
                if scan(name) is None:
                    return spent
                spent[name] = time.perf_counter() - t0
    return spent


#: bytes of one event in an output block: t int64, x and y uint16, p int8
EVENT_BYTES = 13
#: references to a block held by its own Arena (the attribute and the four typed views), plus getrefcount's
_OWN_REFS = 6


class Arena:
    """Output blocks of one stream: each message's events are consecutive slices of a shared block.

    Why: allocating four small arrays per message costs more than decoding a
    small message, and one uint8 block passes to a scan as one argument.  The
    block holds ``t`` (int64), ``x``, ``y`` (uint16) and ``p`` (int8) regions.
    When it is full it is rewound if no batch holds a slice of it any more
    (CPython reference count), else replaced, so handed-out slices stay valid.
    ``block=0`` allocates exactly what each message needs (one-off decodes).
    ``state`` holds the result slots of the stateless scans.
    """

    def __init__(self, block: int | None = None) -> None:
        self.events = ARENA_EVENTS if block is None else block
        self.state = np.zeros(STATE_SIZE, np.int64)
        self._use(np.empty(0, np.uint8))

    def _use(self, block: np.ndarray) -> None:
        self.block = block
        cap = self.capacity = block.shape[0] // EVENT_BYTES
        self.t = block[: 8 * cap].view(np.int64)
        self.x = block[8 * cap : 10 * cap].view(np.uint16)
        self.y = block[10 * cap : 12 * cap].view(np.uint16)
        self.p = block[12 * cap : 13 * cap].view(np.int8)
        self.used = 0
        # every slice handed out must reference the block itself (numpy collapses view bases), or the
        # reference count could not tell whether a batch still holds the memory
        self._countable = all(a.base is block for a in (self.t, self.x, self.y, self.p))

    def renew(self, slots: int) -> None:
        """Room for at least ``slots`` events from slot 0: the block itself when nothing else references it."""
        if slots <= self.capacity and self._countable and sys.getrefcount(self.block) <= _OWN_REFS:
            self.used = 0  # every batch that held a slice is gone: reuse the (cache- and page-warm) memory
            return
        self._use(np.empty(EVENT_BYTES * max(self.events, slots), np.uint8))


def run_scan(
    scan: Scan,
    arena: Arena,
    state: np.ndarray,
    buf: bytes | np.ndarray,
    start: int,
    size: int,
    time_base: int,
    width: int,
    height: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int] | None:
    """(x, y, t, p, dropped) of one scan written into ``arena``, or None for a malformed payload.

    ``buf`` is ``bytes`` or a C-contiguous uint8 array.  On None,
    ``state[OUT]`` and ``state[OUT + 1]`` locate the bad word (see
    :mod:`msg_adapters.kernels`); the carried state is then unchanged.
    """
    fn = scan.on_bytes if type(buf) is bytes else scan.on_array
    lo = arena.used
    n = fn(buf, start, size, time_base, width, height, state, arena.block, lo)
    if n < 0:
        # a token scan first asks for one slot per word, and a vector-heavy packet then for its exact count
        for _ in range(2):
            if n != NEED_SPACE:
                break
            arena.renew(int(state[OUT]))
            lo = 0
            n = fn(buf, start, size, time_base, width, height, state, arena.block, 0)
        if n == NEED_SPACE:
            msg = f"compiled scan still needs space after renewing its output block ({int(state[OUT])} slots)"
            raise RuntimeError(msg)
        if n < 0:
            return None
    hi = arena.used = lo + n  # the slices are handed out once: the next message writes after them
    return arena.x[lo:hi], arena.y[lo:hi], arena.t[lo:hi], arena.p[lo:hi], state.item(OUT + 1)
