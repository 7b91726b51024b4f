"""``e2depth predict``: run a checkpoint statefully over voxel grids or event windows, write an ``.npz``.

``--voxels V.npy``: (T, B, H, W) normalised voxel grids, fed as they are.
``--events E0.npy E1.npy ...``: one window per file, an (N, 4) array of ``t``
(seconds, float64), ``x``, ``y``, ``p`` (0/1) as in the official event files;
each window is voxelized (first/last event time scaling, bilinear in time) and
normalised, as the official inference does.  The output has ``log_depth``
(T, H, W float32 in (0, 1)), ``depth_m`` (T, H, W float32, metres) and, with
``--events``, the ``voxels`` used.  With ``--events`` and ``--focal-px``, windows go
through the canonical-camera stage (voxels at the network's size, depth back at the
sensor's); ``--voxels`` are fed as they are, so the transform cannot apply to them.
``--png DIR`` also writes one picture per window (events | prediction, colour bar in metres).
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from e2depth_ros.camera.cli import add_camera_arguments
from e2depth_ros.errors import E2DepthError

if TYPE_CHECKING:
    from e2depth_ros.camera import CanonicalCamera
    from e2depth_ros.model.estimator import DepthEstimator

__all__ = ["events_file_to_voxels", "main", "predict_sequence", "write_pictures"]

log = logging.getLogger("e2depth.predict")


def events_file_to_voxels(
    path: str | Path, num_bins: int, height: int, width: int, camera: CanonicalCamera | None = None
) -> np.ndarray:
    """One official-style event window file -> normalised voxel grid (num_bins, H, W) float32.

    With ``camera``, the grid is the canonical camera's (network size).

    Raises:
        DecodeError: the file is not an (N, 4) numeric array.
    """
    from e2depth_ros.errors import DecodeError
    from e2depth_ros.events.voxel_grid import events_to_voxel_grid, normalize_voxel_grid

    try:
        events = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as err:
        msg = f"{path}: cannot read event window: {err}"
        raise DecodeError(msg) from err
    if events.ndim != 2 or events.shape[1] != 4 or not np.issubdtype(events.dtype, np.number):
        msg = f"{path}: event window must be a numeric (N, 4) array [t, x, y, p], got {events.dtype} {events.shape}"
        raise DecodeError(msg)
    t, x, y, p = (events[:, i] for i in range(4))
    if camera is not None:
        grid, dropped = events_to_voxel_grid(
            x, y, t.astype(np.float64), p, num_bins, camera.network_width, camera.network_height, pixel_map=camera
        )
    else:
        grid, dropped = events_to_voxel_grid(x, y, t.astype(np.float64), p, num_bins, width, height)
    if dropped:
        log.warning("%s: %d events outside the %dx%d sensor dropped", path, dropped, width, height)
    return normalize_voxel_grid(grid)


def predict_sequence(
    estimator: DepthEstimator, voxels: np.ndarray, camera: CanonicalCamera | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Step a :class:`DepthEstimator` over (T, B, h, w) from a fresh state -> (log_depth, depth_m), (T, H, W).

    With ``camera`` the grids are the canonical camera's and the outputs are mapped back to the sensor.
    """
    estimator.reset()
    log_depth = np.stack([estimator.step(voxel)[0] for voxel in voxels]).astype(np.float32)
    if camera is not None:
        log_depth = camera.to_sensor(log_depth)
    return log_depth, estimator.encoding.to_metric(log_depth).astype(np.float32)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="e2depth predict", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--checkpoint", type=Path, help="official .pth.tar (either layout) or ours (default: the shipped model)"
    )
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--voxels", help="(T, B, H, W) float32 .npy of normalised voxel grids")
    source.add_argument("--events", nargs="+", help="one (N, 4) [t s, x, y, p] .npy per window, in time order")
    parser.add_argument("--output", required=True, help="output .npz")
    parser.add_argument("--height", type=int, default=260, help="sensor height in px for --events (default 260)")
    parser.add_argument("--width", type=int, default=346, help="sensor width in px for --events (default 346)")
    add_camera_arguments(parser, camera_info=False)
    parser.add_argument(
        "--precision", default="fp32", help="fp32 (reference), auto (by CPU features) or a fast path, docs/model.md"
    )
    parser.add_argument("--device", default="cpu", help="cpu or cuda[:N]")
    parser.add_argument(
        "--png", metavar="DIR", help="also write one picture per window into DIR: events | prediction, colour bar in m"
    )
    return parser


