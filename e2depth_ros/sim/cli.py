"""``e2depth simulate``: a DENSE-like synthetic event dataset with exact depth, on a CPU.

Writes ``OUT/{train,val,test}/seq_NNN/`` shards (and/or ``.../bag`` mcap bags) and
``OUT/dataset.json``.  The output depends only on the arguments and ``--seed``,
not on ``--workers``.  ``--config FILE`` generates several such datasets, one per
entry of the file's ``datasets`` mapping, into ``OUT/<name>/`` (the reproducible
recipe of a training set, e.g. ``params/sim_dataset.yaml``).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from pathlib import Path
from typing import TextIO

import numpy as np

from e2depth_ros.errors import E2DepthError
from e2depth_ros.sim.generate import DEFAULT_CONTRAST_RANGE, SequenceSpec, simulate_sequence
from e2depth_ros.sim.scene import LAYOUTS, LIGHTING, VARIETY_LEVELS, SceneConfig, camera_from_hfov
from e2depth_ros.sim.shards import SPLITS, write_sequence

__all__ = ["ProgressBar", "assign_splits", "build_parser", "main", "recipe_argvs", "select_datasets"]

log = logging.getLogger(__name__)

FIXTURE = {"width": 64, "height": 48, "seconds": 1.0, "texture_size": 128}
DEFAULTS = {"width": 346, "height": 260, "seconds": 10.0, "texture_size": 512}


class ProgressBar:
    """Plain-text progress bar on a stream (stderr); redraws at most every ``interval_s``."""

    def __init__(self, stream: TextIO, total_sequences: int, width: int = 30, interval_s: float = 0.25) -> None:
        self.stream = stream
        self.total_sequences = total_sequences
        self.width = width
        self.interval = interval_s
        self.start = time.monotonic()
        self._last = 0.0
        self.sequence = 0

    def update(self, done: int, total: int) -> None:
        now = time.monotonic()
        if done < total and now - self._last < self.interval:
            return
        self._last = now
        frac = (self.sequence + done / max(total, 1)) / self.total_sequences
        fill = round(frac * self.width)
        self.stream.write(
            f"\rsimulate [{'#' * fill}{'.' * (self.width - fill)}] {100 * frac:5.1f}% "
            f"seq {self.sequence + 1}/{self.total_sequences} render {done}/{total} {now - self.start:6.1f} s"
        )
        self.stream.flush()

    def finish(self) -> None:
        self.stream.write("\n")
        self.stream.flush()


def assign_splits(n: int) -> list[str]:
    """Split by sequence: ~10 % val and ~10 % test (at least one each from 3 sequences on), rest train."""
    if n < 3:
        return ["train", "val"][:n] if n == 2 else ["train"] * n
    n_eval = max(1, round(0.1 * n))
    return ["train"] * (n - 2 * n_eval) + ["val"] * n_eval + ["test"] * n_eval


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="e2depth simulate", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, required=True, help="output dataset directory (must be empty or absent)")
    p.add_argument(
        "--config", type=Path, help="YAML recipe: {seed: N, datasets: {name: {option: value, ...}}} -> OUT/<name>/"
    )
    p.add_argument(
        "--datasets",
        nargs="+",
        metavar="NAME",
        help="with --config: generate only these datasets of the recipe (e.g. to add one to existing data)",
    )
    p.add_argument("--sequences", type=int, default=None, help="sequence count (default 10; 3 with --fixture)")
    p.add_argument("--seconds", type=float, default=None, help="seconds per sequence (default 10; 1 with --fixture)")
    p.add_argument("--seed", type=int, default=0, help="dataset seed; sequence i uses SeedSequence([seed, i])")
    p.add_argument(
        "--first-index",
        type=int,
        default=0,
        help="index of the first sequence (re-render sequence i of a dataset, e.g. at another resolution)",
    )
    p.add_argument("--format", choices=("shards", "mcap", "both"), default="shards", help="what to write")
    p.add_argument(
        "--split",
        choices=("train", "val", "test"),
        default=None,
        help="put every sequence in this split (e.g. a validation-only dataset); default ~10 %% val, ~10 %% test",
    )
    p.add_argument("--width", type=int, default=None, help="image width in px (default 346; 64 with --fixture)")
    p.add_argument("--height", type=int, default=None, help="image height in px (default 260; 48 with --fixture)")
    focal = p.add_mutually_exclusive_group()
    focal.add_argument("--hfov", type=float, default=None, help="horizontal FOV in degrees (DENSE: 83); fixes f")
    focal.add_argument("--focal", type=float, default=None, help="focal length in px; default f ~ U(190, 230) * W/346")
    p.add_argument("--depth-rate", type=float, default=20.0, help="depth frame rate in Hz (20-30 typical)")
    p.add_argument("--speed", type=float, nargs=2, default=(3.0, 15.0), metavar=("MIN", "MAX"), help="ego speed m/s")
    p.add_argument("--no-stops", action="store_true", help="never stop the ego vehicle")
    p.add_argument("--lighting", choices=("random", *LIGHTING), default="random", help="lighting preset")
    p.add_argument("--layout", choices=("random", *LAYOUTS), default="street", help="street layout (scene type)")
    p.add_argument(
        "--camera-height", type=float, nargs=2, default=(1.2, 1.8), metavar=("MIN", "MAX"), help="camera height in m"
    )
    p.add_argument(
        "--variety",
        type=int,
        nargs="?",
        const=1,
        default=0,
        choices=VARIETY_LEVELS,
        help="1 (the bare flag): wider draws (heading wiggle, camera pitch, hot pixels, refractory spread, "
        "threshold drift); 2: also cross streets, highways, right turns, crawling and long stops",
    )
    p.add_argument(
        "--contrast",
        type=float,
        nargs=2,
        default=None,
        metavar=("CPOS", "CNEG"),
        help="fixed contrast thresholds (log units); default drawn per sequence",
    )
    p.add_argument(
        "--contrast-range",
        type=float,
        nargs=2,
        default=DEFAULT_CONTRAST_RANGE,
        metavar=("LOW", "HIGH"),
        help="range of the per-sequence draw of C+ (log units; C- = C+ * U(0.8, 1.25)); default %(default)s",
    )
    p.add_argument("--no-noise", action="store_true", help="no shot noise, leak or refractory period")
    p.add_argument("--max-px-per-step", type=float, default=2.0, help="image motion bound per render step (px)")
    p.add_argument(
        "--motion-percentile", type=float, default=95.0, help="percentile of pixel motion held to that bound"
    )
    p.add_argument("--min-substeps", type=int, default=20, help="renders per depth interval, lower bound")
    p.add_argument("--max-substeps", type=int, default=60, help="renders per depth interval, upper bound")
    p.add_argument("--supersample", type=int, default=1, help="s x s samples per pixel (geometry anti-aliasing)")
    p.add_argument(
        "--event-packets", action="store_true", help="mcap: also write /event_camera/events EventPacket (libcaer_cmp)"
    )
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        help="render processes (default: min(2, CPUs); 1 for images under 128x96, where start-up dominates)",
    )
    p.add_argument("--fixture", action="store_true", help="tiny test data: 64x48, 1 s, 3 sequences")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def _specs(args: argparse.Namespace) -> list[SequenceSpec]:
    base = FIXTURE if args.fixture else DEFAULTS
    width = args.width or base["width"]
    height = args.height or base["height"]
    seconds = args.seconds or base["seconds"]
    n = args.sequences if args.sequences is not None else (3 if args.fixture else 10)
    if n < 1 or args.first_index < 0:
        msg = f"--sequences must be >= 1 and --first-index >= 0, got {n} and {args.first_index}"
        raise E2DepthError(msg)
    focal = args.focal
    if args.hfov is not None:
        focal = camera_from_hfov(width, height, args.hfov).fx
    scene = SceneConfig(
        texture_size=base["texture_size"],
        lighting=args.lighting,
        layout=args.layout,
        camera_height_m=tuple(args.camera_height),
        variety=args.variety,
    )
    return [
        SequenceSpec(
            index=args.first_index + i,
            seed=args.seed,
            seconds=seconds,
            width=width,
            height=height,
            focal_px=focal,
            depth_rate_hz=args.depth_rate,
            speed_range=tuple(args.speed),
            stops=not args.no_stops,
            scene=scene,
            contrast=tuple(args.contrast) if args.contrast else None,
            contrast_range=tuple(args.contrast_range),
            noise=not args.no_noise,
            max_px_per_step=args.max_px_per_step,
            motion_percentile=args.motion_percentile,
            min_substeps=args.min_substeps,
            max_substeps=args.max_substeps,
            supersample=args.supersample,
            variety=args.variety,
        )
        for i in range(n)
    ]


def run(args: argparse.Namespace) -> dict:
    """Generate the dataset described by parsed ``args``; returns the dataset.json content."""
    from e2depth_ros.sim.bag_writer import write_bag

    specs = _specs(args)
    out: Path = args.out
    if out.exists() and any(out.iterdir()):
        msg = f"{out}: output directory is not empty"
        raise E2DepthError(msg)
    splits = [args.split] * len(specs) if args.split else assign_splits(len(specs))
    workers = args.workers
    if workers is None:
        small = specs[0].width * specs[0].height < 128 * 96
        workers = 1 if small else min(2, os.cpu_count() or 1)
    bar = None if args.quiet else ProgressBar(sys.stderr, len(specs))
    entries = []
    for spec, split in zip(specs, splits, strict=True):
        t0 = time.monotonic()
        sim = simulate_sequence(spec, workers=workers, progress=bar.update if bar else None)
        seq_dir = out / split / f"seq_{spec.index:03d}"
        meta = {**sim.meta, "split": split, "frame_id": "davis_left_optical"}
        if args.format in ("shards", "both"):
            write_sequence(seq_dir, sim.events, sim.depth_m, sim.stamps_ns, meta)
        if args.format in ("mcap", "both"):
            seq_dir.mkdir(parents=True, exist_ok=True)
            rng = np.random.default_rng(np.random.SeedSequence([spec.seed, spec.index, 1]))
            write_bag(
                seq_dir / "bag", sim.events, sim.depth_m, sim.stamps_ns, meta, rng, event_packets=args.event_packets
            )
            if args.format == "mcap":
                (seq_dir / "meta.json").write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
        entries.append(
            {
                "name": seq_dir.name,
                "split": split,
                "path": str(seq_dir.relative_to(out)),
                "num_events": meta["num_events"],
                "frames": len(sim.stamps_ns),
                "lighting": meta["lighting"],
                "layout": meta["layout"],
                "seconds": spec.seconds,
            }
        )
        log.info(
            "%s: %d events, %d frames in %.1f s", seq_dir, meta["num_events"], len(sim.stamps_ns), time.monotonic() - t0
        )
        if bar:
            bar.sequence += 1
    if bar:
        bar.finish()
    dataset = {
        "generator": "e2depth_ros.sim",
        "seed": args.seed,
        "format": args.format,
        "splits": {s: [e["name"] for e in entries if e["split"] == s] for s in SPLITS},
        "sequences": entries,
        "depth": {"units": "m", "along": "optical Z", "max_depth_m": 80.0, "sky": "NaN", "beyond_max": "clipped to 80"},
        "events": {"t": "int64 ns, absolute (epoch 1.5e9 s)", "p": "int8 +/-1", "window": "(prev stamp, stamp]"},
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / "dataset.json").write_text(json.dumps(dataset, indent=2) + "\n")
    return dataset


def recipe_argvs(path: Path, out: Path, extra: list[str]) -> dict[str, list[str]]:
    """``--config`` file -> {dataset name: simulate argv} (``extra``: options given on the command line).

    Keys are option names with ``_`` for ``-``; ``true`` is a flag, a list gives several values.
    """
    import yaml

    try:
        doc = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as err:
        msg = f"{path}: cannot read the simulate recipe: {err}"
        raise E2DepthError(msg) from err
    if not isinstance(doc, dict) or not isinstance(doc.get("datasets"), dict) or not doc["datasets"]:
        msg = f"{path}: a recipe needs a non-empty 'datasets' mapping of name -> options"
        raise E2DepthError(msg)
    known = {a.dest for a in build_parser()._actions}
    argvs = {}
    for name, options in doc["datasets"].items():
        options = {"seed": doc.get("seed", 0), **(options or {})}
        argv = ["--out", str(out / str(name))]
        for key, value in options.items():
            if key not in known or key in ("out", "config"):
                msg = f"{path}: dataset {name!r} has unknown option {key!r}"
                raise E2DepthError(msg)
            flag = "--" + key.replace("_", "-")
            if value is True:
                argv.append(flag)
            elif isinstance(value, list):
                argv += [flag, *map(str, value)]
            elif value is not False and value is not None:
                argv += [flag, str(value)]
        argvs[str(name)] = argv + extra
    return argvs


def select_datasets(argvs: dict[str, list[str]], names: list[str] | None) -> dict[str, list[str]]:
    """The recipe entries named by ``--datasets`` (all when None); an unknown name is an error, not a no-op."""
    if names is None:
        return argvs
    unknown = [n for n in names if n not in argvs]
    if unknown:
        msg = f"--datasets: {', '.join(unknown)} not in the recipe (it has {', '.join(argvs)})"
        raise E2DepthError(msg)
    return {n: argvs[n] for n in argvs if n in names}


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``e2depth simulate``; returns the exit status."""
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        if args.config is not None:
            extra = [a for a in ("--quiet",) if getattr(args, a[2:])]
            if args.workers is not None:
                extra += ["--workers", str(args.workers)]
            selected = select_datasets(recipe_argvs(args.config, args.out, extra), args.datasets)
            for i, (name, sub) in enumerate(selected.items(), 1):
                if not args.quiet:  # progress, like the bar below it: not a warning
                    print(f"e2depth simulate: dataset {name} ({i}/{len(selected)}) of {args.config}", file=sys.stderr)
                run(build_parser().parse_args(sub))
            return 0
        if args.datasets is not None:
            msg = "--datasets selects entries of a --config recipe"
            raise E2DepthError(msg)
        run(args)
    except (E2DepthError, ValueError) as exc:
        print(f"e2depth simulate: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
