"""Train over a cached sequence and report peak RSS (run as its own process by test_cache.py).

``python rss_probe.py SPEC.json``: SPEC names the cache root, the source file and the
settings of an entry the test has built.  The probe maps it through ``VoxelCache.get``,
warms up (a few steps, so that torch's one-time allocations and code pages are in),
resets the kernel's peak-RSS counter, trains one epoch in-process (``workers=0``) and
one with two DataLoader workers, and prints one JSON line:
the growth of the process's peak RSS over that epoch, and each worker's growth over its
own (bytes).
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import torch

from e2depth_ros.model import E2DepthNet, ModelConfig
from e2depth_ros.train.cache import VoxelCache
from e2depth_ros.train.data import ClipDataset
from e2depth_ros.train.trainer import TrainConfig, Trainer


def status(field: str) -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(f"{field}:"):
            return int(line.split()[1]) * 1024
    raise RuntimeError(f"no {field}")


class WorkerPeak(torch.utils.data.Dataset):
    """The dataset as seen by a DataLoader worker, writing that worker's RSS growth to ``<dir>/<pid>.json``."""

    def __init__(self, dataset: ClipDataset, directory: Path) -> None:
        self.dataset, self.directory, self.items, self.start = dataset, directory, 0, 0

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, item):
        out = self.dataset[item]
        self.items += 1
        if self.items == 4:  # the worker's own warm-up (code pages faulted in after the fork) is behind it
            Path("/proc/self/clear_refs").write_text("5")
            self.start = status("VmRSS")
        elif self.items > 4:
            growth = status("VmHWM") - self.start
            (self.directory / f"{os.getpid()}.json").write_text(json.dumps(growth))
        return out


def refuse(_allocate):
    raise AssertionError("the probe must find the entry built by the test")


def main() -> None:
    spec = json.loads(Path(sys.argv[1]).read_text())
    torch.set_num_threads(1)
    model = E2DepthNet(ModelConfig(base_num_channels=4))
    seq = VoxelCache(spec["root"]).get(spec["name"], [Path(spec["source"])], spec["settings"], refuse)
    ds = ClipDataset([seq], seq_len=4, step=4, crop=None, scale=spec["scale"], seed=0)
    batch = 4
    Trainer(model, TrainConfig(steps=3, batch=batch, log_every=0)).fit(ds)  # warm-up
    Path("/proc/self/clear_refs").write_text("5")  # resets VmHWM to the current RSS
    before = status("VmRSS")
    steps = len(ds) // batch
    Trainer(model, TrainConfig(steps=steps, batch=batch, log_every=0)).fit(ds)
    self_growth = status("VmHWM") - before
    workers_dir = Path(spec["workers_dir"])
    Trainer(model, TrainConfig(steps=steps, batch=batch, workers=2, log_every=0)).fit(WorkerPeak(ds, workers_dir))
    growth = [json.loads(p.read_text()) for p in sorted(workers_dir.glob("*.json"))]
    print(json.dumps({"self_growth": self_growth, "worker_growth": growth, "clips": len(ds)}))


if __name__ == "__main__":
    main()
