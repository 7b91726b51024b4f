"""One simulated scene seen through two cameras (f and 2f at twice the resolution): with the canonical
transform the model's depth agrees, without it the depth follows the pixel scale instead of the metres."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from e2depth_ros.camera import CameraSetup, ModelCamera
from e2depth_ros.evaluation.frame_windows import FrameWindows
from e2depth_ros.model import DepthEstimator
from e2depth_ros.pipeline import DepthPipeline
from e2depth_ros.sim.generate import SequenceSpec, simulate_sequence
from e2depth_ros.sim.scene import SceneConfig

MODELS = Path(__file__).resolve().parents[2] / "models"
SMALL_F = 55.0


def _shipped() -> Path:
    found = sorted(p for p in MODELS.iterdir() if p.suffix in (".pt", ".pth"))
    assert found, "no shipped model in models/"
    return found[0]


@pytest.fixture(scope="module")
def renders():
    scene = SceneConfig(texture_size=128, layout="street", people=False)
    out = {}
    for factor in (1, 2):
        spec = SequenceSpec(
            index=0,
            seed=11,
            seconds=1.5,
            width=88 * factor,
            height=64 * factor,
            focal_px=SMALL_F * factor,
            scene=scene,
            noise=False,
            speed_range=(8.0, 10.0),
            stops=False,
        )
        out[factor] = simulate_sequence(spec)
    return out


def _predict(sim, mode: str) -> np.ndarray:
    est = DepthEstimator.from_checkpoint(_shipped())
    setup = CameraSetup(mode, ModelCamera(SMALL_F), sim.meta["fx"], "simulator")
    pipe = DepthPipeline(est, windower=FrameWindows(sim.stamps_ns), camera=setup)
    frames = [pipe.infer(w) for w in pipe.ingest_batch(sim.events) + pipe.flush()]
    return np.stack([f.log_depth for f in frames])


def _to_small(log_depth: np.ndarray) -> np.ndarray:
    n, h, w = log_depth.shape
    return log_depth.reshape(n, h // 2, 2, w // 2, 2).mean(axis=(2, 4))


def test_transform_makes_depth_independent_of_the_pixel_scale(renders) -> None:
    small = _predict(renders[1], "auto")  # s = 1: exactly today's path
    big_on = _predict(renders[2], "auto")  # s = 0.5: events mapped into the small camera
    big_off = _predict(renders[2], "off")
    assert big_on.shape[1:] == (128, 176) and small.shape[1:] == (64, 88)  # published at the sensor's size
    warm = slice(5, None)  # skip the recurrent warm-up
    on = np.abs(_to_small(big_on)[warm] - small[warm]).mean()
    off = np.abs(_to_small(big_off)[warm] - small[warm]).mean()
    # normalised log depth: 0.01 = 3.7 % in metres.  Measured with the smoke model: on 0.037, off 0.179
    # (bilinear splatting: 0.093)
    assert on < 0.06, on
    assert off > 3.0 * on, (on, off)
