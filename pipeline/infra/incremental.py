"""One incremental run, the protocol every stage that writes files follows (docs/design.md §6).

A stage declares its jobs and how a job's outputs are known current (:class:`Freshness`: the
outputs, their inputs, the settings hash); :func:`plan` sorts the jobs into current ones,
ones a killed run finished (adopted as they are) and stale ones; :func:`run_recorded` runs the
stale ones in the worker pool, hands each result to the stage to write and record, and shows
progress. Landing (one rename per output) and pruning stay with the stage's folder rules: the
staging area for prepare and sample, the predictions folder's manifest for predict.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Generic, TypeVar

from pipeline.errors import InputError
from pipeline.infra.parallel import run_jobs
from pipeline.infra.progress import human_rate, progress_bar
from pipeline.infra.store import Inputs, Manifest, StagingArea

J = TypeVar("J")


def _no_source(job: Any) -> str:
    return ""


@dataclass(frozen=True)
class Freshness(Generic[J]):
    """When a job's outputs are current in a manifest: recorded with ``config_hash``, from
    inputs of the same content (and, where the stage has one, the same per-job ``source``
    settings); ``empty_ok``: a job that had nothing to write is recorded as empty."""

    config_hash: str
    outputs: Callable[[J], tuple[str, ...]]
    inputs: Callable[[J], Inputs]
    source: Callable[[J], str] = _no_source
    empty_ok: bool = False

    def current_in(self, manifest: Manifest, job: J) -> bool:
        inputs, source = self.inputs(job), self.source(job)
        return all(manifest.is_current(o, self.config_hash, inputs, source, empty_ok=self.empty_ok)
                   for o in self.outputs(job))


@dataclass
class Plan(Generic[J]):
    """The jobs of a run by what they need: nothing (current), landing only (adopted: finished
    in the staging area by a killed run), or running (todo)."""

    current: list[J] = field(default_factory=list)
    adopted: list[J] = field(default_factory=list)
    todo: list[J] = field(default_factory=list)


def open_staged(root: Path, manifest_name: str) -> tuple[Manifest, StagingArea]:
    """A staged run's two manifests: the folder's own, and the staging area's beside it, where
    the run's outputs wait (and a killed run's finished ones are found) until they land."""
    return Manifest(root, manifest_name), StagingArea(root, manifest_name)


def plan(jobs: list[J], fresh: Freshness[J], manifest: Manifest, staged: Manifest | None = None) -> Plan[J]:
    """Sort ``jobs`` by ``manifest`` (the folder's) and ``staged`` (the staging area's, if any)."""
    result: Plan[J] = Plan()
    for job in jobs:
        if fresh.current_in(manifest, job):
            result.current.append(job)
        elif staged is not None and fresh.current_in(staged, job):
            result.adopted.append(job)
        else:
            result.todo.append(job)
    return result


def run_recorded(todo: list[J], work: Callable[[J], Any], record: Callable[[J, Any], int], *, label: str,
                 unit: str, workers: int | None, size: Callable[[J], int],
                 skip: Callable[[InputError], None] | None = None, ahead: int | None = None,
                 inline: bool = True) -> None:
    """Run ``work`` over ``todo`` in the worker pool (biggest first) and hand each result to
    ``record``, which writes and records it and returns how many ``unit`` it counted (the
    progress bar's rate). Bad input of a job raises, or goes to ``skip`` (``--skip-bad``)."""
    t0, done = time.perf_counter(), 0
    with progress_bar() as bar:
        task = bar.add_task(label, total=len(todo), rate="")
        for job, result in run_jobs(work, todo, workers, size=size, ahead=ahead, inline=inline):
            if isinstance(result, InputError):
                if skip is None:
                    raise result
                skip(result)
            else:
                done += record(job, result)
            bar.update(task, advance=1, rate=human_rate(done, time.perf_counter() - t0, unit))
