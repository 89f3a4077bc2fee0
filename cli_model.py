"""The model side of the ``starnet`` command line: fit, evaluate, predict, export, demo
(cli.py adds them to the root group beside the pipeline's commands)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TYPE_CHECKING

import typer

import cli_shell
from cli_shell import check_output_file, finite, positive, use_threads
from model.config import DEMO_EPOCHS
from pipeline.errors import InputError
from pipeline.infra.progress import console

if TYPE_CHECKING:
    from model.config import Recipe

#: The model commands, registered on cli.py's root group.
commands = typer.Typer()


_DATA, _BUDGET, _MODEL, _ABLATIONS = "Data and output", "Budget", "Model and recipe", "Ablations (Table I)"


@commands.command()
def fit(
    data: Path = typer.Option(Path("staged"), "--data", rich_help_panel=_DATA,
                              help="Staged data with tensor stores (`starnet sample`)."),
    out: Path = typer.Option(..., "--out", rich_help_panel=_DATA, help="Run folder to write."),
    resume: bool = typer.Option(False, "--resume", rich_help_panel=_DATA, help="Continue the run OUT holds."),
    overwrite: bool = typer.Option(False, "--overwrite", rich_help_panel=_DATA, help="Replace the run OUT holds."),
    init: Path | None = typer.Option(None, "--init", metavar="RUN", rich_help_panel=_DATA,
                                     help="Start from RUN's best weights."),
    cpu_budget: float = typer.Option(0.0, "--cpu-budget", min=0, callback=finite, metavar="MIN",
                                     show_default=False, rich_help_panel=_BUDGET,
                                     help="Stop after MIN CPU-minutes (0: no limit)."),
    time_budget: float = typer.Option(0.0, "--time-budget", min=0, callback=finite, metavar="MIN",
                                      show_default=False, rich_help_panel=_BUDGET,
                                      help="Stop after MIN wall-minutes (0: no limit)."),
    epochs: int | None = typer.Option(None, "--epochs", min=1, metavar="N", rich_help_panel=_BUDGET,
                                      help="Epochs at most (cpu: 20, or the budget's; paper: 10)."),
    threads: int | None = typer.Option(None, "--threads", min=0, metavar="N", rich_help_panel=_BUDGET,
                                       help="Torch CPU threads, 0: all cores (cpu: 1; paper: 0)."),
    device: str = typer.Option("cpu", "--device", rich_help_panel=_BUDGET, help="cpu or cuda."),
    seed: int = typer.Option(0, "--seed", metavar="N", rich_help_panel=_BUDGET,
                             help="Weights, batch order, validation subset."),
    model: str = typer.Option("starnet", "--model", metavar="NAME", rich_help_panel=_MODEL,
                              help="starnet, joint-starnet, joint-starnet-no-mask, vectornet, ffw-asp, "
                              "mlp or mlp-xy."),
    recipe: str = typer.Option("cpu", "--recipe", rich_help_panel=_MODEL,
                               help="cpu (best on a CPU budget) or paper."),
    batch_size: int | None = typer.Option(None, "--batch-size", min=1, metavar="N", rich_help_panel=_MODEL,
                                          help="Samples (joint: scenes) per step (cpu: 64; paper: 8)."),
    lr: float | None = typer.Option(None, "--lr", max=1, callback=positive, metavar="LR", rich_help_panel=_MODEL,
                                    help="Adam's learning rate (cpu: 7e-4; paper: 1e-4)."),
    settings: list[str] | None = typer.Option(None, "--set", metavar="KEY=VALUE", rich_help_panel=_MODEL,
                                              help="Any other setting (repeatable; `--set help`)."),
    no_map: bool = typer.Option(False, "--no-map", rich_help_panel=_ABLATIONS, help="Mask the map out."),
    no_neighbours: bool = typer.Option(False, "--no-neighbours", rich_help_panel=_ABLATIONS,
                                       help="Mask the other agents out."),
) -> None:
    """Train a model; validate each epoch; checkpoints, metrics.csv and config.json in OUT.

    Examples:

      starnet fit --out runs/starnet --cpu-budget 120

      starnet fit --model joint-starnet --init runs/starnet --out runs/joint --cpu-budget 60

      starnet fit --out runs/paper --recipe paper --device cuda

      starnet fit --out runs/starnet --set map_chunks=32 --set star_edges=undirected
    """
    if settings and "help" in settings:
        from model.config import RECIPES, lever_table

        sys.stdout.write(lever_table(RECIPES) + "\n")
        return
    chosen = _fit_recipe(recipe, model, threads, locals())
    from model.training.loop import fit as run

    report = run(data, out, model, chosen.model, chosen.train, device, resume, init, overwrite)
    console.print(report.summary(out))


#: `fit` options that set one TrainConfig field (option parameter -> field); --no-map and
#: --no-neighbours set ModelConfig's use_map / use_neighbours to their negation.
FIT_TRAIN_OPTIONS = {"epochs": "epochs", "batch_size": "batch_size", "lr": "lr", "seed": "seed",
                     "time_budget": "time_budget_min", "cpu_budget": "cpu_budget_min"}


def _fit_recipe(recipe: str, model: str, threads: int | None, options: dict) -> Recipe:
    """The named recipe as it applies to ``model``, every given `fit` option (``options``: the
    command's parameters; None: not given) and every ``--set`` replacing one setting; sets the
    recipe's threads before torch loads."""
    from model.config import RECIPES, apply_recipe, parse_levers

    size, model_settings, train_settings = parse_levers(options["settings"] or [])
    model_settings |= {"use_map": not options["no_map"], "use_neighbours": not options["no_neighbours"]}
    train_settings |= {field: options[name] for name, field in FIT_TRAIN_OPTIONS.items()}

    if recipe not in RECIPES:
        raise InputError("--recipe", f"unknown recipe {recipe!r}: one of {', '.join(RECIPES)}")
    # Threads first: the BLAS libraries read their settings when torch (imported next) loads them.
    use_threads(RECIPES[recipe].threads if threads is None else threads)
    from model.registry import recipe_for

    return apply_recipe(recipe_for(RECIPES[recipe], model), size=size, threads=threads, model=model_settings,
                        train=train_settings)


@commands.command()
def evaluate(
    runs: list[Path] | None = typer.Argument(None, help="`starnet fit` run folder(s); none: only the cv baseline."),
    data: Path | None = typer.Option(None, "--data", help="Sampled data folder (default: each run's own; "
                                     "without RUN: staged)."),
    split: str = typer.Option("val", "--split", help="Split to evaluate."),
    model: str = typer.Option("cv", "--model", help="Without RUN: the baseline to evaluate (cv)."),
    table: bool = typer.Option(False, "--table", help="The paper's Table I over every RUN, cv included."),
    json_out: Path | None = typer.Option(None, "--json", help="Also write the metrics as JSON."),
    markdown: Path | None = typer.Option(None, "--markdown", help="With --table: also write it as Markdown."),
    csv_out: Path | None = typer.Option(None, "--csv", help="With --table: also write it as CSV."),
    device: str = typer.Option("cpu", "--device", help="cpu or cuda."),
) -> None:
    """minADE/minFDE (m = 3) and the INTERACTION miss rate, per location and overall, next to cv.

    Examples:

      starnet evaluate --model cv --data staged --split val

      starnet evaluate runs/starnet --json starnet.json

      starnet evaluate --table runs/starnet runs/joint runs/vectornet --markdown table1.md --csv table1.csv
    """
    import json

    from model.inference.evaluate import evaluate_cv, evaluate_run, format_table
    from pipeline.errors import InputError as _InputError

    runs = runs or []
    for path, option in ((json_out, "--json"), (markdown, "--markdown"), (csv_out, "--csv")):
        check_output_file(path, option)
    if table:
        from model.inference.evaluate import write_table

        if not runs:
            raise InputError("--table", "name at least one RUN folder")
        sys.stdout.write(write_table(runs, split, data, device, json_out, markdown, csv_out) + "\n")
        return
    if len(runs) > 1:
        raise _InputError(" ".join(map(str, runs)), "several runs need --table")
    if runs == [] and model != "cv":
        raise _InputError(model, "unknown baseline (cv); trained models are evaluated by their RUN folder")
    from model.run import RunConfig, run_data

    data = run_data(runs[0], data) if runs else data or Path("staged")
    results = {}
    for run in runs:
        results[f"{RunConfig.load(run).model} ({run.name})"] = evaluate_run(run, data, split, device)
    results["cv"] = evaluate_cv(data, split)
    sys.stdout.write(format_table(split, results) + "\n")
    if json_out is not None:
        json_out.write_text(json.dumps({"split": split, "results": results}, indent=1))


@commands.command()
def predict(
    run: Path = typer.Argument(..., help="A `starnet fit` run folder."),
    data: Path | None = typer.Option(None, "--data", help="Staged data folder (default: the run's own)."),
    out: Path | None = typer.Option(None, "--out", help="Predictions folder (default: DATA/predictions, which "
                                    "`starnet query` reads; the run's name is its run= partition)."),
    split: str = typer.Option("val", "--split", help="Recordings of this split (all: every split)."),
    recording: str | None = typer.Option(None, "--recording", help="Only this recording (any split)."),
    every: int = typer.Option(0, "--every", min=0, help="Steps between t0s (0: the sampling stride, 15 = 1.5 s)."),
    batch_size: int = typer.Option(256, "--batch-size", min=1, help="Samples per forward pass (joint runs: a quarter "
                                   "as many scenes)."),
    threads: int = typer.Option(1, "--threads", min=0, help="CPU threads of torch (0: one per core)."),
    workers: int = typer.Option(1, "--workers", min=0, help="Processes that cut the next recordings' windows while "
                                "this one predicts."),
    device: str = typer.Option("cpu", "--device", help="cpu or cuda."),
) -> None:
    """Predict every vehicle with a whole past, future or not, into a `predictions` table (map frame).

    At each t0 (every --every steps) every vehicle present on all 25 past steps is predicted, with
    its neighbours and map cut as `sample` cuts them; joint runs predict each virtual ego's
    candidate set (chosen over the past). One Parquet file per recording, hive-partitioned
    (run, dataset, location); `starnet query` reads it as the `predictions` view. A rerun (or a
    run after a kill) predicts only what is missing or stale.

    Examples:

      starnet predict runs/starnet

      starnet predict runs/joint --data staged --recording 004 --every 5

      starnet query "SELECT location, count(*) FROM predictions GROUP BY ALL" --data staged
    """
    use_threads(threads)
    from model.inference.recordings import PredictSettings, predict_recordings
    from model.run import run_data

    data = run_data(run, data)
    settings = PredictSettings(None if split == "all" else split, recording, every, batch_size, device, workers)
    report = predict_recordings(run, data, out, settings)
    rate = report.targets / report.seconds if report.seconds else 0.0
    removed = f", {len(report.removed)} of recordings no longer staged removed" if report.removed else ""
    console.print(f"{report.recordings} recordings predicted ({report.current} already current{removed}): "
                  f"{report.targets} targets, {report.rows} rows, {rate:.0f} targets/s -> {report.out}")
    elsewhere = "" if out is None else f" --predictions {out}"
    console.print(f'query them: starnet query "SELECT * FROM predictions LIMIT 5" --data {data}{elsewhere}')


@commands.command()
def export(
    run: Path = typer.Argument(..., help="A `starnet fit` run folder (a single-agent model)."),
    out: Path = typer.Option(..., "--out", help="The file to write, FILE.pt2."),
    data: Path | None = typer.Option(None, "--data", help="Sampled data whose store gives the example batch "
                                     "(default: the run's own training data)."),
) -> None:
    """Export a trained single-agent run to one self-contained torch.export file (.pt2).

    It loads without StarNet's code, `torch.export.load(FILE).module()`, and takes the tensor
    store's batch as six tensors, any batch size: tracks, actions, map, map_mask, agent_mask,
    scalars (model/inference/export.py). It returns positions in each target's local frame and mode
    probabilities, the same as the run in PyTorch.

    Examples:

      starnet export runs/starnet --out starnet.pt2

      starnet export runs/mlp --out mlp.pt2 --data staged
    """
    check_output_file(out, "--out")
    from model.inference.export import export_run

    console.print(f"wrote {export_run(run, out, data)}")


@commands.command()
def demo(
    out: Path = typer.Option(Path("demo-out"), "--out", help="Folder for everything the demo makes."),
    minutes: float = typer.Option(4.0, "--minutes", max=1440, callback=positive,
                                  help="Simulated minutes per recording (3 recordings)."),
    epochs: int = typer.Option(DEMO_EPOCHS, "--epochs", min=1, max=10_000,
                               help="Epochs of StarNet (about a CPU-minute; the same figures every time)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the simulation, the sampling order and the training."),
    train_minutes: float | None = typer.Option(None, "--train-minutes", callback=positive, hidden=True,
                                               help="Deprecated and ignored: the demo trains --epochs."),
) -> None:
    """The whole tool on simulated data: simulate, prepare, sample, fit StarNet, evaluate vs cv, pictures.

    Examples:

      starnet demo

      starnet demo --out /tmp/demo --epochs 20
    """
    from model.demo import demo as run

    if train_minutes is not None:
        cli_shell.note("--train-minutes is deprecated and ignored: the demo trains --epochs, so that its figures "
                       "repeat")
    sys.stdout.write(run(out, minutes, epochs, seed) + "\n")
