"""How the offline drivers run the network: their shared options, and torch settings scoped to a run."""

from __future__ import annotations

import argparse
from collections.abc import Iterator
from contextlib import contextmanager

from e2depth_ros.ground_scale import GroundScaleConfig
from e2depth_ros.standstill_hold import HoldConfig

__all__ = ["add_runtime_arguments", "ground_config", "hold_config", "torch_threads"]


def add_runtime_arguments(parser: argparse.ArgumentParser) -> None:
    """``--precision``, ``--device``, ``--threads``, the standstill hold and the ground scale (replay, evaluate)."""
    parser.add_argument(
        "--precision", default="fp32", help="fp32 (reference), auto (by CPU features, as the node) or a fast path"
    )
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=0, help="torch CPU threads (0 = torch default)")
    defaults = HoldConfig()
    hold = parser.add_argument_group("standstill hold (as the node's standstill_hold parameters)")
    hold.add_argument(
        "--standstill-hold",
        choices=("on", "off"),
        default="on",
        help="on (default, as the node): repeat the last depth while the events fall to noise; off: step every window",
    )
    hold.add_argument("--hold-ratio", type=float, default=defaults.ratio, help="share of the recent motion level")
    hold.add_argument(
        "--hold-max-fraction", type=float, default=defaults.max_fraction, help="share of structured events"
    )
    hold.add_argument(
        "--hold-deep-ratio",
        type=float,
        default=defaults.deep_ratio,
        help="below this share of the motion level a window is quiet whatever its structured share",
    )
    hold.add_argument("--hold-max-s", type=float, default=defaults.max_hold_s, help="longest hold in seconds")
    ground = parser.add_argument_group("ground scale (as the node's ground_camera_* parameters)")
    ground.add_argument(
        "--camera-height-m",
        type=float,
        default=0.0,
        help="the camera's height above a flat ground: rescale the depth to it (0 = off, the default)",
    )
    ground.add_argument(
        "--camera-pitch-deg", type=float, default=0.0, help="the optical axis' angle above the horizon (down < 0)"
    )
    ground.add_argument(
        "--no-monotone-columns",
        dest="monotone_columns",
        action="store_false",
        help="with a camera height: leave out the street prior that near depth never falls up a column (overhangs)",
    )


def hold_config(args: argparse.Namespace) -> HoldConfig | None:
    """The hold settings of :func:`add_runtime_arguments`'s options; None with ``--standstill-hold off``.

    Raises ConfigError for values outside their ranges.
    """
    if args.standstill_hold == "off":
        return None
    return HoldConfig(
        ratio=args.hold_ratio,
        max_fraction=args.hold_max_fraction,
        deep_ratio=args.hold_deep_ratio,
        max_hold_s=args.hold_max_s,
    )


def ground_config(args: argparse.Namespace) -> GroundScaleConfig | None:
    """The ground scale settings of :func:`add_runtime_arguments`'s options; None without a camera height.

    Raises ConfigError for values outside their ranges.
    """
    return GroundScaleConfig.for_mounting(
        args.camera_height_m, args.camera_pitch_deg, monotone_columns=args.monotone_columns
    )


@contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """Run the block with ``n`` intra-op CPU threads (0 = leave as is), then restore.

    On a shared 2-core machine one thread was tens of times faster than two under load
    (spin-waiting threads oversubscribe the cores), so tests and smoke runs use 1.
    """
    import torch  # here, so that the CLIs' --help does not wait for it

    before = torch.get_num_threads()
    if n > 0:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)
