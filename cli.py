"""The ``starnet`` command line: parse options, call one pipeline or model function, print.

Bad input anywhere surfaces as one line ``error: <file>: <problem>`` and exit status 1.
"""

from __future__ import annotations

import contextlib
import sys
from dataclasses import replace
from enum import Enum
from pathlib import Path
from typing import TYPE_CHECKING

import typer

import cli_shell
from model.config import DEMO_EPOCHS
from pipeline.errors import InputError
from pipeline.infra.progress import console, labelled

if TYPE_CHECKING:
    from model.config import Recipe


app = typer.Typer(
    name="starnet",
    help="StarNet: drone recordings (inD, INTERACTION) -> staged tables -> samples -> trained predictors.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    cls=cli_shell.InPipelineOrder,
)


def _finite(value: float | None) -> float | None:
    """A float option's value, refused where it is not a finite number (a range check passes NaN)."""
    import math

    if value is not None and not math.isfinite(value):
        raise typer.BadParameter(f"{value} is not a finite number")
    return value


def _positive(value: float | None) -> float | None:
    """A float option that must be a finite number above 0."""
    if value is not None and not (_finite(value) > 0):
        raise typer.BadParameter(f"{value} is not above 0")
    return value


def _version(show: bool) -> None:
    if show:
        from importlib.metadata import PackageNotFoundError, version

        try:
            sys.stdout.write(f"starnet {version('starnet')}\n")
        except PackageNotFoundError:
            sys.stdout.write("starnet (not installed: run from a source tree)\n")
        raise typer.Exit()


@app.callback()
def _main_options(
    show_version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                      help="Print the installed version and exit."),
) -> None:
    """StarNet: drone recordings (inD, INTERACTION) -> staged tables -> samples -> trained predictors."""


#: prepare's DATASET, spelled as the datasets spell themselves (any case is accepted).
DATASET_NAMES = ("interaction", "inD")


def _dataset_name(value: str) -> str:
    for name in DATASET_NAMES:
        if value.lower() == name.lower():
            return name
    raise typer.BadParameter(f"{value!r} is not one of {', '.join(DATASET_NAMES)}")


class OutputFormat(str, Enum):
    table = "table"
    csv = "csv"
    json = "json"


@app.command()
def prepare(
    dataset: str = typer.Argument(..., metavar="DATASET", callback=_dataset_name,
                                  help="The raw release's layout: interaction or inD."),
    raw: Path = typer.Option(..., "--raw", help="Folder of the raw release (official layout)."),
    out: Path = typer.Option(Path("staged"), "--out", help="Staged data folder (shared by all datasets)."),
    workers: int = typer.Option(0, "--workers", min=0, help="Worker processes; 0 = all cores."),
    skip_bad: bool = typer.Option(False, "--skip-bad", help="Stage good recordings, list the bad ones."),
) -> None:
    """Stage raw CSV tracks and Lanelet2 maps as Parquet tables (tracks, recordings, polylines, lanelets).

    Re-running skips everything that is current; an interrupted run resumes.

    Examples:

      starnet prepare interaction --raw ~/data/INTERACTION-Dataset-DR-v1_1 --out staged

      starnet prepare inD --raw ~/data/inD-dataset-v1.0 --out staged --workers 2
    """
    from pipeline.staging.prepare import prepare as run

    report = run(dataset, raw, out, workers or None, skip_bad)
    console.print(
        f"staged {len(report.staged)} outputs ({report.rows:,} track rows"
        f"{f', {len(report.resumed)} resumed' if report.resumed else ''}), {len(report.current)} current, "
        f"{len(report.skipped)} skipped, {len(report.removed)} removed in {report.seconds:.1f} s -> {out}"
    )
    for line in report.skipped:
        console.print(f"  skipped: {line}")


