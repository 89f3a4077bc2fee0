"""The documentation is true: the command reference is what the CLI says, every relative link
resolves, the README's Python example runs as a script, and the pages stay readable in size."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
#: The Markdown the project writes (the virtual environment's and tests' temporary files aside).
PAGES = sorted(p for p in REPO.rglob("*.md") if not {".venv", ".git", "node_modules"} & set(p.parts)
               and "egg-info" not in str(p))
#: `typer cli.py utils docs`: the generator typer ships, run exactly as docs/cli.md says.
GENERATE_CLI_MD = [sys.executable, "-m", "typer", "cli.py", "utils", "docs", "--name", "starnet", "--output"]


def test_cli_reference_is_what_the_cli_generates(tmp_path: Path) -> None:
    fresh = tmp_path / "cli.md"
    subprocess.run([*GENERATE_CLI_MD, str(fresh)], cwd=REPO, check=True, capture_output=True, timeout=120)
    assert (REPO / "docs" / "cli.md").read_text() == fresh.read_text(), (
        "docs/cli.md is stale: run `python -m typer cli.py utils docs --name starnet --output docs/cli.md`")


def _anchors(page: Path) -> set[str]:
    """GitHub's heading anchors of a Markdown page: lower case, punctuation dropped, spaces -> '-'."""
    anchors = set()
    for line in page.read_text().splitlines():
        if line.startswith("#"):
            title = line.lstrip("#").strip().lower()
            anchors.add(re.sub(r"\s", "-", re.sub(r"[^\w\s-]", "", title)))
    return anchors


LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(REPO)) for p in PAGES])
def test_every_relative_link_resolves(page: Path) -> None:
    text = re.sub(r"```.*?```", "", page.read_text(), flags=re.S)  # code blocks hold no links
    broken = []
    for target in LINK.findall(text):
        if re.match(r"[a-z]+:", target):  # https:, mailto:
            continue
        path, _, anchor = target.partition("#")
        resolved = (page.parent / path).resolve() if path else page
        if not resolved.exists() or (anchor and resolved.suffix == ".md" and anchor not in _anchors(resolved)):
            broken.append(target)
    assert not broken, f"{page.relative_to(REPO)}: {broken}"


def test_the_pages_that_link_somewhere_are_checked() -> None:
    names = {str(p.relative_to(REPO)) for p in PAGES}
    assert {"README.md", "data/README.md", "benchmarks/README.md", "docs/cli.md", "docs/design.md",
            "docs/simulator.md", "docs/reliability.md"} <= names


def _python_example() -> str:
    readme = (REPO / "README.md").read_text()
    section = readme.split("## Python API", 1)[1]
    return section.split("```python\n", 1)[1].split("```", 1)[0]


def test_the_readme_python_example_runs_as_a_script(tmp_path: Path) -> None:
    """Pasted into a file and run, with no main guard: worker processes must not run the script
    again (they would prepare the same folder twice and break the pool)."""
    script = tmp_path / "example.py"
    script.write_text(_python_example())
    proc = subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True, timeout=900,
                          env=os.environ | {"PYTHONPATH": str(REPO)})
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out[-3000:]
    assert "Traceback" not in out and "3 of 3 epochs done" in proc.stdout
    assert (tmp_path / "prediction.png").stat().st_size > 10_000
    assert any((tmp_path / "staged" / "predictions").rglob("*.parquet"))


def _line_count(path: Path) -> int:
    return len(path.read_text().splitlines())


def test_the_front_pages_stay_short() -> None:
    assert _line_count(REPO / "README.md") <= 200
    assert _line_count(REPO / "benchmarks" / "README.md") <= 400
    proc = subprocess.run([sys.executable, str(REPO / "cli.py"), "fit", "--help"], capture_output=True, text=True,
                          env=os.environ | {"COLUMNS": "80"}, timeout=60)
    assert proc.returncode == 0 and len(proc.stdout.splitlines()) <= 60


#: What a user's page or the code's comments never say: the tracker's numbers, dates of
#: measurements, and how the project came to be.
HISTORY = re.compile(r"\b[Ii]ssues? #?\d+|\b20\d\d-\d\d-\d\d\b|\b(?:this|an earlier|a later|several) sessions?\b")


def test_no_page_comment_or_test_name_tells_the_projects_history() -> None:
    files = PAGES + sorted(p for folder in ("pipeline", "model", "tests", "benchmarks") for p in
                           (REPO / folder).rglob("*.py")) + sorted(REPO.glob("cli*.py")) + [REPO / "starnet.py"]
    hits = [f"{f.relative_to(REPO)}:{n}: {line.strip()}" for f in files if f != Path(__file__)
            for n, line in enumerate(f.read_text().splitlines(), 1) if HISTORY.search(line)]
    assert not hits, "\n".join(hits[:20])


def test_every_test_a_page_cites_exists() -> None:
    """docs/reliability.md (and any page) names its tests as tests/FILE.py::NAME: each is a test."""
    cited = {(f, name) for page in PAGES for f, name in re.findall(r"(tests/\w+\.py)::(\w+)", page.read_text())}
    assert cited, "no page cites a test"
    missing = [f"{f}::{name}" for f, name in sorted(cited)
               if not (REPO / f).is_file() or f"def {name}(" not in (REPO / f).read_text()]
    assert not missing, missing
