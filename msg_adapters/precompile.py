"""``python -m msg_adapters.precompile``: fill numba's disk cache with every compiled scan (a setup step).

Why: the first compile of the scans takes 15 to 40 s; done once at setup, no
test, node or replay process pays it.  Idempotent: with a filled cache the
scans load in about a second.  The cache files of earlier kernel sources are
removed.  ``--check`` fails (exit 1) unless every scan loads from the cache
without compiling, which is what a fresh process after setup must see.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time

from msg_adapters import backend

__all__ = ["main"]

log = logging.getLogger("msg_adapters.precompile")


def _counts(scan: backend.Scan) -> tuple[int, int]:
    """(overloads loaded from the disk cache, overloads compiled) in this process."""
    stats = scan.dispatcher.stats
    return sum(stats.cache_hits.values()), sum(stats.cache_misses.values())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m msg_adapters.precompile", description=__doc__.split("\n\n")[0])
    parser.add_argument("--check", action="store_true", help="fail unless every scan loads from the cache")
    parser.add_argument("--keep-stale", action="store_true", help="do not remove cache files of older sources")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if not backend.enabled():
        print("precompile: the compiled scans are off (numba missing or E2DEPTH_NO_NUMBA set); nothing to do")
        return 0
    start = time.perf_counter()
    backend.warmup()
    seconds = time.perf_counter() - start
    scans = {name: backend.scan(name) for names in backend.SCANS_BY_TYPE.values() for name in names}
    counts = {name: _counts(scan) for name, scan in scans.items()}
    compiled = sorted(name for name, (_, misses) in counts.items() if misses)
    kernels = backend.kernels()
    folders = {str(kernels.cache_files(scan.dispatcher)[0]) for scan in scans.values()}
    removed = [] if args.keep_stale else kernels.prune_cache([scan.dispatcher for scan in scans.values()])
    print(
        f"precompile: {len(scans)} scans ready in {seconds:.1f} s "
        f"({len(compiled)} compiled: {', '.join(compiled) or 'none'}; cache {', '.join(sorted(folders))}; "
        f"{len(removed)} stale cache files removed)"
    )
    if args.check and compiled:
        print(f"precompile: {', '.join(compiled)} compiled instead of loading from the disk cache", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