@app.command()
def simulate(
    out: Path = typer.Option(..., "--out", help="Folder to write (official inD layout: data/ and maps/lanelets/)."),
    map_spec: str = typer.Option("intersection", "--map",
                                 help="intersection, roundabout, merge, or a Lanelet2 .osm file."),
    minutes: float = typer.Option(2.0, "--minutes", max=1440, callback=_positive,
                                  help="Recorded minutes per recording."),
    recordings: int = typer.Option(1, "--recordings", min=1, max=100, help="Number of recordings."),
    seed: int = typer.Option(0, "--seed", help="Random seed; the same seed writes the same files."),
    first_recording: int = typer.Option(0, "--first-recording", min=0, max=999,
                                        help="Id of the first recording (XX_tracks.csv)."),
    rate: float = typer.Option(0.0, "--rate", min=0, max=60, callback=_finite,
                               help="Vehicles per minute per entry lane; 0 = the map's default."),
    trucks: float = typer.Option(0.06, "--trucks", min=0, max=1, callback=_finite,
                                 help="Share of trucks and buses among vehicles."),
    pedestrians: float = typer.Option(4.0, "--pedestrians", min=0, max=600, callback=_finite,
                                      help="Pedestrians per minute (on maps with walkways/crosswalks)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace the recordings OUT holds (the folder is "
                                   "replaced whole once the new one is written)."),
) -> None:
    """Simulate traffic and write it as inD recordings (25 Hz, tracker noise) that `prepare inD` reads.

    Examples:

      starnet simulate --out sim --map roundabout --minutes 10 --recordings 3 --seed 1

      starnet simulate --out sim --map ../shared/data/inD-maps/lanelets/01_bendplatz/location1.osm

      starnet prepare inD --raw sim --out staged
    """
    from pipeline.simulate.simulator import default_config
    from pipeline.simulate.simulator import simulate as run

    base = default_config(map_spec)
    cfg = replace(base, arrivals_per_minute=rate or base.arrivals_per_minute, truck_share=trucks,
                  pedestrians_per_minute=pedestrians)
    report = run(out, map_spec, minutes, recordings, seed, first_recording, cfg,
                 warn=lambda m: console.print(labelled("warning:", "yellow", m)), overwrite=overwrite)
    console.print(f"wrote {len(report.recordings)} recordings ({report.tracks:,} tracks, "
                  f"{report.rows:,} rows at 25 Hz) on location {report.location_id} -> {out}")


sample_app = typer.Typer(no_args_is_help=False)  # its help: the docstring of sample() below
app.add_typer(sample_app, name="sample")


@sample_app.callback(invoke_without_command=True)
def sample(
    ctx: typer.Context,
    data: Path = typer.Option(Path("staged"), "--data", help="Staged data folder (samples are written into it)."),
    joint: bool = typer.Option(False, "--joint",
                               help="Also write joint samples (virtual-ego candidate sets)."),
    split: str = typer.Option("all", "--split", help="train, val, test or all."),
    workers: int = typer.Option(0, "--workers", min=0, help="Worker processes; 0 = all cores."),
) -> None:
    """Cut staged recordings into samples (2.5 s past + 3 s future, stride 1.5 s) and build the tensor store.

    Examples:

      starnet sample --data staged --joint

      starnet sample --data staged --split val

      starnet sample show interaction:DR_USA_Intersection_EP0:000:124:7 --data staged --png sample.png
    """
    if ctx.invoked_subcommand is not None:
        return
    from pipeline.sampling.sampler import sample as run

    report = run(data, joint, split, workers or None)
    from pipeline.sampling.tensor_store import NO_WINDOW

    stores = ", ".join(f"{k} {v:,}" for k, v in report.stores.items()) or f"none ({NO_WINDOW})"
    console.print(f"{report.samples:,} samples, {report.joint_samples:,} joint samples ({report.staged} recordings "
                  f"sampled, {report.current} current) in {report.seconds:.1f} s; tensor stores: {stores}")


@sample_app.command("show")
def sample_show(
    sample_id: str = typer.Argument(..., help="A sample_id (samples) or joint_id (joint_samples)."),
    data: Path = typer.Option(Path("staged"), "--data", help="Staged data folder with samples."),
    png: Path = typer.Option(Path("sample.png"), "--png", help="Picture to write."),
) -> None:
    """Draw one sample in its local frame: map vectors by kind, the target's past and future, neighbours.

    Examples:

      starnet sample show interaction:DR_USA_Roundabout_FT:003:240:12 --png s.png

      starnet sample show interaction:DR_USA_Roundabout_FT:003:240:j12 --png joint.png
    """
    _check_output_file(png, "--png")
    from pipeline.views.sample_plot import plot_sample

    plot_sample(data, sample_id, png)
    console.print(f"wrote {png}")


_DATA, _BUDGET, _MODEL, _ABLATIONS = "Data and output", "Budget", "Model and recipe", "Ablations (Table I)"


