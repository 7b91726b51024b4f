"""``ShareMix``: each group of clips (one ``--data`` path) gets its share of an epoch's slots."""

from __future__ import annotations

import math

import pytest
import torch

from e2depth_ros.errors import ConfigError
from e2depth_ros.train.sampling import ClipSampler, DataPosition, ShareMix


def _groups(*sizes: int) -> list[int]:
    return [g for g, n in enumerate(sizes) for _ in range(n)]


def test_counts_are_an_exact_apportionment_of_the_shares() -> None:
    mix = ShareMix(_groups(10, 90), [1, 1])
    assert mix.counts(100) == [50, 50] and mix.shares == [0.5, 0.5]
    thirds = ShareMix(_groups(3, 3, 3), [1, 1, 1])
    assert thirds.counts(10) == [4, 3, 3] and sum(thirds.counts(7)) == 7


def test_an_epoch_keeps_its_length_and_gives_each_group_its_share() -> None:
    groups = _groups(10, 90, 20)
    mix = ShareMix(groups, [0.5, 0.5, 0.0], names=["a", "b", "c"])
    order = ClipSampler(len(groups), batch=4, seed=3, mix=mix).order(0)
    assert order.numel() == 120
    in_a, in_c = order < 10, order >= 100
    assert int(in_a.sum()) == 60 and int(in_c.sum()) == 0  # 10 clips drawn 6 times each, c never
    assert torch.bincount(order[in_a], minlength=10).tolist() == [6] * 10
    b = torch.bincount(order[~in_a] - 10, minlength=90)
    assert int(b.sum()) == 60 and int(b.max()) == 1  # 60 of b's 90 clips, none twice
    assert [line.split(":")[0] for line in mix.describe()] == ["a", "b", "c"]
    assert "6.00 draws per clip" in mix.describe()[0]


def test_the_order_is_seeded_by_epoch_and_the_same_on_every_rank() -> None:
    groups = _groups(5, 50)
    mix = ShareMix(groups, [3, 1])
    one = ClipSampler(55, batch=4, seed=1, mix=mix)
    assert torch.equal(one.order(0), ClipSampler(55, batch=4, seed=1, mix=mix).order(0))
    assert not torch.equal(one.order(0), one.order(1))
    whole = [clip for clip, _, _ in one]
    ranks = [ClipSampler(55, batch=2, rank=r, world_size=2, seed=1, mix=mix) for r in range(2)]
    parts = [[clip for clip, _, _ in s] for s in ranks]
    assert sorted(whole[:4]) == sorted(parts[0][:2] + parts[1][:2])
    one.seek(DataPosition(0, 8))
    assert [clip for clip, _, _ in one][:4] == whole[8:12]  # resumable mid-epoch as without shares


def test_without_shares_the_order_is_the_uniform_permutation() -> None:
    g = torch.Generator().manual_seed(7)
    assert torch.equal(ClipSampler(9, batch=3, seed=7).order(0), torch.randperm(9, generator=g))


@pytest.mark.parametrize(
    ("shares", "match"),
    [([1, -1], "finite, >= 0"), ([0, 0], "not all 0"), ([1, math.nan], "finite"), ([1], "1 shares for 2 groups")],
)
def test_bad_shares_are_refused(shares: list[float], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        ShareMix(_groups(2, 2), shares, names=["a", "b"])


def test_a_group_with_a_share_needs_clips_and_the_sampler_the_same_clips() -> None:
    with pytest.raises(ConfigError, match=r"b has a data share of 1\.0 but no clip"):
        ShareMix(_groups(4), [1, 1], names=["a", "b"])
    with pytest.raises(ConfigError, match="cover 4 clips, the training set has 5"):
        ClipSampler(5, batch=2, mix=ShareMix(_groups(2, 2), [1, 1]))
