"""``e2depth evaluate DATASET|BAG ...``: score a checkpoint on many sequences, per condition.

Every sequence is replayed as ``e2depth replay`` does (one window per ground-truth
frame by default, the canonical camera from the bag's camera_info, metric flavour),
next to a constant-depth baseline scored on the same frames.  The table gives the mean
over sequences per lighting condition (or layout, or dataset) and over all, with the
paper's DENSE Town10 level below, then the model's scores on the frames where the
camera moves and where it stands still (read off the ground truth,
:mod:`~e2depth_ros.evaluation.standstill`); ``--output`` writes every sequence's full
metrics as JSON.  This is how the model cards' tables are made.  Exit code 1 with a one-line
message for a bad dataset, bag or checkpoint, or a sequence with no frame scored.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from dataclasses import asdict, replace
from pathlib import Path

from e2depth_ros.camera.cli import add_camera_arguments, camera_options
from e2depth_ros.errors import ConfigError, E2DepthError
from e2depth_ros.evaluation.runtime import add_runtime_arguments, ground_config, hold_config, torch_threads
from e2depth_ros.evaluation.sequences import SPLITS, UNKNOWN, EvalSequence, find_sequences
from e2depth_ros.evaluation.standstill import MOTION_STATES, MotionScores
from e2depth_ros.evaluation.summary import (
    DEFAULT_CONSTANT_M,
    SUMMARY_KEYS,
    ConstantBaseline,
    format_groups,
    group_means,
    headline,
    markdown_groups,
)
from e2depth_ros.ground_scale import GroundScaleConfig
from e2depth_ros.standstill_hold import HoldConfig

__all__ = ["build_parser", "evaluate", "main"]

log = logging.getLogger("e2depth.evaluate")

GROUP_KEYS = ("lighting", "layout", "dataset")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="e2depth evaluate", description=__doc__)
    p.add_argument(
        "paths",
        nargs="+",
        type=Path,
        metavar="DATASET|BAG",
        help="simulated dataset directories (with dataset.json and bags) or bags",
    )
    p.add_argument("--checkpoint", type=Path, help="our or an official checkpoint (default: the shipped model)")
    p.add_argument("--split", choices=SPLITS, default="test", help="sequences of a dataset to score (default test)")
    p.add_argument("--group-by", choices=GROUP_KEYS, default="lighting", help="rows of the table (default lighting)")
    p.add_argument(
        "--constant-m",
        type=float,
        default=DEFAULT_CONSTANT_M,
        help=f"depth of the constant baseline in metres (default {DEFAULT_CONSTANT_M}: the shipped card's)",
    )
    p.add_argument("--sync", choices=("frames", "fixed"), default="frames", help="as e2depth replay (default frames)")
    p.add_argument("--max-frames", type=int, default=0, help="score at most N frames per sequence (0 = all)")
    add_camera_arguments(p)
    add_runtime_arguments(p)
    p.add_argument(
        "--ground-from-meta",
        action="store_true",
        help="ground scale with each simulated sequence's own camera height and mounting pitch (its meta.json)",
    )
    p.add_argument("--output", type=Path, help="write every sequence's metrics and the groups as JSON here")
    p.add_argument("--markdown", type=Path, help="write the group table as Markdown here (for a model card)")
    p.add_argument("--quiet", action="store_true", help="no tables on stdout")
    return p


def evaluate(
    sequences: list[EvalSequence],
    estimator: object,
    *,
    constant_m: float,
    sync: str = "frames",
    max_frames: int = 0,
    hold: HoldConfig | None = None,
    ground: GroundScaleConfig | None = None,
    ground_from_meta: bool = False,
    monotone_columns: bool = True,
    camera: dict | None = None,
) -> list[dict]:
    """Replay and score each sequence; one row per sequence with its ``model``, ``constant`` and ``motion`` values.

    ``hold``: the standstill hold stage's settings (None = every window steps the network).
    ``ground``: the ground scale stage's (None = off); ``ground_from_meta`` gives it each
    sequence's own recorded camera height and mounting pitch instead (simulated sequences), with
    the street prior ``monotone_columns``.  ``camera``: the canonical-camera fields of
    :class:`~e2depth_ros.replay.runner.ReplayConfig` (:func:`~e2depth_ros.camera.cli.camera_options`),
    the same for every sequence; by default each sequence's own camera_info against the checkpoint's camera.
    """
    from e2depth_ros.replay.runner import ReplayConfig, replay_bag

    config = ReplayConfig(sync=sync, max_frames=max_frames, standstill_hold=hold, ground=ground, **(camera or {}))
    rows = []
    for seq in sequences:
        if ground_from_meta:
            config = replace(config, ground=_recorded_ground(seq, monotone_columns))
        baseline = ConstantBaseline(constant_m, max_depth=estimator.encoding.max_depth)
        motion = MotionScores(max_depth=estimator.encoding.max_depth)

        def on_frame(match, _events, baseline=baseline, motion=motion) -> None:
            baseline.add(match.gt_m)
            motion.add(match.pred_m, match.gt_m)

        result = replay_bag(seq.bag, estimator, config, on_frame=on_frame)
        if result.frames_scored == 0:
            msg = f"{seq.name}: no ground-truth frame could be matched to a prediction ({seq.bag})"
            raise E2DepthError(msg)
        rows.append(
            {
                "name": seq.name,
                "bag": str(seq.bag),
                "dataset": seq.dataset,
                "lighting": seq.lighting,
                "layout": seq.layout,
                "mean_speed_mps": seq.mean_speed_mps,
                "input_focal_px": result.camera.get("input_focal_px"),
                "canonical_applied": result.camera.get("applied"),
                "network_resolution": result.camera.get("network_resolution"),
                "frames_scored": result.frames_scored,
                "windows_held": result.pipeline.get("windows_held", 0),
                "ground_scale": result.ground_scale,
                "model": headline(result.metrics),
                "constant": baseline.result(),
                "motion": motion.result(),
                "metrics": result.metrics,
            }
        )
        log.info("%s: abs_rel %.3f delta1 %.3f", seq.name, rows[-1]["model"]["abs_rel"], rows[-1]["model"]["delta1"])
    return rows


def _recorded_ground(seq: EvalSequence, monotone_columns: bool) -> GroundScaleConfig:
    """The ground scale of a simulated sequence's own camera (its ``meta.json``); ConfigError without one."""
    if seq.camera_height_m is None:
        msg = f"{seq.name}: --ground-from-meta needs the camera height in its meta.json, which has none"
        raise ConfigError(msg)
    return GroundScaleConfig(
        camera_height_m=seq.camera_height_m, pitch_deg=seq.camera_pitch_deg or 0.0, monotone_columns=monotone_columns
    )


