"""Unrolled BPTT training of the recurrent network, validation with the paper's metrics.

One optimiser step per batch of clips (official ``lstm_trainer``): the state starts at
zeros, the network is stepped over the ``L`` frames carrying ``(h, c)``, and the loss is
the mean over steps of ``SI + w_g * gradient``.  ``tbptt=k`` backpropagates every ``k``
steps and detaches the state (truncated BPTT, gradients accumulated into the same
optimiser step); ``tbptt=0`` is the official full BPTT.

Under torchrun the unrolled network (:class:`UnrolledNet`, one forward call per BPTT
chunk) is wrapped in ``DistributedDataParallel``: each rank runs its own clips
(:class:`~e2depth_ros.train.sampling.ClipSampler`), gradients are averaged, and rank 0
alone validates and writes files while the others wait at a barrier.  The averaged
gradient equals the gradient of one process with the W-times batch when the loss is a
mean over clips (``--si-reduction per_sample --grad-reduction mean``); with the official
``pooled``/``sum`` reductions each rank's loss is that of its own ``--batch`` clips.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import random
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from e2depth_ros.camera import ModelCamera
from e2depth_ros.depth_encoding import DepthEncoding
from e2depth_ros.errors import ConfigError
from e2depth_ros.evaluation.metrics import MetricAccumulator
from e2depth_ros.evaluation.summary import group_means, headline
from e2depth_ros.model.checkpoint import atomic_torch_save, save_checkpoint
from e2depth_ros.model.estimator import DepthEstimator
from e2depth_ros.model.network import E2DepthNet
from e2depth_ros.train.amp import AmpPolicy, resolve_amp
from e2depth_ros.train.data import ClipDataset, FrameSequence
from e2depth_ros.train.distributed import DistContext
from e2depth_ros.train.losses import SIGradLoss
from e2depth_ros.train.sampling import ClipSampler, DataPosition, ShareMix

__all__ = ["TrainConfig", "Trainer", "UnrolledNet", "detach_states"]

log = logging.getLogger(__name__)

#: version of the ``<checkpoint>.optim`` sidecar (1: optimiser + step only, before resumable data)
SIDECAR_FORMAT = 2
PREVIEW_FRAMES = 3


@dataclass
class TrainConfig:
    """Optimisation settings; defaults follow the official mixed config where CPU allows.

    ``batch`` is per rank (the global batch is ``batch * world_size``); ``amp`` is an
    :data:`~e2depth_ros.train.amp.AMP_CHOICES` value; ``workers`` DataLoader processes.
    """

    steps: int = 1000
    batch: int = 2
    lr: float = 1e-4
    #: absolute steps (A, B): ``lr`` up to step A, a half cosine down to ``lr_min`` at B, then ``lr_min``.
    #: Absolute, so a resumed run continues the same curve
    lr_cosine: tuple[int, int] | None = None
    lr_min: float = 0.0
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
    amp: str = "off"
    workers: int = 0
    #: NHWC activations and weights (oneDNN's preferred layout on some CPUs; ``e2depth bench --only train``)
    channels_last: bool = False
    #: ``torch.compile`` the per-frame network (inductor); the first step compiles for minutes on a CPU
    compile: bool = False

    def __post_init__(self) -> None:
        if self.steps < 0 or self.batch < 1 or self.tbptt < 0 or self.workers < 0:
            msg = (
                f"steps >= 0, batch >= 1, tbptt >= 0 and workers >= 0 required, "
                f"got {self.steps}, {self.batch}, {self.tbptt}, {self.workers}"
            )
            raise ConfigError(msg)
        if not (self.lr > 0 and math.isfinite(self.lr)):
            msg = f"learning rate must be positive, got {self.lr}"
            raise ConfigError(msg)
        if self.lr_cosine is not None:
            a, b = self.lr_cosine
            if not 0 <= a < b or not 0 <= self.lr_min <= self.lr:
                msg = f"lr_cosine needs 0 <= A < B and 0 <= lr_min <= lr, got {self.lr_cosine}, lr_min {self.lr_min}"
                raise ConfigError(msg)

    def lr_at(self, step: int) -> float:
        """The learning rate of optimiser step ``step`` (1-based, as logged)."""
        if self.lr_cosine is None:
            return self.lr
        a, b = self.lr_cosine
        done = min(max(step - a, 0) / (b - a), 1.0)
        return self.lr_min + 0.5 * (self.lr - self.lr_min) * (1.0 + math.cos(math.pi * done))


def detach_states(states: object) -> object:
    """Detach every tensor of a (nested) recurrent state."""
    if isinstance(states, torch.Tensor):
        return states.detach()
    if isinstance(states, list | tuple):
        return type(states)(detach_states(s) for s in states)
    return states


class UnrolledNet(torch.nn.Module):
    """The network stepped over ``T`` frames in one call: ``(N, T, B, h, w) -> (N, T, 1, h, w), states``.

    One forward call per backward pass is what ``DistributedDataParallel`` expects; the
    arithmetic is the per-frame loop of the plain network.
    """

    def __init__(self, net: E2DepthNet, *, channels_last: bool = False, compile: bool = False) -> None:
        super().__init__()
        self.net = net
        self.memory_format = torch.channels_last if channels_last else torch.contiguous_format
        # the compiled wrapper shares the parameters; kept out of the module tree so that
        # state_dict keys (and DDP's parameter list) stay those of the plain network
        self.__dict__["_step"] = torch.compile(net) if compile else net

    def forward(self, voxels: torch.Tensor, states: list | None = None) -> tuple[torch.Tensor, list]:
        preds = []
        for t in range(voxels.shape[1]):
            pred, states = self._step(voxels[:, t].contiguous(memory_format=self.memory_format), states)
            preds.append(pred)
        return torch.stack(preds, dim=1), states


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
        dist: DistContext | None = None,
        progress: str = "lines",
        tensorboard: bool = False,
    ) -> None:
        self.config = config
        #: the training camera written into every checkpoint (canonical focal length)
        self.camera = camera
        self.dist = dist or DistContext(device=torch.device(config.device))
        self.device = self.dist.device if self.dist.distributed else torch.device(config.device)
        if self.device.type == "cuda":
            torch.backends.cudnn.allow_tf32 = False
            torch.backends.cuda.matmul.allow_tf32 = False
        self.model = model.to(self.device)
        if config.channels_last:
            self.model = self.model.to(memory_format=torch.channels_last)
        self.unrolled = UnrolledNet(self.model, channels_last=config.channels_last, compile=config.compile)
        self.net: torch.nn.Module = self.unrolled
        if self.dist.distributed:  # broadcasts rank 0's weights: every rank starts from the same ones
            ids = [self.device.index] if self.device.type == "cuda" else None
            self.net = torch.nn.parallel.DistributedDataParallel(self.unrolled, device_ids=ids)
        self.amp = AmpPolicy(resolve_amp(config.amp, self.device), self.device)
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
        self.progress, self.tensorboard = progress, tensorboard
        self.step = 0
        self.history: list[dict] = []
        self.best: dict | None = None
        #: the data position a resumed run started from (None: a fresh run)
        self.position: DataPosition | None = None
        self._resume_state: dict | None = None
        self._sampler: ClipSampler | None = None
        #: validation frames kept for ``preview.png`` by the last :meth:`validate`
        self.previews: list[dict] = []

    @property
    def is_main(self) -> bool:
        return self.dist.is_main

    # -- one batch -------------------------------------------------------------------------
    def sequence_loss(self, voxels: torch.Tensor, target: torch.Tensor, *, backward: bool) -> dict[str, float]:
        """Unroll over ``L`` steps of ``voxels`` (N, L, B, h, w) vs ``target`` (N, L, 1, h, w).

        With ``backward`` the gradients are accumulated (truncated every ``tbptt`` steps;
        under DDP only the last chunk's backward all-reduces).  The loss is computed in
        fp32 whatever the autocast mode.  Returns the mean per-step ``loss``, ``si`` and ``grad``.
        """
        length = voxels.shape[1]
        k = self.config.tbptt if backward and self.config.tbptt else length
        ddp = isinstance(self.net, torch.nn.parallel.DistributedDataParallel)
        states = None
        sums = {"loss": 0.0, "si": 0.0, "grad": 0.0}
        for a in range(0, length, k):
            b = min(a + k, length)
            quiet = ddp and backward and b < length
            with self.net.no_sync() if quiet else contextlib.nullcontext():
                with self.amp.autocast():
                    preds, states = self.net(voxels[:, a:b], states)
                chunk = voxels.new_zeros((), dtype=torch.float32)
                for t in range(b - a):
                    step_loss, parts = self.loss(preds[:, t].float(), target[:, a + t])
                    chunk = chunk + step_loss / length
                    sums["si"] += parts["si"] / length
                    sums["grad"] += parts["grad"] / length
                if backward and chunk.requires_grad:
                    self.amp.backward(chunk)
            sums["loss"] += float(chunk.detach())
            states = detach_states(states)
        return sums

    def train_step(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        """One optimiser step on a batch of clips; returns the loss terms (the mean over ranks)."""
        self.net.train()
        self.optimizer.zero_grad(set_to_none=True)
        for group in self.optimizer.param_groups:
            group["lr"] = self.config.lr_at(self.step + 1)
        blocking = self.device.type != "cuda"
        voxels = batch["voxels"].to(self.device, non_blocking=not blocking)
        target = batch["target"].to(self.device, non_blocking=not blocking)
        out = self.sequence_loss(voxels, target, backward=True)
        self.amp.step(self.optimizer, self.config.clip_grad_norm, self.model.parameters())
        self.step += 1
        if self.dist.distributed:
            out = dict(zip(out, self.dist.mean(list(out.values())), strict=True))
        return out

    @torch.no_grad()
    def batch_loss(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        """Loss of a batch without updating anything (e.g. a fixed probe batch)."""
        self.net.eval()
        return self.sequence_loss(batch["voxels"].to(self.device), batch["target"].to(self.device), backward=False)

    # -- validation ------------------------------------------------------------------------
    def validate(self, sequences: Sequence[FrameSequence], *, max_frames: int = 0, previews: int = 0) -> dict:
        """Run each sequence at full resolution from a zero state and score every frame.

        Inference goes through :class:`~e2depth_ros.model.DepthEstimator` (fp32), the
        same padding and depth conversion as the node and replay.  Returns
        ``{"official": {group: {metric: value}}, "metric": {...}, "sequence_mean": {...}, "frames": n,
        "step": s}``: ``official`` and ``metric`` pool every frame, ``sequence_mean`` is the mean over
        sequences of each one's metric-flavour :data:`~e2depth_ros.evaluation.summary.SUMMARY_KEYS`
        (the model cards' selection rule and ``e2depth evaluate``'s; a long sequence does not
        outweigh the others).  ``previews`` frames of the first sequence (evenly spaced) are kept
        in :attr:`previews`.
        """
        estimator = DepthEstimator(
            self.model, device=self.device, precision="fp32", encoding=self.encoding, camera=self.camera
        )
        accs = {f: MetricAccumulator(f, max_depth=self.encoding.max_depth) for f in ("official", "metric")}
        per_sequence = []
        frames = 0
        self.previews = []
        for si, seq in enumerate(sequences):
            estimator.reset()
            own = MetricAccumulator("metric", max_depth=self.encoding.max_depth)
            n = len(seq) if max_frames <= 0 else min(len(seq), max_frames)
            keep = set(np.linspace(0, n - 1, previews).round().astype(int).tolist()) if si == 0 and previews else set()
            for i in range(n):
                voxels = np.array(seq.voxels[i])  # a copy: the cache maps its files read-only
                _, depth = estimator.step(voxels)
                gt = np.array(seq.depth_m[i])
                accs["official"].add(depth, gt)
                own.record(accs["metric"].add(depth, gt))
                if i in keep:
                    self.previews.append({"voxels": voxels, "pred_m": depth, "gt_m": gt, "label": f"frame {i}"})
                frames += 1
            seq.release()
            if own.frames:
                per_sequence.append(headline({"metric": own.result()}))
        return {
            "official": accs["official"].result(),
            "metric": accs["metric"].result(),
            "sequence_mean": group_means(("all", h) for h in per_sequence).get("all", {}),
            "frames": frames,
            "step": self.step,
        }

    # -- loop ------------------------------------------------------------------------------
    def _loader(self, train_set: ClipDataset, sampler: ClipSampler) -> torch.utils.data.DataLoader:
        workers = self.config.workers
        extra: dict = {}
        if workers:
            import multiprocessing

            # fork: workers inherit the cache's read-only mappings instead of unpickling the dataset
            ctx = "fork" if "fork" in multiprocessing.get_all_start_methods() else None
            extra = {"persistent_workers": True, "prefetch_factor": 2, "multiprocessing_context": ctx,
                     "worker_init_fn": _fixed_mmap_threshold}  # fmt: skip
        return torch.utils.data.DataLoader(
            train_set,
            batch_size=self.config.batch,
            sampler=sampler,
            num_workers=workers,
            pin_memory=self.device.type == "cuda",
            drop_last=True,
            **extra,
        )

    def fit(
        self,
        train_set: ClipDataset,
        *,
        val_sequences: Sequence[FrameSequence] = (),
        probe: dict[str, torch.Tensor] | None = None,
        on_step: Callable[[Trainer, dict], None] | None = None,
        mix: ShareMix | None = None,
    ) -> dict:
        """Train for ``config.steps`` steps; log, validate and checkpoint on schedule.

        ``on_step(trainer, losses)`` is called on every rank after each optimiser step.
        ``mix`` gives groups of clips their shares of each epoch (default: uniform).
        Returns a summary with the last losses, the probe-batch loss before and after
        (when ``probe`` is given) and the last validation metrics (rank 0; None elsewhere).
        """
        cfg = self.config
        torch.manual_seed(cfg.seed)
        sampler = ClipSampler(
            len(train_set),
            batch=cfg.batch,
            rank=self.dist.rank,
            world_size=self.dist.world_size,
            seed=cfg.seed,
            mix=mix,
        )
        self._sampler = sampler
        self._restore_resume_state(sampler, len(train_set))
        loader = self._loader(train_set, sampler)
        summary: dict = {}
        if probe is not None:
            summary["probe_loss_before"] = self.batch_loss(probe)["loss"]
        start_step, t0, val = self.step, time.perf_counter(), None
        end = start_step + cfg.steps
        # rank 0 alone holds the validation data; every rank must agree on when it validates
        has_val = bool(self.dist.broadcast_object(bool(val_sequences)))
        val_step = None
        monitor = None
        if self.is_main:
            from e2depth_ros.train.monitor import RunMonitor

            monitor = RunMonitor(
                self.out_dir, total_steps=cfg.steps, start_step=start_step,
                progress=self.progress, tensorboard=self.tensorboard,
                depth_range=(self.encoding.min_depth, self.encoding.max_depth),
            )  # fmt: skip
        try:
            while self.step < end:
                epoch = sampler.position.epoch
                for batch in loader:
                    out = self.train_step(batch)
                    sampler.advance()
                    if not math.isfinite(out["loss"]):
                        msg = f"training diverged at step {self.step}: loss {out['loss']}"
                        raise FloatingPointError(msg)
                    self.history.append({"step": self.step, **out})
                    if on_step is not None:
                        on_step(self, out)
                    if monitor is not None:
                        done = self.step - start_step
                        rate = done * sampler.global_batch / max(time.perf_counter() - t0, 1e-9)
                        logged = bool(cfg.log_every) and (self.step % cfg.log_every == 0 or done == 1)
                        lr = self.optimizer.param_groups[0]["lr"]
                        monitor.train_step(self.step, out, epoch=epoch, lr=lr, samples_per_s=rate, logged=logged)
                    if cfg.val_every and has_val and self.step % cfg.val_every == 0:
                        val, val_step = self._validate_and_keep_best(val_sequences, monitor), self.step
                    if cfg.save_every and self.step % cfg.save_every == 0:
                        if self.is_main and self.out_dir is not None:
                            self.save(self.out_dir / f"checkpoint-step{self.step:06d}.pt", metrics=val)
                            self.save(self.out_dir / "last.pt", metrics=val)
                        self.dist.barrier()
                    if self.step >= end:
                        break
            if has_val and val_step != self.step:
                val = self._validate_and_keep_best(val_sequences, monitor)
            if probe is not None:
                summary["probe_loss_after"] = self.batch_loss(probe)["loss"]
            summary.update(
                steps=self.step,
                last=self.history[-1] if self.history else None,
                validation=val,
                seconds=time.perf_counter() - t0,
                world_size=self.dist.world_size,
                global_batch=sampler.global_batch,
                amp=self.amp.mode,
            )
            if self.out_dir is not None and self.is_main:
                self.save(self.out_dir / "last.pt", metrics=val)
                (self.out_dir / "summary.json").write_text(json.dumps(_jsonable(summary), indent=1))
                if monitor is not None and not has_val:  # (a last validation has just drawn both pictures)
                    monitor.draw(None, self.step)
            self.dist.barrier()
        finally:
            if monitor is not None:
                monitor.close()
        return summary

    def _validate_and_keep_best(self, val_sequences: Sequence[FrameSequence], monitor) -> dict | None:
        """Rank 0 validates (and keeps ``best.pt``); the other ranks wait for it at a barrier."""
        val = None
        if self.is_main:
            val = self.validate(val_sequences, max_frames=self.config.val_frames, previews=PREVIEW_FRAMES)
            seq_mean = val["sequence_mean"]
            score = seq_mean.get("abs_rel", math.nan)
            log.info(
                "step %d validation: abs_rel %.4f rmse %.3f m delta1 %.3f (metric flavour, %d frames); "
                "mean over %d sequences: abs_rel %.4f delta1 %.3f",
                self.step,
                val["metric"]["all"]["abs_rel"],
                val["metric"]["all"]["rmse"],
                val["metric"]["all"]["delta1"],
                val["frames"],
                int(seq_mean.get("sequences", 0)),
                score,
                seq_mean.get("delta1", math.nan),
            )
            if (
                self.out_dir is not None
                and math.isfinite(score)
                and (self.best is None or score < self.best["abs_rel"])
            ):
                self.best = {"step": self.step, "abs_rel": score}
                self.save(self.out_dir / "best.pt", metrics=val)
            if monitor is not None:
                monitor.validation(self.step, val, self.previews)
        self.dist.barrier()
        return val

    # -- checkpoints -----------------------------------------------------------------------
    def save(self, path: str | Path, *, metrics: dict | None = None) -> str:
        """Weights + provenance via ``save_checkpoint``; the resumable state goes to ``<path>.optim``.

        The sidecar holds the optimiser, the grad scaler, the step, the RNG states, the
        data position and the weights' sha256 (so a pair torn apart by a kill between the
        two writes is refused on resume, not silently mixed).
        """
        path = Path(path)
        meta = {
            **self.provenance,
            "steps": self.step,
            "train_config": asdict(self.config),
            "metrics": _jsonable(metrics) if metrics is not None else None,
            "last_loss": self.history[-1] if self.history else None,
        }
        sha = save_checkpoint(path, self.model, encoding=self.encoding, meta=_jsonable(meta), camera=self.camera)
        sampler = self._sampler
        state = {
            "format": SIDECAR_FORMAT,
            "optimizer": self.optimizer.state_dict(),
            "step": self.step,
            "weights_sha256": sha,
            "scaler": self.amp.state_dict(),
            "rng": _rng_state(),
            "best": dict(self.best) if self.best else None,
            "data": None if sampler is None else _data_state(sampler),
        }
        atomic_torch_save(state, path.with_name(path.name + ".optim"))
        return sha

    def load_optimizer(self, checkpoint_path: str | Path) -> bool:
        """Restore the resumable state from ``<checkpoint>.optim`` if present (``--resume``).

        Optimiser and step always; the grad scaler, RNG states and data position when the
        sidecar has them (older sidecars: the position a fresh sampler would reach after
        ``step`` batches).  The learning rate of this run's config replaces the saved one,
        so a resumed run can continue with a lower rate.
        """
        side = Path(checkpoint_path)
        side = side.with_name(side.name + ".optim")
        if not side.is_file():
            return False
        state = torch.load(side, map_location="cpu", weights_only=True)
        expected = state.get("weights_sha256")
        if expected is not None:
            from e2depth_ros.model.checkpoint import state_dict_sha256

            if state_dict_sha256(self.model.state_dict()) != expected:
                msg = (
                    f"{side} belongs to other weights than {checkpoint_path} (a run killed between the two "
                    f"writes?): resume from the previous checkpoint-step file"
                )
                raise ConfigError(msg)
        self.optimizer.load_state_dict(state["optimizer"])
        for group in self.optimizer.param_groups:  # the configured learning rate wins over the saved one
            group["lr"] = self.config.lr_at(int(state["step"]) + 1)
        self.step = int(state["step"])
        self.amp.load_state_dict(state.get("scaler"))
        if state.get("best"):
            self.best = dict(state["best"])
        self._resume_state = state
        return True

    def _restore_resume_state(self, sampler: ClipSampler, clips: int) -> None:
        state = self._resume_state
        if state is None:
            if self.step:  # an optimiser loaded some other way: continue the stream as if from the start
                sampler.seek(sampler.position_after(self.step))
            return
        data = state.get("data")
        if data is None:
            sampler.seek(sampler.position_after(self.step))
        elif int(data["clips"]) != clips:
            log.warning(
                "the training set has %d clips, the checkpoint's had %d: starting epoch %d afresh",
                clips, int(data["clips"]), int(data["epoch"]) + 1,
            )  # fmt: skip
            sampler.seek(DataPosition(int(data["epoch"]) + 1, 0))
        elif data.get("shares") != _shares(sampler):
            log.warning(
                "the data shares are %s, the checkpoint's were %s: starting epoch %d afresh",
                _shares(sampler), data.get("shares"), int(data["epoch"]) + 1,
            )  # fmt: skip
            sampler.seek(DataPosition(int(data["epoch"]) + 1, 0))
        else:
            sampler.seek(DataPosition.from_dict(data))
        if state.get("rng"):
            _set_rng_state(state["rng"])
        self.position = DataPosition(sampler.position.epoch, sampler.position.slot)
        log.info("data position: epoch %d, slot %d", sampler.position.epoch, sampler.position.slot)


def _fixed_mmap_threshold(_worker_id: int) -> None:
    """In a loader worker: serve allocations over 128 KiB by mmap, always.

    glibc raises its mmap threshold to the largest block freed so far, after which every
    clip's (L, B, H, W) copy comes from the heap; the heap then fragmented here and a
    worker's RSS grew by ~130 MB per GB of clips read (flat with this, measured).
    """
    import ctypes

    with contextlib.suppress(OSError, AttributeError):  # not glibc: nothing to tune
        ctypes.CDLL("libc.so.6").mallopt(-3, 128 * 1024)  # M_MMAP_THRESHOLD


def _data_state(sampler: ClipSampler) -> dict:
    return {
        **sampler.position.to_dict(),
        "clips": sampler.length,
        "global_batch": sampler.global_batch,
        "world_size": sampler.world_size,
        "shares": _shares(sampler),
    }


def _shares(sampler: ClipSampler) -> list[float] | None:
    """The sampler's group shares as saved in a sidecar (None: uniform, as in older sidecars)."""
    return None if sampler.mix is None else [round(share, 12) for share in sampler.mix.shares]


def _rng_state() -> dict:
    np_state = np.random.get_state()
    return {
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
        "numpy": {
            "keys": torch.from_numpy(np_state[1].astype(np.int64)),
            "pos": int(np_state[2]),
            "has_gauss": int(np_state[3]),
            "cached_gaussian": float(np_state[4]),
        },
        "python": random.getstate(),
    }


def _set_rng_state(state: dict) -> None:
    torch.set_rng_state(state["torch"].cpu())
    if state.get("cuda") and torch.cuda.is_available() and len(state["cuda"]) == torch.cuda.device_count():
        torch.cuda.set_rng_state_all([s.cpu() for s in state["cuda"]])
    n = state["numpy"]
    keys = n["keys"].numpy().astype(np.uint32)
    np.random.set_state(("MT19937", keys, n["pos"], n["has_gauss"], n["cached_gaussian"]))
    py = state["python"]
    random.setstate((py[0], tuple(py[1]), py[2]))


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
