"""DistributedDataParallel on CPU: real 2-process gloo runs under torchrun (tiny model, few steps)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from e2depth_ros.train.sampling import ClipSampler, DataPosition

WORKER = Path(__file__).with_name("ddp_worker.py")
TORCHRUN_TIMEOUT_S = 300


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _run(result: Path, *args: str, ranks: int = 1) -> dict:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    if ranks == 1:
        cmd = [sys.executable, str(WORKER)]
    else:
        cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", str(ranks),
               "--master_addr", "127.0.0.1", "--master_port", str(_free_port()), str(WORKER)]  # fmt: skip
    proc = subprocess.run([*cmd, str(result), *args], env=env, capture_output=True, text=True,
                          timeout=TORCHRUN_TIMEOUT_S)  # fmt: skip
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return torch.load(result, weights_only=True)


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """One process with batch 4 for 4 steps (checkpoint at step 2), two ranks with batch 2 each,
    and two ranks resuming the one-process run's step-2 checkpoint for 2 more steps."""
    tmp = tmp_path_factory.mktemp("ddp")
    single = _run(tmp / "single.pt", "--batch", "4", "--steps", "4", "--save-every", "2", "--out-base", str(tmp / "s"))
    double = _run(tmp / "double.pt", "--batch", "2", "--steps", "4", "--out-base", str(tmp / "d"), ranks=2)
    step2 = tmp / "s" / "rank0" / "checkpoint-step000002.pt"
    resumed = _run(tmp / "resumed.pt", "--batch", "2", "--steps", "2", "--resume", str(step2), ranks=2)
    resumed_one = _run(tmp / "resumed1.pt", "--batch", "4", "--steps", "2", "--resume", str(step2))
    return {"tmp": tmp, "single": single, "double": double, "resumed": resumed, "resumed_one": resumed_one}


def test_two_ranks_start_equal_stay_equal_and_match_one_process_with_the_doubled_batch(runs: dict) -> None:
    single, double = runs["single"], runs["double"]
    assert double["world_size"] == 2 and single["world_size"] == 1
    assert double["initial_spread"] == 0.0  # rank 1 was perturbed: DDP broadcast rank 0's weights
    assert double["steps"] == [1, 2, 3, 4]
    assert max(double["spreads"]) == 0.0  # averaged gradients: identical weights after every step
    torch.testing.assert_close(torch.tensor(double["losses"]), torch.tensor(single["losses"]), rtol=1e-4, atol=1e-6)
    torch.testing.assert_close(double["weights"], single["weights"], rtol=1e-4, atol=1e-5)


def test_only_rank_zero_writes_files(runs: dict) -> None:
    tmp = runs["tmp"]
    written = {p.name for p in (tmp / "d" / "rank0").iterdir()}
    assert {"last.pt", "last.pt.optim", "metrics.csv", "summary.json"} <= written
    assert not (tmp / "d" / "rank1").exists()


def test_resume_continues_from_step_k_in_one_process_and_across_one_to_two_ranks(runs: dict) -> None:
    single = runs["single"]
    for key in ("resumed_one", "resumed"):
        run = runs[key]
        assert run["steps"] == [3, 4]
        torch.testing.assert_close(
            torch.tensor(run["losses"]), torch.tensor(single["losses"][2:]), rtol=1e-4, atol=1e-6
        )
        torch.testing.assert_close(run["weights"], single["weights"], rtol=1e-4, atol=1e-5)


def test_sampler_ranks_partition_each_global_batch_and_epochs_reshuffle() -> None:
    one = ClipSampler(10, batch=4, seed=1)
    two = [ClipSampler(10, batch=2, rank=r, world_size=2, seed=1) for r in range(2)]
    assert one.slots_per_epoch == 8 and len(one) == 8 and len(two[0]) == 4
    whole = [item for item, _, _ in one]
    parts = [[item for item, _, _ in s] for s in two]
    for step in range(2):  # each step's global batch is the same set of clips
        assert sorted(whole[4 * step : 4 * step + 4]) == sorted(
            parts[0][2 * step : 2 * step + 2] + parts[1][2 * step : 2 * step + 2]
        )
    assert len(set(whole)) == 8  # no clip twice within an epoch
    for _ in range(2):
        one.advance()
    assert one.position == DataPosition(1, 0)
    assert [i for i, _, _ in one] != whole  # reshuffled for epoch 1
    # a position saved by one world size means the same clips for another
    s = ClipSampler(10, batch=2, rank=1, world_size=2, seed=1)
    s.seek(DataPosition(0, 4))
    assert [(i, slot) for i, _, slot in s] == [(whole[5], 5), (whole[7], 7)]
    tiny = ClipSampler(3, batch=2, world_size=2, seed=0)  # smaller than one global batch: repeats
    assert len(list(tiny)) == 2 and tiny.slots_per_epoch == 4