def _sequence_table(rows: list[dict]) -> str:
    keys = ("abs_rel", "rmse", "delta1")
    head = f"{'sequence':<28} {'lighting':<8} {'layout':<8} {'frames':>6} " + " ".join(f"{k:>8}" for k in keys)
    head += "  constant: " + " ".join(f"{k:>8}" for k in keys)
    lines = [head, "-" * len(head)]
    for r in rows:
        model = " ".join(f"{r['model'][k]:>8.3f}" for k in keys)
        const = " ".join(f"{r['constant'][k]:>8.3f}" for k in keys)
        lines.append(
            f"{r['name']:<28} {r['lighting']:<8} {r['layout']:<8} {r['frames_scored']:>6} {model}  {'':>9} {const}"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``e2depth evaluate`` / ``ros2 run e2depth_ros evaluate``."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s", stream=sys.stderr)
    try:
        if args.max_frames < 0:
            msg = f"--max-frames must be >= 0, got {args.max_frames}"
            raise E2DepthError(msg)
        ConstantBaseline.check(args.constant_m)
        sequences = find_sequences(args.paths, args.split)
        from e2depth_ros.model import DepthEstimator
        from e2depth_ros.model.shipped import require_checkpoint

        args.checkpoint = require_checkpoint(args.checkpoint)
        hold = hold_config(args)
        camera = camera_options(args)
        estimator = DepthEstimator.from_checkpoint(args.checkpoint, device=args.device, precision=args.precision)
        with torch_threads(args.threads):
            rows = evaluate(
                sequences,
                estimator,
                constant_m=args.constant_m,
                sync=args.sync,
                max_frames=args.max_frames,
                hold=hold,
                ground=ground_config(args),
                ground_from_meta=args.ground_from_meta,
                monotone_columns=args.monotone_columns,
                camera=camera,
            )
    except E2DepthError as err:
        print(f"e2depth evaluate: error: {err}", file=sys.stderr)
        return 1
    key = args.group_by
    groups = {column: group_means((r[key] or UNKNOWN, r[column]) for r in rows) for column in ("model", "constant")}
    # a sequence without a stop has no still frame: it is left out of the still means, not averaged in as NaN
    motion = {
        state: group_means((r[key] or UNKNOWN, r["motion"][state]) for r in rows if r["motion"][state]["frames"])
        for state in MOTION_STATES
    }
    doc = {
        "checkpoint": str(args.checkpoint),
        "precision": estimator.precision,
        "split": args.split,
        "sync": args.sync,
        "constant_m": args.constant_m,
        "standstill_hold": None if hold is None else asdict(hold),
        "ground_from_meta": args.ground_from_meta,
        "camera": camera,
        "group_by": key,
        "summary_keys": list(SUMMARY_KEYS),
        "groups": groups,
        "motion_groups": motion,
        "sequences": rows,
    }
    if args.output:
        args.output.parent.mkdir(parents=True, exist_ok=True)
        args.output.write_text(json.dumps(doc, indent=1))
    columns = {"model": groups["model"], f"constant {args.constant_m:g} m": groups["constant"]}
    # one table per state: each counts its own sequences
    motion_tables = [{f"model, {state} frames": motion[state]} for state in MOTION_STATES if motion[state]]
    if args.markdown:
        args.markdown.parent.mkdir(parents=True, exist_ok=True)
        tables = [markdown_groups(columns), *(markdown_groups(t) for t in motion_tables)]
        args.markdown.write_text("\n\n".join(tables) + "\n")
    if not args.quiet:
        print(_sequence_table(rows) + "\n")
        print(f"mean over sequences by {key}; constant = {args.constant_m:g} m everywhere")
        print(format_groups(columns))
        for table in motion_tables:
            print("\n" + format_groups(table, paper=False))
        if args.output:
            print(f"results written to {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
