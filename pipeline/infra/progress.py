"""Rich progress bars with counts and a rate, shared by every long-running command."""

from __future__ import annotations

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.text import Text

#: Diagnostics and progress go to stderr so stdout stays clean for query results. Messages quote
#: user data (paths, CSV values), so nothing printed is read as markup or emoji codes; a label in
#: colour goes through :func:`labelled`.
console = Console(stderr=True, soft_wrap=True, markup=False, emoji=False, highlight=False)


def labelled(label: str, style: str, message: object) -> Text:
    """``label`` in ``style``, then ``message`` literally: ``console.print(labelled("warning:", "yellow", m))``."""
    return Text.assemble((label, style), " ", str(message))


def progress_bar(transient: bool = False, disable: bool = False) -> Progress:
    """A bar showing done/total, a free ``rate`` field (e.g. '812k rows/s'), elapsed and ETA
    (``disable``: draw nothing, e.g. on the ranks other than 0 of a distributed run)."""
    return Progress(
        TextColumn("{task.description}", style="bold", markup=False),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[rate]}", markup=False),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=console,
        transient=transient,
        disable=disable,
    )


def human_rate(count: float, seconds: float, unit: str) -> str:
    """'812k rows/s' style rate text."""
    rate = count / seconds if seconds > 0 else 0.0
    for scale, suffix in ((1e6, "M"), (1e3, "k")):
        if rate >= scale:
            return f"{rate / scale:.1f}{suffix} {unit}/s"
    return f"{rate:.0f} {unit}/s"
