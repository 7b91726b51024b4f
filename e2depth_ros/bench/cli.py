"""``e2depth bench [--json] [--quick] [--only SECTION ...]``."""

from __future__ import annotations

import argparse
import importlib
import json
import logging
import platform
import sys

import numpy as np

__all__ = ["SECTIONS", "main"]

#: section name -> module exposing ``run(quick: bool) -> list[Result]``
SECTIONS: dict[str, str] = {
    "ingest": "e2depth_ros.bench.ingest",
    "model": "e2depth_ros.bench.model",
    "node": "e2depth_ros.bench.node",
    "train": "e2depth_ros.bench.train",
}

log = logging.getLogger("e2depth.bench")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="e2depth bench", description=__doc__)
    parser.add_argument("--json", action="store_true", help="print one JSON document instead of text lines")
    parser.add_argument("--quick", action="store_true", help="smaller sizes and fewer repeats (smoke run)")
    parser.add_argument("--only", nargs="+", choices=sorted(SECTIONS), help="run only these sections")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s", stream=sys.stderr)

    results = []
    for name in args.only or list(SECTIONS):
        module = importlib.import_module(SECTIONS[name])
        for result in module.run(quick=args.quick):
            results.append(result)
            if not args.json:
                print(result.line(), flush=True)
    if args.json:
        doc = {
            "machine": {"platform": platform.platform(), "processor": platform.processor(), "numpy": np.__version__},
            "results": [r.as_dict() for r in results],
        }
        print(json.dumps(doc, indent=1))
    return 0
