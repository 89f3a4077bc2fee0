"""What wraps every ``starnet`` command: the root group (commands in pipeline order, flags shown
as flags) and the entry point's shell: one line per bad-input error with exit status 1, Ctrl-C
as one line with the command's resume hint, and the previous release's `fit` spellings.
Also the option checks every command shares. The commands themselves are in cli.py (the
pipeline's) and cli_model.py (the models').
"""

from __future__ import annotations

import contextlib
import sys
from pathlib import Path

import typer
from typer.core import TyperGroup

from pipeline.errors import InputError, os_error_line
from pipeline.infra.progress import console, labelled

#: The commands in the order a user runs them (click would sort them by name).
PIPELINE_ORDER = ("simulate", "prepare", "sample", "query", "fit", "evaluate", "predict", "export", "plot", "animate",
                  "demo")


def _flags_read_as_flags(command: typer.core.TyperCommand | TyperGroup, ctx: typer.Context) -> None:
    """Boolean flags (--help included) show no value placeholder: typer would print ``--joint <bool>``,
    which reads as if the flag took a value."""
    for param in command.get_params(ctx):
        if getattr(param, "is_flag", False):
            param.metavar = ""
    if isinstance(command, TyperGroup):
        for name in command.list_commands(ctx):
            _flags_read_as_flags(command.get_command(ctx, name), ctx)


class InPipelineOrder(TyperGroup):
    """The root command: subcommands listed in pipeline order, every flag shown as a flag."""

    def list_commands(self, ctx: typer.Context) -> list[str]:
        names = super().list_commands(ctx)
        return sorted(names, key=lambda n: PIPELINE_ORDER.index(n) if n in PIPELINE_ORDER else len(PIPELINE_ORDER))

    def make_context(self, info_name: str | None, args: list[str], parent: typer.Context | None = None,
                     **extra: object) -> typer.Context:
        _flags_read_as_flags(self, typer.Context(self, info_name=info_name))
        return super().make_context(info_name, args, parent, **extra)


try:  # the click that typer uses: its own copy in recent releases
    from typer._click.exceptions import ClickException as _ClickException
except ImportError:  # pragma: no cover - typer releases that depend on click
    from click.exceptions import ClickException as _ClickException


class Interrupted(BaseException):
    """Ctrl-C, raised in place of KeyboardInterrupt, which typer would turn into a silent exit 130."""


#: What an interrupted command keeps, and how to go on (the resume line of each command).
RESUME_HINTS = {
    "fit": "the run folder keeps its last finished epoch; rerun with --resume to continue",
    "prepare": "finished recordings are kept; rerun the same command to resume",
    "sample": "finished recordings are kept; rerun the same command to resume",
    "predict": "finished recordings are kept; rerun the same command to resume",
    "demo": "the staged data is kept; rerun the same command to go on (training starts again)",
}


def _interrupt(signum: int, frame: object) -> None:
    raise Interrupted


#: fit's options of the previous release that are ``--set`` keys now (flag pairs: key=true/false).
OLD_FIT_OPTIONS = {"--map-chunks": "map_chunks", "--neighbours": "neighbours", "--star-edges": "star_edges",
                   "--track-encoder": "track_encoder", "--gru-hidden": "gru_hidden", "--schedule": "schedule",
                   "--size": "size", "--max-val-samples": "max_val_samples", "--context-warmup": "context_warmup",
                   "--context-warmup-epochs": "context_warmup_epochs", "--scene-wta": "scene_wta"}
OLD_FIT_FLAGS = {f"--{prefix}{name}": (name.replace("-", "_"), not prefix) for name in
                 ("decoder-state", "context-restart", "context-residual", "joint-residual") for prefix in ("", "no-")}
#: fit's options of levers measured and not adopted: their off value is accepted, with a note.
REMOVED_FIT_OPTIONS = {"--neighbour-loss": "0", "--frozen-epochs": "0", "--decoder-head": "gru",
                       "--target-encoder": "shared"}