@app.command()
def fit(
    data: Path = typer.Option(Path("staged"), "--data", rich_help_panel=_DATA,
                              help="Staged data with tensor stores (`starnet sample`)."),
    out: Path = typer.Option(..., "--out", rich_help_panel=_DATA, help="Run folder to write."),
    resume: bool = typer.Option(False, "--resume", rich_help_panel=_DATA, help="Continue the run OUT holds."),
    overwrite: bool = typer.Option(False, "--overwrite", rich_help_panel=_DATA, help="Replace the run OUT holds."),
    init: Path | None = typer.Option(None, "--init", metavar="RUN", rich_help_panel=_DATA,
                                     help="Start from RUN's best weights."),
    cpu_budget: float = typer.Option(0.0, "--cpu-budget", min=0, callback=_finite, metavar="MIN",
                                     show_default=False, rich_help_panel=_BUDGET,
                                     help="Stop after MIN CPU-minutes (0: no limit)."),
    time_budget: float = typer.Option(0.0, "--time-budget", min=0, callback=_finite, metavar="MIN",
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
    lr: float | None = typer.Option(None, "--lr", max=1, callback=_positive, metavar="LR", rich_help_panel=_MODEL,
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
    _use_threads(RECIPES[recipe].threads if threads is None else threads)
    from model.registry import recipe_for

    return apply_recipe(recipe_for(RECIPES[recipe], model), size=size, threads=threads, model=model_settings,
                        train=train_settings)


def _use_threads(threads: int) -> None:
    """``threads`` CPU threads for torch (intra- and inter-op) and for the BLAS libraries, which
    read their variables when first loaded, before torch or numpy is imported (0: their defaults)."""
    import os

    if threads > 0:
        for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
            os.environ[var] = str(threads)
    import torch

    if threads > 0:
        torch.set_num_threads(threads)
        # Fails once set, or once parallel work has started in this process: then it stays.
        with contextlib.suppress(RuntimeError):
            torch.set_num_interop_threads(threads)


@app.command()
def plot(
    run: Path = typer.Argument(..., help="A `starnet fit` run folder."),
    sample_id: str = typer.Argument(..., help="A sample_id from any split's tensor store."),
    data: Path | None = typer.Option(None, "--data", help="Sampled data folder (default: the run's own)."),
    png: Path = typer.Option(Path("prediction.png"), "--png", help="Picture to write."),
) -> None:
    """Draw a run's predicted modes (with probabilities) over the map, with the ground truth.

    Examples:

      starnet plot runs/starnet inD:05_intersection:01:340:12 --png p.png
    """
    _check_output_file(png, "--png")
    from model.inference.prediction_plot import plot_prediction
    from model.run import run_data

    plot_prediction(run, run_data(run, data), sample_id, png)
    console.print(f"wrote {png}")


@app.command()
def demo(
    out: Path = typer.Option(Path("demo-out"), "--out", help="Folder for everything the demo makes."),
    minutes: float = typer.Option(4.0, "--minutes", max=1440, callback=_positive,
                                  help="Simulated minutes per recording (3 recordings)."),
    epochs: int = typer.Option(DEMO_EPOCHS, "--epochs", min=1, max=10_000,
                               help="Epochs of StarNet (about a CPU-minute; the same figures every time)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the simulation, the sampling order and the training."),
    train_minutes: float | None = typer.Option(None, "--train-minutes", callback=_positive, hidden=True,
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


@app.command()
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
        _check_output_file(path, option)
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


def _check_output_file(path: Path | None, option: str = "the output") -> None:
    """An output file's path is usable before the work that fills it starts, and lies in no
    folder another command owns (a staged data, predictions, run or raw folder)."""
    if path is None:
        return
    if path.is_dir():
        raise InputError(path, "is a folder; name the file to write")
    if not path.parent.is_dir():
        raise InputError(path, f"its folder {path.parent} does not exist")
    from pipeline.infra.ownership import check_output

    check_output(path, option)


@app.command()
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
    _use_threads(threads)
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


@app.command()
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
    _check_output_file(out, "--out")
    from model.inference.export import export_run

    console.print(f"wrote {export_run(run, out, data)}")


@app.command()
def animate(
    old_data: Path | None = typer.Argument(None, hidden=True, metavar="[DATA]"),
    data: Path | None = typer.Option(None, "--data", help="Staged data folder (default: the --run's own, "
                                     "else staged)."),
    recording: str = typer.Option(..., "--recording", help="RECORDING, or LOCATION/RECORDING where the name is "
                                  "not unique (INTERACTION numbers its recordings per scenario)."),
    first: int | None = typer.Option(None, "--from", min=0, help="First 10 Hz step (default: the recording's first)."),
    last: int | None = typer.Option(None, "--to", min=0, help="Last step (default: one minute after --from)."),
    run: Path | None = typer.Option(None, "--run", help="Also draw this run's predicted modes, refreshed at "
                                    "every t0 (predicted on the fly), and the recorded future."),
    out: Path = typer.Option(Path("animation.gif"), "--out", help="FILE.gif, FILE.html (a self-contained "
                             "player) or FILE.mp4 (needs ffmpeg)."),
    every: int = typer.Option(0, "--every", min=0, help="With --run: steps between t0s (0: the sampling stride)."),
    threads: int = typer.Option(1, "--threads", min=0, help="With --run: CPU threads of torch."),
    follow: str | None = typer.Option(None, "--follow", metavar="TRACK", help="Frame this track_id's path over "
                                      "the shown steps (default: where the vehicles are)."),
) -> None:
    """A recording as a moving picture: map, agents as oriented boxes with ids and trails, predictions.

    Examples:

      starnet animate --recording 01 --out scene.gif

      starnet animate --recording DR_USA_Roundabout_FT/004 --run runs/starnet --out ft.html

      starnet animate --recording 01 --from 300 --to 500 --run runs/starnet --follow 12 --out turn.mp4
    """
    _check_output_file(out, "--out")
    if old_data is not None:
        if data is not None:
            raise InputError(old_data, "give the data folder once, as --data")
        cli_shell.note(f"`starnet animate DATA` is deprecated and goes in the next release: use --data {old_data}")
        data = old_data
    if data is None:
        from model.run import run_data

        data = run_data(run, None) if run is not None else Path("staged")
    from pipeline.views.animate import find_recording, load_scene, render

    predictions = None
    if run is not None:
        _use_threads(threads)
        from model.inference.recordings import PredictSettings, predict_recording

        dataset, location, name = find_recording(data, recording)
        predictions = predict_recording(run, data, dataset, location, name, PredictSettings(every=every))
    scene = load_scene(data, recording, first, last, predictions, follow)
    console.print(f"wrote {render(scene, out)} ({len(scene.steps)} frames)")


@app.command()
def query(
    sql: str = typer.Argument(..., help="SQL over the views recordings, tracks, polylines, lanelets, samples, ..."),
    data: Path = typer.Option(Path("staged"), "--data", help="Staged data folder."),
    fmt: OutputFormat = typer.Option(OutputFormat.table, "--format", help="table, csv (with header) or json."),
    output: Path | None = typer.Option(None, "--output", help="Write the result to this file instead of stdout."),
    unsafe: bool = typer.Option(False, "--unsafe", help="Lift the read-only rules: any statement (COPY, "
                                "ATTACH, INSTALL, ...) and any file on the machine."),
    rows: int = typer.Option(50, "--rows", min=1, max=100_000,
                             help="With --format table: show at most this many rows (the rest is counted)."),
    memory_limit: str | None = typer.Option(None, "--memory-limit", help="DuckDB's memory limit, e.g. 4GB "
                                            "(default: a quarter of this machine's memory)."),
    predictions: Path | None = typer.Option(None, "--predictions", help="The predictions view's folder "
                                            "(default: DATA/predictions; name the one `predict --out` wrote)."),
) -> None:
    """Run SQL (DuckDB) over every staged table.

    By default a query only reads: SELECT (and EXPLAIN) statements, files under --data only,
    no extension installs; --unsafe lifts these rules. A table in the terminal shows the first
    --rows rows and says how many it left out; csv and json stream every row (to --output, or
    stdout), in bounded memory.

    Examples:

      starnet query "SELECT split, count(*) FROM recordings GROUP BY split"

      starnet query "SELECT * FROM tracks LIMIT 5" --format csv --output head.csv

      starnet query "SELECT * FROM tracks" --format csv --output /tmp/tracks.csv --memory-limit 2GB

      starnet query "SELECT run, count(*) FROM predictions GROUP BY run" --predictions /tmp/preds
    """
    from pipeline.views.query import open_query, write_query_output

    _check_output_file(output, "--output")
    if output is not None:
        from pipeline.infra.ownership import check_output

        check_output(output, "--output", inputs=(data,) + ((predictions,) if predictions else ()))
    result = open_query(data, sql, unsafe, memory_limit, predictions)
    write_query_output(result, fmt.value, rows, data, output, sys.stdout)


def main() -> None:
    """Console-script entry (cli_shell.run: error lines, interrupts, old spellings)."""
    cli_shell.run(app)


if __name__ == "__main__":
    main()
