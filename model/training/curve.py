"""RUN/curve.png: a run's training curve from its metrics.csv (training loss, val minADE3 and
minFDE3 per epoch), drawn at the end of ``starnet fit``."""

from __future__ import annotations

import csv
from pathlib import Path

from pipeline.infra.store import atomic_path


def draw_training_curve(metrics: Path, png: Path) -> None:
    """Write ``png`` from ``metrics`` (one row per epoch; val columns when the data has a val split)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with Path(metrics).open() as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        return
    epochs = [int(r["epoch"]) for r in rows]
    fig, (loss_ax, val_ax) = plt.subplots(1, 2, figsize=(10, 4))
    loss_ax.plot(epochs, [float(r["train_loss"]) for r in rows], marker="o", label="loss")
    loss_ax.plot(epochs, [float(r["train_reg"]) for r in rows], marker=".", label="regression (WTA)")
    loss_ax.set(xlabel="epoch", ylabel="training loss", title="training")
    loss_ax.legend()
    if "val_minFDE" in rows[0]:
        for key, label in (("val_minADE", "minADE3"), ("val_minFDE", "minFDE3")):
            val_ax.plot(epochs, [float(r[key]) for r in rows], marker="o", label=label)
        val_ax.set(xlabel="epoch", ylabel="m", title=f"validation ({rows[0].get('val_samples', '?')} samples)")
        val_ax.legend()
    else:
        val_ax.set_axis_off()
        val_ax.text(0.5, 0.5, "no val split", ha="center", va="center")
    fig.tight_layout()
    tmp = atomic_path(Path(png))
    try:
        fig.savefig(tmp, format="png", dpi=100)
        tmp.replace(png)
    finally:
        plt.close(fig)
        tmp.unlink(missing_ok=True)
