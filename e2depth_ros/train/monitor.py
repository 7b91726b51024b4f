"""What rank 0 writes while a run goes: progress, ``metrics.csv``, TensorBoard events, pictures.

- ``metrics.csv``: one row per logged step (``kind=train``) and per validation
  (``kind=val``), flushed at once so ``tail -f`` and spreadsheets see it live.  A run
  resumed into the same directory keeps the rows up to its start step and drops any
  that a killed run had logged past its last checkpoint.
- ``--tensorboard``: the same scalars plus the preview strip as event files in
  ``<out>/tensorboard`` (``torch.utils.tensorboard`` when the ``tensorboard`` package
  is installed, else ``tensorboardX``, which ``make setup`` installs: it writes the
  same files with protobuf alone).
- ``curves.png`` (train loss, validation abs_rel and δ1) and ``preview.png`` (a few
  validation frames: events | prediction | ground truth | error) at every validation
  and at the end.
"""

from __future__ import annotations

import csv
import logging
import math
import time
from pathlib import Path

from e2depth_ros.errors import ConfigError
from e2depth_ros.train.plots import plot_curves, plot_preview, plotting_available
from e2depth_ros.train.progress import ProgressBar, format_eta

__all__ = ["CSV_COLUMNS", "RunMonitor", "open_summary_writer"]

log = logging.getLogger("e2depth.train")

CSV_COLUMNS = (
    "kind", "step", "epoch", "loss", "si", "grad", "lr", "samples_per_s", "elapsed_s",
    "abs_rel", "rmse", "delta1", "official_abs_rel", "frames", "seq_abs_rel", "seq_delta1",
)  # fmt: skip


