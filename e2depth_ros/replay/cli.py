"""``e2depth replay BAG --checkpoint CKPT``: run a converted MVSEC bag through the pipeline and score it.

Prints a table of both metric flavours (``official``: evaluation.py quirks;
``metric``: NaN-safe standard definitions) for all valid pixels and the 10/20/30 m
cutoffs, and writes the whole result as JSON with ``--output``.  Exit code 1 with a
one-line message for a bad bag, a missing topic or a bad checkpoint.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from e2depth_ros.camera.cli import add_camera_arguments, camera_options
from e2depth_ros.errors import E2DepthError
from e2depth_ros.evaluation.bag import DEFAULT_DEPTH_TOPIC, DEFAULT_EVENTS_TOPIC
from e2depth_ros.evaluation.metrics import format_table
from e2depth_ros.evaluation.runtime import add_runtime_arguments, ground_config, hold_config, torch_threads
from e2depth_ros.replay.runner import SYNC_MODES, ReplayConfig, ReplayResult, replay_bag, save_predictions

__all__ = ["build_parser", "main", "report"]

log = logging.getLogger("e2depth.replay")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="e2depth replay", description=__doc__)
    p.add_argument(
        "bag", type=Path, help="rosbag2 directory, .mcap/.db3 file, ROS 1 .bag, or a simulator shard directory"
    )
    p.add_argument(
        "--gt-bag",
        type=Path,
        help="a second bag holding the depth topic, where the recording keeps it apart (MVSEC: *_gt next to *_data)",
    )
    p.add_argument("--checkpoint", type=Path, help="our or an official checkpoint (default: the shipped model)")
    p.add_argument("--events-topic", default=DEFAULT_EVENTS_TOPIC)
    p.add_argument("--depth-topic", default=DEFAULT_DEPTH_TOPIC)
    p.add_argument(
        "--sync",
        choices=SYNC_MODES,
        default="frames",
        help="frames: one window per GT frame (paper protocol); fixed: the node's 50 ms windows",
    )
    p.add_argument("--window-ms", type=float, default=50.0, help="window length for --sync fixed")
    p.add_argument(
        "--tolerance-ms",
        type=float,
        default=None,
        help="max |prediction - GT| stamp difference (default 1 ms frames, half a window fixed)",
    )
    p.add_argument("--crop-ymax", type=int, default=0, help="score only the top N rows (official --crop_ymax)")
    p.add_argument("--max-frames", type=int, default=0, help="stop after N scored frames (0 = whole bag)")
    add_camera_arguments(p)
    add_runtime_arguments(p)
    p.add_argument(
        "--ground-frame",
        default="",
        metavar="FRAME",
        help="a frame on the flat ground, z up (base_footprint): the ground scale's camera height and pitch "
        "from the bag's /tf_static, looked up to the events' frame_id (as the node's ground_frame)",
    )
    p.add_argument("--output", type=Path, help="write the result as JSON here")
    p.add_argument("--save-predictions", type=Path, help="write matched predictions and GT to this .npz")
    p.add_argument(
        "--video", type=Path, help="write an mp4 of every scored frame: events | prediction | ground truth | error"
    )
    p.add_argument("--frames", type=Path, metavar="DIR", help="write the same pictures as PNG files into DIR")
    p.add_argument("--fps", type=float, default=20.0, help="frame rate of --video (default 20, MVSEC's depth rate)")
    p.add_argument("--quiet", action="store_true", help="no table on stdout")
    return p


def report(result: ReplayResult) -> str:
    """Human-readable summary: counts and the metric table."""
    head = (
        f"bag {result.bag}{f' with ground truth from {result.gt_bag}' if result.gt_bag else ''} "
        f"({result.events_type}, sync {result.sync}): {result.messages} messages, "
        f"{result.events} events, {result.predictions} predictions, "
        f"{result.frames_scored}/{result.gt_frames} ground-truth frames scored "
        f"(unmatched GT {result.unmatched_gt}, max |offset| {result.max_abs_offset_ms:.3f} ms, "
        f"decode errors {result.decode_errors}), {result.wall_s:.1f} s"
    )
    cam = result.camera
    if cam:
        head += (
            f"\ncamera: {'canonical transform' if cam.get('applied') else 'no transform'}, input f "
            f"{cam.get('input_focal_px')} px ({cam.get('input_focal_source')}), canonical f "
            f"{cam.get('canonical_focal_px')} px, scale {cam.get('scale', 1.0):.4f}, network "
            f"{cam.get('network_resolution')}"
        )
    held = result.pipeline.get("windows_held", 0)
    hold = f"{held} of {result.predictions} windows held" if result.standstill_hold else "off"
    head += f"\nstandstill hold: {hold}"
    return head + "\n" + format_table(result.metrics)


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``e2depth replay`` / ``ros2 run e2depth_ros replay``."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s", stream=sys.stderr)
    try:
        from e2depth_ros.model import DepthEstimator
        from e2depth_ros.model.shipped import require_checkpoint

        args.checkpoint = require_checkpoint(args.checkpoint)
        estimator = DepthEstimator.from_checkpoint(args.checkpoint, device=args.device, precision=args.precision)
        config = ReplayConfig(
            events_topic=args.events_topic,
            depth_topic=args.depth_topic,
            sync=args.sync,
            window_ms=args.window_ms,
            tolerance_ms=args.tolerance_ms,
            crop_ymax=args.crop_ymax,
            max_frames=args.max_frames,
            keep_predictions=args.save_predictions is not None,
            standstill_hold=hold_config(args),
            ground=ground_config(args),
            ground_frame=args.ground_frame,
            ground_monotone_columns=args.monotone_columns,
            gt_bag=str(args.gt_bag) if args.gt_bag else None,
            **camera_options(args),
        )
        pictures = None
        if args.video or args.frames:
            from e2depth_ros.visualization import open_sinks
            from e2depth_ros.visualization.frames import ScoredFrameWriter

            enc = estimator.encoding
            pictures = ScoredFrameWriter(open_sinks(args.video, args.frames, args.fps), enc.min_depth, enc.max_depth)
        try:
            with torch_threads(args.threads):
                result = replay_bag(args.bag, estimator, config, on_frame=pictures)
        finally:
            if pictures is not None:
                pictures.close()
    except E2DepthError as err:
        print(f"e2depth replay: error: {err}", file=sys.stderr)
        return 1
    doc = {"checkpoint": str(args.checkpoint), **result.as_dict()}
    if args.output:
        args.output.parent.mkdir(parents=True, exist_ok=True)
        args.output.write_text(json.dumps(doc, indent=1))
    if args.save_predictions:
        save_predictions(result, args.save_predictions)
    if not args.quiet:
        print(report(result))
        if args.output:
            print(f"results written to {args.output}")
        for what, path in (("video", args.video), ("PNG frames", args.frames)):
            if path is not None:
                print(f"{what} of {pictures.count} scored frames written to {path}")
    if result.frames_scored == 0:
        print("e2depth replay: error: no ground-truth frame could be matched to a prediction", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
