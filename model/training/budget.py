"""A run's wall and CPU seconds against its budgets, counting what it spent before a resume."""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass


@dataclass
class Budget:
    """Wall and CPU seconds of a run, counting what it spent before a resume, against its budgets."""

    spent: float = 0.0  # wall seconds before this process
    cpu_spent: float = 0.0  # CPU seconds (this process, all threads) before this process
    budget: float = 0.0  # wall seconds; 0: none
    cpu_budget: float = 0.0
    # Looked up at each call, not bound at import, so a test's fake clock reaches the start too.
    t_start: float = dataclasses.field(default_factory=lambda: time.perf_counter())
    cpu_start: float = dataclasses.field(default_factory=lambda: time.process_time())

    def wall_s(self) -> float:
        return self.spent + time.perf_counter() - self.t_start

    def cpu_s(self) -> float:
        return self.cpu_spent + time.process_time() - self.cpu_start

    def _shares(self) -> tuple[float, float]:
        """Shares of the wall and of the CPU budget used so far (0 for a budget not set)."""
        wall = self.wall_s() / self.budget if self.budget else 0.0
        cpu = self.cpu_s() / self.cpu_budget if self.cpu_budget else 0.0
        return wall, cpu

    def reached(self) -> str:
        """Which budget ended the run, as a user set it."""
        wall, cpu = self._shares()
        if cpu >= wall:
            return f"CPU budget reached ({self.cpu_s() / 60:.1f} of {self.cpu_budget / 60:g} CPU-minutes)"
        return f"time budget reached ({self.wall_s() / 60:.1f} of {self.budget / 60:g} minutes)"

    def used(self) -> float:
        """Share of the tighter of the wall and CPU budgets used so far (0 without budgets)."""
        return max(self._shares())
