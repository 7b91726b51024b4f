"""Unrolled BPTT training of the recurrent network, validation with the paper's metrics.

One optimiser step per batch of clips (official ``lstm_trainer``): the state starts at
zeros, the network is stepped over the ``L`` frames carrying ``(h, c)``, and the loss is
the mean over steps of ``SI + w_g * gradient``.  ``tbptt=k`` backpropagates every ``k``
steps and detaches the state (truncated BPTT, gradients accumulated into the same
optimiser step); ``tbptt=0`` is the official full BPTT.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from e2depth_ros.camera import ModelCamera
from e2depth_ros.depth_encoding import DepthEncoding
from e2depth_ros.errors import ConfigError
from e2depth_ros.evaluation.metrics import MetricAccumulator
from e2depth_ros.model.checkpoint import save_checkpoint
from e2depth_ros.model.estimator import DepthEstimator
from e2depth_ros.model.network import E2DepthNet
from e2depth_ros.train.data import ClipDataset, FrameSequence
from e2depth_ros.train.losses import SIGradLoss

__all__ = ["TrainConfig", "Trainer", "detach_states"]

log = logging.getLogger(__name__)


@dataclass
class TrainConfig:
    """Optimisation settings; defaults follow the official mixed config where CPU allows."""

    steps: int = 1000
    batch: int = 2
    lr: float = 1e-4
    weight_decay: float = 0.0
    grad_weight: float = 0.25
    si_lambda: float = 1.0
    si_reduction: str = "pooled"
    grad_reduction: str = "sum"
    tbptt: int = 0
    clip_grad_norm: float = 0.0
    log_every: int = 10
    val_every: int = 0
    val_frames: int = 0
    save_every: int = 0
    seed: int = 0
    device: str = "cpu"

    def __post_init__(self) -> None:
        if self.steps < 0 or self.batch < 1 or self.tbptt < 0:
            msg = f"steps >= 0, batch >= 1 and tbptt >= 0 required, got {self.steps}, {self.batch}, {self.tbptt}"
            raise ConfigError(msg)
        if not (self.lr > 0 and math.isfinite(self.lr)):
            msg = f"learning rate must be positive, got {self.lr}"
            raise ConfigError(msg)


def detach_states(states: object) -> object:
    """Detach every tensor of a (nested) recurrent state."""
    if isinstance(states, torch.Tensor):
        return states.detach()
    if isinstance(states, list | tuple):
        return type(states)(detach_states(s) for s in states)
    return states


class Trainer:
    """Owns the model, the optimiser and the loss; writes checkpoints with provenance."""

    def __init__(
        self,
        model: E2DepthNet,
        config: TrainConfig,
        *,
        encoding: DepthEncoding | None = None,
        out_dir: str | Path | None = None,
        provenance: dict | None = None,
        camera: ModelCamera | None = None,
    ) -> None:
        self.config = config
        #: the training camera written into every checkpoint (canonical focal length)
        self.camera = camera
        self.device = torch.device(config.device)
        if self.device.type == "cuda":
            torch.backends.cudnn.allow_tf32 = False
            torch.backends.cuda.matmul.allow_tf32 = False
        self.model = model.to(self.device)
        self.encoding = encoding or DepthEncoding()
        self.loss = SIGradLoss(
            grad_weight=config.grad_weight,
            si_lambda=config.si_lambda,
            si_reduction=config.si_reduction,
            grad_reduction=config.grad_reduction,
        )
        self.optimizer = torch.optim.Adam(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
        self.out_dir = Path(out_dir) if out_dir is not None else None
        self.provenance = dict(provenance or {})
        self.step = 0
        self.history: list[dict] = []
        self.best: dict | None = None

    # -- one batch -------------------------------------------------------------------------
    def sequence_loss(self, voxels: torch.Tensor, target: torch.Tensor, *, backward: bool) -> dict[str, float]:
        """Unroll over ``L`` steps of ``voxels`` (N, L, B, h, w) vs ``target`` (N, L, 1, h, w).

        With ``backward`` the gradients are accumulated (truncated every ``tbptt`` steps).
        Returns the mean per-step ``loss``, ``si`` and ``grad``.
        """
        length = voxels.shape[1]
        states = None
        chunk = voxels.new_zeros(())
        sums = {"loss": 0.0, "si": 0.0, "grad": 0.0}
        for t in range(length):
            pred, states = self.model(voxels[:, t], states)
            step_loss, parts = self.loss(pred, target[:, t])
            chunk = chunk + step_loss / length
            sums["si"] += parts["si"] / length
            sums["grad"] += parts["grad"] / length
            k = self.config.tbptt
            if backward and k and (t + 1) % k == 0 and t + 1 < length:
                chunk.backward()
                sums["loss"] += float(chunk.detach())
                chunk = voxels.new_zeros(())
                states = detach_states(states)
        if backward and chunk.requires_grad:
            chunk.backward()
        sums["loss"] += float(chunk.detach())
        return sums

    def train_step(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        """One optimiser step on a batch of clips; returns the loss terms."""
        self.model.train()
        self.optimizer.zero_grad(set_to_none=True)
        voxels, target = batch["voxels"].to(self.device), batch["target"].to(self.device)
        out = self.sequence_loss(voxels, target, backward=True)
        if self.config.clip_grad_norm > 0:
            torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.config.clip_grad_norm)
        self.optimizer.step()
        self.step += 1
        return out

    @torch.no_grad()
    def batch_loss(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        """Loss of a batch without updating anything (e.g. a fixed probe batch)."""
        self.model.eval()
        return self.sequence_loss(batch["voxels"].to(self.device), batch["target"].to(self.device), backward=False)

    # -- validation ------------------------------------------------------------------------
    def validate(self, sequences: Sequence[FrameSequence], *, max_frames: int = 0) -> dict:
        """Run each sequence at full resolution from a zero state and score every frame.

        Inference goes through :class:`~e2depth_ros.model.DepthEstimator` (fp32), the
        same padding and depth conversion as the node and replay.  Returns
        ``{"official": {group: {metric: value}}, "metric": {...}, "frames": n, "step": s}``.
        """
        estimator = DepthEstimator(
            self.model, device=self.device, precision="fp32", encoding=self.encoding, camera=self.camera
        )
        accs = {f: MetricAccumulator(f, max_depth=self.encoding.max_depth) for f in ("official", "metric")}
        frames = 0
        for seq in sequences:
            estimator.reset()
            n = len(seq) if max_frames <= 0 else min(len(seq), max_frames)
            for i in range(n):
                _, depth = estimator.step(seq.voxels[i])
                for acc in accs.values():
                    acc.add(depth, seq.depth_m[i])
                frames += 1
        return {
            "official": accs["official"].result(),
            "metric": accs["metric"].result(),
            "frames": frames,
            "step": self.step,
        }

    # -- loop ------------------------------------------------------------------------------
    def fit(
        self,
        train_set: ClipDataset,
        *,
        val_sequences: Sequence[FrameSequence] = (),
        probe: dict[str, torch.Tensor] | None = None,
    ) -> dict:
        """Train for ``config.steps`` steps; log, validate and checkpoint on schedule.

        Returns a summary with the last losses, the probe-batch loss before and after
        (when ``probe`` is given) and the last validation metrics.
        """
        cfg = self.config
        rng = np.random.default_rng(cfg.seed)
        torch.manual_seed(cfg.seed)
        summary: dict = {}
        if probe is not None:
            summary["probe_loss_before"] = self.batch_loss(probe)["loss"]
        start_step, t0, val = self.step, time.perf_counter(), None
        while self.step < start_step + cfg.steps:
            idx = rng.choice(len(train_set), size=cfg.batch, replace=len(train_set) < cfg.batch)
            train_set.epoch = self.step
            items = [train_set[int(i)] for i in idx]
            batch = {k: torch.stack([it[k] for it in items]) for k in items[0]}
            out = self.train_step(batch)
            if not math.isfinite(out["loss"]):
                msg = f"training diverged at step {self.step}: loss {out['loss']}"
                raise FloatingPointError(msg)
            self.history.append({"step": self.step, **out})
            if cfg.log_every and (self.step % cfg.log_every == 0 or self.step == start_step + 1):
                rate = (self.step - start_step) / max(time.perf_counter() - t0, 1e-9)
                log.info(
                    "step %d loss %.5f (si %.5f grad %.5f) %.2f steps/s",
                    self.step,
                    out["loss"],
                    out["si"],
                    out["grad"],
                    rate,
                )
            if cfg.val_every and val_sequences and self.step % cfg.val_every == 0:
                val = self._validate_and_keep_best(val_sequences)
            if cfg.save_every and self.out_dir is not None and self.step % cfg.save_every == 0:
                self.save(self.out_dir / f"checkpoint-step{self.step:06d}.pt", metrics=val)
        if val_sequences and (val is None or val["step"] != self.step):
            val = self._validate_and_keep_best(val_sequences)
        if probe is not None:
            summary["probe_loss_after"] = self.batch_loss(probe)["loss"]
        summary.update(
            steps=self.step,
            last=self.history[-1] if self.history else None,
            validation=val,
            seconds=time.perf_counter() - t0,
        )
        if self.out_dir is not None:
            self.save(self.out_dir / "last.pt", metrics=val)
            (self.out_dir / "summary.json").write_text(json.dumps(_jsonable(summary), indent=1))
        return summary

    def _validate_and_keep_best(self, val_sequences: Sequence[FrameSequence]) -> dict:
        val = self.validate(val_sequences, max_frames=self.config.val_frames)
        score = val["metric"]["all"]["abs_rel"]
        log.info(
            "step %d validation: abs_rel %.4f rmse %.3f m delta1 %.3f (metric flavour, %d frames)",
            self.step,
            score,
            val["metric"]["all"]["rmse"],
            val["metric"]["all"]["delta1"],
            val["frames"],
        )
        if self.out_dir is not None and math.isfinite(score) and (self.best is None or score < self.best["abs_rel"]):
            self.best = {"step": self.step, "abs_rel": score}
            self.save(self.out_dir / "best.pt", metrics=val)
        return val

    # -- checkpoints -----------------------------------------------------------------------
    def save(self, path: str | Path, *, metrics: dict | None = None) -> str:
        """Weights + provenance via ``save_checkpoint``; the optimiser goes to ``<path>.optim``."""
        path = Path(path)
        meta = {
            **self.provenance,
            "steps": self.step,
            "train_config": asdict(self.config),
            "metrics": _jsonable(metrics) if metrics is not None else None,
            "last_loss": self.history[-1] if self.history else None,
        }
        sha = save_checkpoint(path, self.model, encoding=self.encoding, meta=_jsonable(meta), camera=self.camera)
        torch.save({"optimizer": self.optimizer.state_dict(), "step": self.step}, path.with_name(path.name + ".optim"))
        return sha

    def load_optimizer(self, checkpoint_path: str | Path) -> bool:
        """Restore optimiser state and step from ``<checkpoint>.optim`` if present (``--resume``).

        The learning rate of this run's config replaces the saved one, so a resumed run
        can continue with a lower rate.
        """
        side = Path(checkpoint_path)
        side = side.with_name(side.name + ".optim")
        if not side.is_file():
            return False
        state = torch.load(side, map_location=self.device, weights_only=True)
        self.optimizer.load_state_dict(state["optimizer"])
        for group in self.optimizer.param_groups:  # the configured learning rate wins over the saved one
            group["lr"] = self.config.lr
        self.step = int(state["step"])
        return True


def _jsonable(obj: object) -> object:
    """Floats/ints/str/None/lists/dicts only (NaN kept as float): for checkpoint meta and JSON."""
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, bool | int | float | str) or obj is None:
        return obj
    return str(obj)