def write_pictures(
    directory: str | Path, depth_m: np.ndarray, estimator: DepthEstimator, events: list[np.ndarray] | None, voxels
) -> int:
    """One strip per window (events | prediction); events from the (N, 4) windows, else from the voxel grids."""
    from e2depth_ros.visualization import DepthColours, PngFrames, StripRenderer, events_image, voxel_events_image

    _, height, width = depth_m.shape
    enc = estimator.encoding
    renderer = StripRenderer(DepthColours(enc.min_depth, enc.max_depth), width, height)
    sink = PngFrames(directory, prefix="window")
    for i, depth in enumerate(depth_m):
        if events is not None:
            ev = events[i]
            rgb = events_image(ev[:, 1].astype(np.int64), ev[:, 2].astype(np.int64), ev[:, 3] * 2 - 1, width, height)
        else:
            rgb = voxel_events_image(voxels[i])
        sink.write(renderer.render(rgb, depth, title=f"window {i}"))
    sink.close()
    return sink.count


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s", stream=sys.stderr)
    from e2depth_ros.errors import ConfigError
    from e2depth_ros.model.estimator import DepthEstimator

    try:
        from e2depth_ros.camera import CameraSetup
        from e2depth_ros.model.shipped import require_checkpoint

        estimator = DepthEstimator.from_checkpoint(
            require_checkpoint(args.checkpoint), device=args.device, precision=args.precision
        )
        setup = CameraSetup.resolve(
            mode=args.canonical_camera,
            model=estimator.camera,
            canonical_focal_px=args.canonical_focal_px,
            focal_px=args.focal_px,
            focal_source="--focal-px",
            splat=args.splat,
        )
        camera = setup.for_sensor(args.width, args.height)
        log.info("%s", setup.status())
        if args.voxels is not None and camera is not None:
            msg = "--focal-px with --voxels: the canonical camera maps events; give --events or --canonical-camera off"
            raise ConfigError(msg)
        if args.voxels is not None:
            voxels = np.load(args.voxels, allow_pickle=False)
            if voxels.ndim != 4:
                msg = f"{args.voxels}: voxels must be (T, B, H, W), got shape {voxels.shape}"
                raise ConfigError(msg)
            voxels = voxels.astype(np.float32, copy=False)
        else:
            voxels = np.stack(
                [events_file_to_voxels(p, estimator.num_bins, args.height, args.width, camera) for p in args.events]
            )
        log_depth, depth_m = predict_sequence(estimator, voxels, camera)
        out = {"log_depth": log_depth, "depth_m": depth_m}
        if args.events is not None:
            out["voxels"] = voxels
        Path(args.output).parent.mkdir(parents=True, exist_ok=True)
        np.savez(args.output, **out)
        if args.png:
            windows = [np.load(p, allow_pickle=False) for p in args.events] if args.events is not None else None
            if windows is None and voxels.shape[2:] != depth_m.shape[1:]:
                msg = f"--png needs voxels at the depth size {depth_m.shape[1:]}, got {voxels.shape[2:]}"
                raise ConfigError(msg)
            count = write_pictures(args.png, depth_m, estimator, windows, voxels)
            log.info("wrote %d pictures to %s", count, args.png)
    except (E2DepthError, OSError) as err:
        print(f"e2depth predict: {err}", file=sys.stderr)
        return 1
    log.info("wrote %s: %d windows of %dx%d", args.output, *log_depth.shape)
    return 0


if __name__ == "__main__":
    sys.exit(main())
