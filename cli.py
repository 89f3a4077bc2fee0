"""The ``starnet`` command line: parse options, call one pipeline or model function, print.

Bad input anywhere surfaces as one line ``error: <file>: <problem>`` and exit status 1.
"""

from __future__ import annotations

import signal
import sys


def _interrupted_while_starting(signum: int, frame: object) -> None:
    sys.stderr.write("interrupted: nothing was started\n")
    raise SystemExit(130)


# A Ctrl-C during the imports below (a few tenths of a second) is one line, not a traceback from
# inside them; cli_shell.run puts the commands' own handler in place.
signal.signal(signal.SIGINT, _interrupted_while_starting)

from dataclasses import replace
from enum import Enum
from pathlib import Path

import typer

import cli_model
import cli_shell
from cli_shell import check_output_file, finite, positive, use_threads
from pipeline.errors import InputError
from pipeline.infra.progress import console, labelled

app = typer.Typer(
    name="starnet",
    help="StarNet: drone recordings (inD, INTERACTION) -> staged tables -> samples -> trained predictors.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    cls=cli_shell.InPipelineOrder,
)


def _version(show: bool) -> None:
    if show:
        from importlib.metadata import PackageNotFoundError, version

        try:
            sys.stdout.write(f"starnet {version('starnet')}\n")
        except PackageNotFoundError:
            sys.stdout.write("starnet (not installed: run from a source tree)\n")
        raise typer.Exit()


#: fit, evaluate, predict, export and demo live in cli_model.py; the root group lists every
#: command in pipeline order whatever module declares it.
app.registered_commands += cli_model.commands.registered_commands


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
    minutes: float = typer.Option(2.0, "--minutes", max=1440, callback=positive,
                                  help="Recorded minutes per recording."),
    recordings: int = typer.Option(1, "--recordings", min=1, max=100, help="Number of recordings."),
    seed: int = typer.Option(0, "--seed", help="Random seed; the same seed writes the same files."),
    first_recording: int = typer.Option(0, "--first-recording", min=0, max=999,
                                        help="Id of the first recording (XX_tracks.csv)."),
    rate: float = typer.Option(0.0, "--rate", min=0, max=60, callback=finite,
                               help="Vehicles per minute per entry lane; 0 = the map's default."),
    trucks: float = typer.Option(0.06, "--trucks", min=0, max=1, callback=finite,
                                 help="Share of trucks and buses among vehicles."),
    pedestrians: float = typer.Option(4.0, "--pedestrians", min=0, max=600, callback=finite,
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
    check_output_file(png, "--png")
    from pipeline.views.sample_plot import plot_sample

    plot_sample(data, sample_id, png)
    console.print(f"wrote {png}")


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
    check_output_file(png, "--png")
    from model.inference.prediction_plot import plot_prediction
    from model.run import run_data

    plot_prediction(run, run_data(run, data), sample_id, png)
    console.print(f"wrote {png}")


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
    check_output_file(out, "--out")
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
        use_threads(threads)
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

    check_output_file(output, "--output")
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