def open_summary_writer(log_dir: Path, purge_step: int | None = None):
    """A TensorBoard ``SummaryWriter``: torch's (needs ``tensorboard``) or tensorboardX's."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        try:
            from tensorboardX import SummaryWriter
        except ImportError as err:
            msg = "--tensorboard needs the tensorboard or tensorboardX package (pip install tensorboardX)"
            raise ConfigError(msg) from err
    return SummaryWriter(str(log_dir), purge_step=purge_step)


class RunMonitor:
    """Progress, CSV, TensorBoard and PNGs of one run; only rank 0 creates one."""

    def __init__(
        self,
        out_dir: Path | None,
        *,
        total_steps: int,
        start_step: int,
        progress: str = "lines",
        tensorboard: bool = False,
        pictures: bool = True,
        depth_range: tuple[float, float] = (1.0, 80.0),
    ) -> None:
        self.out_dir = Path(out_dir) if out_dir is not None else None
        self.start_step, self.total_steps = start_step, total_steps
        self.depth_range = depth_range
        self.t0 = time.perf_counter()
        self.bar = ProgressBar(total_steps) if progress == "bar" else None
        self.train_rows: list[dict] = []
        self.val_rows: list[dict] = []
        self._csv = None
        self.writer = None
        self.pictures = pictures and self.out_dir is not None and plotting_available()
        if pictures and self.out_dir is not None and not self.pictures:
            log.warning("matplotlib is not installed: no curves.png / preview.png (pip install matplotlib pillow)")
        if self.out_dir is None:
            return
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self._open_csv(self.out_dir / "metrics.csv")
        if tensorboard:
            self.writer = open_summary_writer(self.out_dir / "tensorboard", purge_step=start_step or None)

    def _open_csv(self, path: Path) -> None:
        kept: list[dict] = []
        if path.is_file():
            with path.open(newline="") as fh:
                reader = csv.DictReader(fh)
                # an older run's file (fewer columns) is kept too: its rows leave the new columns empty
                if reader.fieldnames and set(reader.fieldnames) <= set(CSV_COLUMNS):
                    kept = [r for r in reader if r["step"] and int(r["step"]) <= self.start_step]
        self._csv = path.open("w", newline="")
        self._writer = csv.DictWriter(self._csv, CSV_COLUMNS)
        self._writer.writeheader()
        for row in kept:
            self._writer.writerow(row)
            target = self.train_rows if row["kind"] == "train" else self.val_rows
            target.append({k: _number(v) for k, v in row.items()})
        self._csv.flush()

    def _row(self, row: dict) -> None:
        if self._csv is not None:
            self._writer.writerow({k: row.get(k, "") for k in CSV_COLUMNS})
            self._csv.flush()

    # -- events ----------------------------------------------------------------------------
    def train_step(self, step: int, out: dict, *, epoch: int, lr: float, samples_per_s: float, logged: bool) -> None:
        """Every step: redraw the bar; on logged steps also a CSV row, TensorBoard scalars and the log line."""
        done = step - self.start_step
        elapsed = time.perf_counter() - self.t0
        eta = (self.total_steps - done) * elapsed / done if done else math.inf
        if self.bar is not None:
            self.bar.update(done, loss=out["loss"], samples_per_s=samples_per_s, eta_s=eta, force=logged)
        if not logged:
            return
        row = {"kind": "train", "step": step, "epoch": epoch, "lr": lr, "samples_per_s": samples_per_s,
               "elapsed_s": round(elapsed, 3), **{k: out[k] for k in ("loss", "si", "grad")}}  # fmt: skip
        self.train_rows.append(row)
        self._row(row)
        if self.writer is not None:
            for k in ("loss", "si", "grad", "samples_per_s", "lr"):
                self.writer.add_scalar(f"train/{k}", row[k], step)
        log.info(
            "step %d loss %.5f (si %.5f grad %.5f) %.2f steps/s %.1f samples/s ETA %s",
            step, out["loss"], out["si"], out["grad"], done / max(elapsed, 1e-9), samples_per_s, format_eta(eta),
        )  # fmt: skip

    def validation(self, step: int, val: dict, previews: list[dict]) -> None:
        m = val["metric"]["all"]
        row = {"kind": "val", "step": step, "abs_rel": m["abs_rel"], "rmse": m["rmse"], "delta1": m["delta1"],
               "official_abs_rel": val["official"]["all"]["abs_rel"], "frames": val["frames"],
               "seq_abs_rel": val["sequence_mean"].get("abs_rel", math.nan),
               "seq_delta1": val["sequence_mean"].get("delta1", math.nan),
               "elapsed_s": round(time.perf_counter() - self.t0, 3)}  # fmt: skip
        self.val_rows.append(row)
        self._row(row)
        if self.writer is not None:
            for k in ("abs_rel", "rmse", "delta1", "official_abs_rel", "seq_abs_rel", "seq_delta1"):
                self.writer.add_scalar(f"val/{k}", row[k], step)
        self.draw(previews, step)

    def draw(self, previews: list[dict] | None, step: int) -> None:
        """Rewrite ``curves.png`` (and ``preview.png`` when there are preview frames)."""
        if not self.pictures:
            return
        try:
            plot_curves(self.out_dir / "curves.png", self.train_rows, self.val_rows)
            if previews:
                plot_preview(self.out_dir / "preview.png", previews, depth_range=self.depth_range, title=f"step {step}")
                if self.writer is not None:
                    self._preview_to_tensorboard(step)
        except Exception as err:  # a picture must never stop a training run
            log.warning("could not draw the run's pictures: %s: %s", type(err).__name__, err)

    def _preview_to_tensorboard(self, step: int) -> None:
        import numpy as np
        from matplotlib import image

        rgb = image.imread(self.out_dir / "preview.png")[..., :3]
        self.writer.add_image("val/preview", np.ascontiguousarray(rgb.transpose(2, 0, 1)), step)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
        if self.writer is not None:
            self.writer.close()
        if self._csv is not None:
            self._csv.close()
            self._csv = None


def _number(text: str) -> object:
    try:
        return float(text) if text not in ("",) else None
    except ValueError:
        return text
