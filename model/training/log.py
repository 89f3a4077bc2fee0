"""What a training run writes as it goes: metrics.csv, TensorBoard (when installed) and one
console line per epoch."""

from __future__ import annotations

import csv
from pathlib import Path

from pipeline.infra.progress import console
from pipeline.infra.store import written_atomically


def log_epoch(out: Path, row: dict, board, fresh: bool = False) -> None:
    """metrics.csv (``fresh``: a new one in place of a replaced run's), TensorBoard (when
    installed) and the console line of one epoch."""
    append_csv(out / "metrics.csv", row, fresh)
    if board is not None:
        for k, v in row.items():
            if k != "epoch":
                board.add_scalar(k, v, row["epoch"])
        board.flush()
    console.print(epoch_line(row))


def epoch_line(row: dict) -> str:
    """One epoch as one console line of at most 100 columns (metrics.csv keeps every column)."""
    parts = [f"epoch {row['epoch']:>3}", f"loss {row['train_loss']:.4f}"]
    if "val_minFDE" in row:
        parts.append(f"val minADE {row['val_minADE']:.3f} minFDE {row['val_minFDE']:.3f} MR {row['val_MR']:.3f}")
    parts += [f"lr {row['lr']:.1e}", f"{row['cpu_s']:.0f} CPU-s"]
    return "  ".join(parts)


def tensorboard(out: Path):
    """A SummaryWriter when tensorboard is installed (it is optional), else None."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        return None
    return SummaryWriter(str(out / "tensorboard"))


def append_csv(path: Path, row: dict, fresh: bool = False) -> None:
    """One row appended; ``fresh`` (or no file yet): a new file with its header, atomically."""
    if fresh or not path.is_file():
        with written_atomically(path) as tmp, tmp.open("w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=list(row))
            writer.writeheader()
            writer.writerow(row)
        return
    with path.open("a", newline="") as fh:
        csv.DictWriter(fh, fieldnames=list(row)).writerow(row)


def best_row(path: Path, epoch: int) -> dict[str, float]:
    if not path.is_file():
        return {}
    with path.open() as fh:
        for row in csv.DictReader(fh):
            if int(row["epoch"]) == epoch:
                return {k: float(v) for k, v in row.items() if k.startswith("val_")}
    return {}
