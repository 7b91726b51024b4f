"""Dataset, unrolled trainer and checkpoints on tiny synthetic sequences (tiny model, few steps)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from e2depth_ros.errors import ConfigError
from e2depth_ros.model import E2DepthNet, ModelConfig, load_checkpoint
from e2depth_ros.train.data import ClipDataset, FrameSequence, sequence_from_events, voxelize_frames
from e2depth_ros.train.trainer import TrainConfig, Trainer
from e2depth_ros.types import EventBatch

W, H, F = 40, 32, 10
PERIOD = 50_000_000
T0 = 1_500_000_000 * 10**9


def moving_edge_events(rng: np.random.Generator, frames: int = F) -> tuple[EventBatch, np.ndarray, np.ndarray]:
    """A vertical edge sweeping right in front of a wall at 15 m (with an invalid band)."""
    stamps = T0 + PERIOD * np.arange(1, frames + 1, dtype=np.int64)
    t = np.sort(rng.integers(T0, stamps[-1] + 1, 4000)).astype(np.int64)
    x = ((t - T0) / (stamps[-1] - T0) * (W - 1)).astype(np.uint16)
    y = rng.integers(0, H, t.size).astype(np.uint16)
    p = np.where(rng.random(t.size) < 0.8, 1, -1).astype(np.int8)
    depth = np.full((frames, H, W), 15.0, np.float32)
    depth[:, :3] = np.nan  # an invalid band
    return EventBatch(x, y, t, p, W, H, "cam"), depth, stamps


@pytest.fixture(scope="module")
def sequence() -> FrameSequence:
    events, depth, stamps = moving_edge_events(np.random.default_rng(0))
    return sequence_from_events("edge", events, depth, stamps)


def test_voxelize_frames_uses_each_frames_own_window() -> None:
    stamps = T0 + PERIOD * np.arange(1, 4, dtype=np.int64)
    # one event in each of (T0, s0], (s0, s1] and none in (s1, s2]; one exactly at s0 belongs to frame 0
    t = np.array([T0 + 10, stamps[0], stamps[0] + 7], np.int64)
    events = EventBatch(np.array([1, 2, 3], np.uint16), np.zeros(3, np.uint16), t, np.ones(3, np.int8), 8, 8)
    grids = voxelize_frames(events, stamps)
    assert grids.shape == (3, 5, 8, 8)
    assert set(np.flatnonzero(grids[0].any(axis=(0, 1)))) == {1, 2}
    assert set(np.flatnonzero(grids[1].any(axis=(0, 1)))) == {3}
    assert not grids[2].any()


def test_clip_crop_and_flip_are_identical_across_the_clip() -> None:
    xs = np.arange(W, dtype=np.float32)
    depth = np.broadcast_to(2.0 + xs * 0.5 + np.arange(H, dtype=np.float32)[:, None] * 0.01, (F, H, W)).copy()
    voxels = np.broadcast_to(np.arange(F, dtype=np.float32)[:, None, None, None], (F, 5, H, W)).copy()
    voxels[:, 0] += xs  # channel 0 also encodes the column
    seq = FrameSequence("grid", voxels, depth, T0 + PERIOD * np.arange(F))
    ds = ClipDataset([seq], seq_len=4, crop=16, scale=1.0, hflip_p=0.5, seed=1)
    flips = set()
    for i in range(len(ds)):
        item = ds[i]
        v, target = item["voxels"].numpy(), item["target"].numpy()
        assert v.shape == (4, 5, 16, 16) and target.shape == (4, 1, 16, 16)
        np.testing.assert_array_equal(v[:, 1, 0, 0], np.arange(i, i + 4))  # frames in order
        for step in range(1, 4):
            np.testing.assert_array_equal(target[step], target[0])  # same crop and flip each step
            np.testing.assert_array_equal(v[step, 0] - step, v[0, 0])
        column = v[0, 0, 0] - i
        flips.add(bool(column[0] > column[-1]))
        # voxels and target were flipped together: depth grows with the voxel column code
        assert (np.diff(target[0, 0, 0]) > 0).tolist() == (np.diff(column) > 0).tolist()
    assert flips == {True, False}


def test_validation_transform_is_a_centre_crop_and_scale_halves() -> None:
    seq = FrameSequence("z", np.zeros((F, 5, H, W), np.float32), np.full((F, H, W), 7.0, np.float32), np.arange(F))
    ds = ClipDataset([seq], seq_len=2, crop=32, scale=0.5, train=False)
    assert ds[0]["target"].shape == (2, 1, 16, 16)
    with pytest.raises(ConfigError, match=r"training size \(10, 10\) .* must be a multiple of 8"):
        ClipDataset([seq], seq_len=2, crop=20, scale=0.5)
    with pytest.raises(ConfigError, match="crop 48 px does not fit sequence z of 40x32 px"):
        ClipDataset([seq], seq_len=2, crop=48)
    with pytest.raises(ConfigError, match="no sequence has 11 frames"):
        ClipDataset([seq], seq_len=11, crop=16)


def test_tiny_run_decreases_the_loss_on_a_fixed_batch_and_writes_a_loadable_checkpoint(
    sequence: FrameSequence, tmp_path: Path
) -> None:
    torch.manual_seed(0)
    ds = ClipDataset([sequence], seq_len=4, crop=32, scale=1.0)
    probe = {k: torch.stack([ds[i][k] for i in (0, 3)]) for k in ("voxels", "target")}
    trainer = Trainer(
        E2DepthNet(ModelConfig(base_num_channels=4)),
        TrainConfig(steps=20, batch=2, lr=1e-2, si_lambda=0.5, log_every=0),
        out_dir=tmp_path,
        provenance={"data": {"train": [sequence.name]}},
    )
    summary = trainer.fit(ds, val_sequences=[sequence], probe=probe)
    assert summary["probe_loss_after"] < 0.5 * summary["probe_loss_before"]
    val = summary["validation"]
    assert val["frames"] == F and set(val) >= {"official", "metric"}
    assert val["metric"]["all"]["valid_px"] > 0
    loaded = load_checkpoint(tmp_path / "last.pt")
    assert loaded.config.base_num_channels == 4
    assert loaded.meta["steps"] == 20 and loaded.meta["data"]["train"] == ["edge"]
    assert loaded.meta["train_config"]["si_lambda"] == 0.5 and "git_sha" in loaded.meta
    assert loaded.meta["metrics"]["metric"]["all"]["frames"] == F
    for a, b in zip(loaded.model.state_dict().values(), trainer.model.state_dict().values(), strict=True):
        torch.testing.assert_close(a, b)
    assert (tmp_path / "best.pt").is_file() and (tmp_path / "summary.json").is_file()
    # resume: the optimiser state and step come back
    again = Trainer(loaded.model, TrainConfig(steps=1, lr=3e-4, log_every=0))
    assert again.load_optimizer(tmp_path / "last.pt") and again.step == 20
    assert again.optimizer.state_dict()["state"]  # Adam moments restored
    assert again.optimizer.param_groups[0]["lr"] == 3e-4


def _grads(model: E2DepthNet) -> torch.Tensor:
    return torch.cat([p.grad.reshape(-1) for p in model.parameters() if p.grad is not None])


def test_truncated_bptt_changes_gradients_only_when_it_truncates(sequence: FrameSequence) -> None:
    ds = ClipDataset([sequence], seq_len=4, crop=32, scale=1.0)
    batch = {k: torch.stack([ds[0][k], ds[2][k]]) for k in ("voxels", "target")}
    grads = {}
    for k in (0, 4, 2):
        torch.manual_seed(0)
        trainer = Trainer(E2DepthNet(ModelConfig(base_num_channels=4)), TrainConfig(tbptt=k, log_every=0))
        trainer.model.train()
        out = trainer.sequence_loss(batch["voxels"], batch["target"], backward=True)
        grads[k] = (_grads(trainer.model), out["loss"])
    torch.testing.assert_close(grads[4][0], grads[0][0])  # k >= L is full BPTT
    assert grads[2][1] == pytest.approx(grads[0][1])  # same forward loss
    assert not torch.allclose(grads[2][0], grads[0][0])  # but gradients stop at the cut


def test_bad_train_config() -> None:
    with pytest.raises(ConfigError, match="learning rate must be positive, got -1"):
        TrainConfig(lr=-1)
    with pytest.raises(ConfigError, match="batch >= 1"):
        TrainConfig(batch=0)


def _two_steps(sequence: FrameSequence, config: ModelConfig, **options: bool) -> tuple[list[float], Trainer]:
    ds = ClipDataset([sequence], seq_len=4, crop=32, scale=1.0)
    batches = [{k: torch.stack([ds[i][k], ds[i + 1][k]]) for k in ("voxels", "target")} for i in (0, 2)]
    torch.manual_seed(0)
    trainer = Trainer(E2DepthNet(config), TrainConfig(lr=1e-2, log_every=0, **options))
    return [trainer.train_step(b)["loss"] for b in batches], trainer


def test_channels_last_trains_like_the_default_layout_and_saves_plain_checkpoints(
    sequence: FrameSequence, tmp_path: Path
) -> None:
    config = ModelConfig(base_num_channels=4)
    ref, _ = _two_steps(sequence, config)
    nhwc, trainer = _two_steps(sequence, config, channels_last=True)
    assert nhwc == pytest.approx(ref, rel=1e-4)  # the second loss follows the first update
    conv = next(m for m in trainer.model.modules() if isinstance(m, torch.nn.Conv2d) and m.kernel_size != (1, 1))
    assert conv.weight.is_contiguous(memory_format=torch.channels_last)
    trainer.save(tmp_path / "nhwc.pt")
    loaded = load_checkpoint(tmp_path / "nhwc.pt")
    for a, b in zip(loaded.model.state_dict().values(), trainer.model.state_dict().values(), strict=True):
        torch.testing.assert_close(a, b)


@pytest.mark.slow
def test_compiled_training_matches_eager_and_keeps_the_plain_state_dict(
    sequence: FrameSequence, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("TORCHINDUCTOR_CACHE_DIR", str(tmp_path / "inductor"))
    config = ModelConfig(base_num_channels=4, num_encoders=1, num_residual_blocks=0)  # short compile, full path
    ref, _ = _two_steps(sequence, config)
    compiled, trainer = _two_steps(sequence, config, compile=True)
    assert compiled == pytest.approx(ref, rel=1e-4)
    assert list(trainer.unrolled.state_dict()) == [f"net.{k}" for k in trainer.model.state_dict()]


def test_cosine_learning_rate_follows_absolute_steps_across_a_resume(sequence: FrameSequence, tmp_path: Path) -> None:
    config = TrainConfig(lr=1e-3, lr_cosine=(2, 6), lr_min=1e-5, log_every=0)
    assert [config.lr_at(s) for s in (1, 2)] == [1e-3, 1e-3]
    assert config.lr_at(4) == pytest.approx((1e-3 + 1e-5) / 2)
    assert config.lr_at(6) == pytest.approx(1e-5) and config.lr_at(60) == pytest.approx(1e-5)
    assert config.lr_at(3) > config.lr_at(4) > config.lr_at(5)
    ds = ClipDataset([sequence], seq_len=4, crop=32, scale=1.0)
    batch = {k: torch.stack([ds[0][k], ds[1][k]]) for k in ("voxels", "target")}
    trainer = Trainer(E2DepthNet(ModelConfig(base_num_channels=4)), config, out_dir=tmp_path)
    for _ in range(3):
        trainer.train_step(batch)
    assert trainer.optimizer.param_groups[0]["lr"] == pytest.approx(config.lr_at(3))
    trainer.save(tmp_path / "step3.pt")
    again = Trainer(load_checkpoint(tmp_path / "step3.pt").model, config)
    assert again.load_optimizer(tmp_path / "step3.pt") and again.step == 3
    assert again.optimizer.param_groups[0]["lr"] == pytest.approx(config.lr_at(4))
    with pytest.raises(ConfigError, match="lr_cosine needs 0 <= A < B"):
        TrainConfig(lr_cosine=(5, 5))


def test_validation_reports_the_mean_over_sequences_next_to_the_pooled_frames(sequence: FrameSequence) -> None:
    """A short val sequence weighs as much as a long one in ``sequence_mean`` (the cards' rule), not in pooling."""
    events, depth, stamps = moving_edge_events(np.random.default_rng(5), frames=4)
    depth *= 3.0  # a far wall: another error level than ``sequence``
    short = sequence_from_events("short", events, depth, stamps)
    torch.manual_seed(2)
    trainer = Trainer(E2DepthNet(ModelConfig(base_num_channels=4)), TrainConfig(steps=1, log_every=0))
    both = trainer.validate([sequence, short])
    alone = [trainer.validate([s])["metric"]["all"] for s in (sequence, short)]
    mean = both["sequence_mean"]
    assert mean["sequences"] == 2
    for key in ("abs_rel", "rmse", "delta1"):
        assert mean[key] == pytest.approx((alone[0][key] + alone[1][key]) / 2)
    pooled = (alone[0]["abs_rel"] * F + alone[1]["abs_rel"] * 4) / (F + 4)
    assert both["metric"]["all"]["abs_rel"] == pytest.approx(pooled)
    assert abs(mean["abs_rel"] - pooled) > 1e-4  # the two rules differ here
