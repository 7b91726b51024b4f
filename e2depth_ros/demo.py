"""``e2depth demo``: the built-in end-to-end run (what ``make demo`` starts).

1. simulate a short DENSE-like sequence as an MVSEC-layout mcap bag (``e2depth simulate``,
   346 x 260 with f ~ 190-230 px by default, like a DAVIS346);
2. replay it through the node's pipeline (decode -> 50 ms-style windows -> canonical camera ->
   voxels -> recurrent network -> depth back at the sensor's size) with the shipped model
   from ``models/`` (random weights, said loudly, when there is none);
3. print the paper's metrics next to a trivial constant-depth baseline, draw one frame
   (events | prediction | ground truth | error, colour bar in metres) and say where
   every output went.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

import numpy as np

from e2depth_ros.errors import E2DepthError
from e2depth_ros.model.shipped import shipped_checkpoint

__all__ = ["find_shipped_model", "main"]

log = logging.getLogger("e2depth.demo")


_BANNER = """
!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!
!!  NO SHIPPED MODEL: running the pipeline with RANDOM WEIGHTS.            !!
!!  The depth maps and the metrics below are meaningless (smoke run only). !!
!!  Train one with `e2depth train` or pass --checkpoint.                   !!
!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!
"""


def find_shipped_model() -> Path | None:
    """The shipped model (installed share directory, then the source tree)."""
    return shipped_checkpoint()


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="e2depth demo", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--out", type=Path, default=Path("demo_out"), help="output directory (default ./demo_out)")
    p.add_argument("--seconds", type=float, default=2.0, help="simulated seconds")
    p.add_argument("--width", type=int, default=346, help="sensor width in px (default: a DAVIS346)")
    p.add_argument("--height", type=int, default=260, help="sensor height in px (default: a DAVIS346)")
    p.add_argument("--seed", type=int, default=7, help="simulator seed")
    p.add_argument("--checkpoint", type=Path, help="use this checkpoint instead of the shipped model")
    p.add_argument("--random-weights", action="store_true", help="ignore the shipped model")
    p.add_argument("--threads", type=int, default=0, help="torch CPU threads (0 = torch default)")
    p.add_argument("--sync", choices=("frames", "fixed"), default="frames", help="replay synchronisation")
    return p


def _simulate(out: Path, args: argparse.Namespace) -> Path:
    """Run the simulator CLI and return the bag it wrote."""
    from e2depth_ros.sim.cli import main as simulate

    bags = sorted(out.glob("**/metadata.yaml")) or sorted(out.glob("**/*.mcap"))
    if not bags:
        argv = [
            "--out",
            str(out),
            "--sequences",
            "1",
            "--seconds",
            f"{args.seconds:g}",
            "--seed",
            str(args.seed),
            "--format",
            "mcap",
            "--width",
            str(args.width),
            "--height",
            str(args.height),
        ]
        code = simulate(argv)
        if code != 0:
            msg = f"the simulator failed (exit code {code}) with arguments {argv}"
            raise E2DepthError(msg)
        bags = sorted(out.glob("**/metadata.yaml")) or sorted(out.glob("**/*.mcap"))
    else:
        print(f"reusing the simulated bag in {out} (delete it to simulate again)")
    if not bags:
        msg = f"the simulator wrote no bag under {out}"
        raise E2DepthError(msg)
    return bags[0].parent if bags[0].name == "metadata.yaml" else bags[0]


def _estimator(args: argparse.Namespace):
    from e2depth_ros.model import DepthEstimator, E2DepthNet, ModelConfig

    path = None if args.random_weights else (args.checkpoint or find_shipped_model())
    if path is not None:
        return DepthEstimator.from_checkpoint(path), str(path)
    print(_BANNER, flush=True)
    import torch

    torch.manual_seed(0)
    return DepthEstimator(E2DepthNet(ModelConfig(base_num_channels=8))), "RANDOM WEIGHTS (base 8, seed 0)"


def _baseline(result) -> dict:
    """Metrics of a constant prediction equal to the median valid GT depth of the bag."""
    from e2depth_ros.evaluation.metrics import MetricAccumulator

    gts = [m.gt_m for m in result.predictions_kept]
    valid = np.concatenate([g[np.isfinite(g)] for g in gts]) if gts else np.zeros(0)
    median = float(np.median(valid)) if valid.size else float("nan")
    accs = {f: MetricAccumulator(f) for f in ("official", "metric")}
    for g in gts:
        for acc in accs.values():
            acc.add(np.full_like(g, median), g)
    return {"median_depth_m": median, **{f: acc.result() for f, acc in accs.items()}}


def _draw_strip(scored: list, estimator, path: Path) -> Path | None:
    """The middle scored frame as one picture (None when nothing was scored)."""
    from e2depth_ros.visualization.frames import ScoredFrameWriter
    from e2depth_ros.visualization.writers import save_png

    if not scored:
        return None
    index = len(scored) // 2
    writer = ScoredFrameWriter([], estimator.encoding.min_depth, estimator.encoding.max_depth)
    return save_png(path, writer.render(*scored[index], index))


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``e2depth demo``."""
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(name)s: %(message)s", stream=sys.stderr)
    from e2depth_ros.evaluation.metrics import format_table
    from e2depth_ros.evaluation.runtime import torch_threads
    from e2depth_ros.replay.cli import report
    from e2depth_ros.replay.runner import ReplayConfig, replay_bag, save_predictions

    t0 = time.perf_counter()
    out = args.out
    try:
        out.mkdir(parents=True, exist_ok=True)
        print(
            f"[1/3] simulating {args.seconds:g} s at {args.width}x{args.height} px into {out / 'sim'} ...", flush=True
        )
        bag = _simulate(out / "sim", args)
        estimator, model_desc = _estimator(args)
        print(f"[2/3] replaying {bag} with {model_desc} (sync {args.sync}) ...", flush=True)
        scored: list = []
        with torch_threads(args.threads):
            result = replay_bag(
                bag,
                estimator,
                ReplayConfig(sync=args.sync, keep_predictions=True),
                on_frame=lambda match, events: scored.append((match, events)),
            )
        strip = _draw_strip(scored, estimator, out / "depth_strip.png")
    except E2DepthError as err:
        print(f"e2depth demo: error: {err}", file=sys.stderr)
        return 1
    baseline = _baseline(result)
    print("[3/3] results")
    print(report(result))
    print(f"\nbaseline: constant {baseline['median_depth_m']:.2f} m (median GT depth) for every pixel")
    print(format_table({f: baseline[f] for f in ("official", "metric")}))
    if "RANDOM" in model_desc:
        print("\n(random weights: the network rows above are NOT a trained model)")
    doc = {"bag": str(bag), "model": model_desc, "replay": result.as_dict(), "baseline": baseline}
    (out / "results.json").write_text(json.dumps(doc, indent=1))
    npz = save_predictions(result, out / "predictions.npz")
    print(f"\noutputs: bag {bag}\n         metrics {out / 'results.json'}\n         depth maps {npz}")
    if strip is not None:
        print(f"         picture {strip}")
    print(f"done in {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