def old_fit_spellings(args: list[str]) -> list[str]:
    """``starnet fit``'s arguments with the previous release's option spellings rewritten as
    ``--set KEY=VALUE``, each with a one-line deprecation note; a removed lever's option is
    dropped where it asks for the lever off, else refused in one line."""
    if "fit" not in args or any(not a.startswith("-") for a in args[:args.index("fit")]):
        return args
    cut = args.index("fit") + 1
    head, rest, out = args[:cut], args[cut:], []
    while rest:
        arg = rest.pop(0)
        name, eq, inline = arg.partition("=")
        if name in OLD_FIT_OPTIONS or name in REMOVED_FIT_OPTIONS:
            value = inline if eq else (rest.pop(0) if rest else "")
            if name in REMOVED_FIT_OPTIONS:
                if _same_number(value, REMOVED_FIT_OPTIONS[name]):
                    note(f"{name} is gone (measured and not adopted); {name} {value} was its default: ignored")
                    continue
                raise InputError(name, "was measured and not adopted, and is gone (benchmarks/README.md, "
                                 "'Tried and not kept')")
            setting = f"{OLD_FIT_OPTIONS[name]}={value}"
        elif arg in OLD_FIT_FLAGS:
            key, on = OLD_FIT_FLAGS[arg]
            setting = f"{key}={'true' if on else 'false'}"
        else:
            out.append(arg)
            continue
        note(f"{name} is deprecated and goes in the next release: use --set {setting}")
        out += ["--set", setting]
    return head + out


def _same_number(value: str, default: str) -> bool:
    try:
        return float(value) == float(default)
    except ValueError:
        return value == default


def finite(value: float | None) -> float | None:
    """A float option's value, refused where it is not a finite number (a range check passes NaN)."""
    import math

    if value is not None and not math.isfinite(value):
        raise typer.BadParameter(f"{value} is not a finite number")
    return value


def positive(value: float | None) -> float | None:
    """A float option that must be a finite number above 0."""
    if value is not None and not (finite(value) > 0):
        raise typer.BadParameter(f"{value} is not above 0")
    return value


def check_output_file(path: Path | None, option: str = "the output") -> None:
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


def use_threads(threads: int) -> None:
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


def note(text: str) -> None:
    console.print(labelled("note:", "yellow", text))


#: The folder every command reads or writes when --data (prepare: --out) is not given.
DEFAULT_DATA = Path("staged")


def _default_named(exc: InputError, args: list[str]) -> str:
    """The error's line; where it names the default data folder that the user did not name, it
    says so (a user who never typed 'staged' learns where it came from)."""
    option = "--out" if "prepare" in args else "--data"
    given = any(a == option or a.startswith(option + "=") for a in args)
    where = Path(exc.where)
    if given or not (where == DEFAULT_DATA or DEFAULT_DATA in where.parents):
        return str(exc)
    return f"{exc.where}: {exc.problem} ({DEFAULT_DATA}/ is the default {option}; name the data with {option} DIR)"


def run(app: typer.Typer) -> None:
    """``app`` as the console script: one line per bad-input error, exit status 1; Ctrl-C: one line, 130."""
    import signal

    signal.signal(signal.SIGINT, _interrupt)
    try:
        sys.argv[1:] = old_fit_spellings(sys.argv[1:])
        code = app(prog_name="starnet", standalone_mode=False)
    except _ClickException as exc:  # a bad option or argument: one line, click's exit status (2)
        ctx = getattr(exc, "ctx", None)
        see = f" (see '{ctx.command_path} --help')" if ctx is not None else ""
        message = " ".join(exc.format_message().split())  # click folds lists of choices over lines
        if message:  # empty: the help was printed instead (no arguments given)
            console.print(labelled("error:", "red", message + see))
        sys.exit(exc.exit_code)
    except InputError as exc:
        console.print(labelled("error:", "red", _default_named(exc, sys.argv[1:])))  # user data: literally
        sys.exit(1)
    except OSError as exc:  # a full disk, a read-only folder, a path that is a file
        console.print(labelled("error:", "red", os_error_line(exc)))
        sys.exit(1)
    except Interrupted:
        command = next((a for a in sys.argv[1:] if a in PIPELINE_ORDER), "")
        hint = RESUME_HINTS.get(command, "nothing half-written is left; rerun the same command")
        console.print(labelled("interrupted:", "yellow", hint))
        sys.exit(130)
    sys.exit(code if isinstance(code, int) else 0)
