"""`starnet query` and the CLI surface."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import duckdb
import pytest

from pipeline.staging.prepare import prepare
from tests.fakes import write_interaction_release

REPO = Path(__file__).resolve().parents[1]


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(REPO / "cli.py"), *args], capture_output=True, text=True,
                          cwd=REPO, timeout=120)


@pytest.fixture(scope="module")
def staged(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("q")
    out = root / "staged"
    prepare("interaction", write_interaction_release(root / "raw", recordings=3), out, workers=1)
    return out


def test_csv_json_and_output_file(staged: Path, tmp_path: Path) -> None:
    sql = "SELECT recording, split, count(*) AS n FROM tracks JOIN recordings USING (dataset, location, recording) " \
          "GROUP BY ALL ORDER BY recording"
    csv = _cli("query", sql, "--data", str(staged), "--format", "csv")
    assert csv.returncode == 0, csv.stderr
    assert csv.stdout.splitlines() == ["recording,split,n", "000,train,320", "001,val,400", "002,train,480"]
    js = _cli("query", sql, "--data", str(staged), "--format", "json")
    assert json.loads(js.stdout) == [{"recording": "000", "split": "train", "n": 320},
                                     {"recording": "001", "split": "val", "n": 400},
                                     {"recording": "002", "split": "train", "n": 480}]
    target = tmp_path / "result.csv"
    _cli("query", sql, "--data", str(staged), "--format", "csv", "--output", str(target))
    assert target.read_text() == csv.stdout
    table = _cli("query", sql, "--data", str(staged))
    assert "001" in table.stdout and "val" in table.stdout
    for bad, why in ((tmp_path / "missing" / "r.csv", "does not exist"), (tmp_path, "is a folder")):
        proc = _cli("query", sql, "--data", str(staged), "--output", str(bad))
        lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
        assert proc.returncode == 1 and len(lines) == 1 and why in lines[0], proc.stderr
    assert not (tmp_path / "missing").exists()


def test_counts_equal_a_direct_duckdb_read(staged: Path) -> None:
    sql = f"SELECT count(*) FROM read_parquet('{staged}/tracks/**/*.parquet')"
    direct = duckdb.connect().execute(sql).fetchone()[0]
    ours = _cli("query", "SELECT count(*) AS n FROM tracks", "--data", str(staged), "--format", "csv")
    assert ours.stdout.splitlines()[1] == str(direct) == "1200"


def test_every_view_has_dataset_location_recording(staged: Path) -> None:
    for view in ("recordings", "tracks", "polylines", "lanelets"):
        res = _cli("query", f"SELECT dataset, location, recording FROM {view} LIMIT 1", "--data", str(staged),
                   "--format", "csv")
        assert res.returncode == 0, res.stderr
        assert res.stdout.splitlines()[1].startswith("interaction,DR_TEST_Road,")


def test_bad_sql_and_missing_data_are_one_line_errors(staged: Path, tmp_path: Path) -> None:
    bad = _cli("query", "SELECT nope FROM tracks", "--data", str(staged))
    assert bad.returncode == 1 and bad.stderr.count("\n") == 1 and "nope" in bad.stderr
    empty = _cli("query", "SELECT 1", "--data", str(tmp_path))
    assert empty.returncode == 1 and "no staged tables here" in empty.stderr


def _commands() -> list[list[str]]:
    """Every command path of the CLI (``sample show`` included), from the click tree typer builds."""
    import typer.main

    import cli

    root = typer.main.get_command(cli.app)
    ctx = typer.Context(root)
    paths = []
    for name in root.list_commands(ctx):
        cmd = root.get_command(ctx, name)
        paths.append([name])
        if isinstance(cmd, typer.core.TyperGroup):
            paths += [[name, sub] for sub in cmd.list_commands(ctx)]
    return paths


def test_every_command_has_examples_help_on_every_option_and_flags_as_flags() -> None:
    """``--help`` of every command has examples and help on each option; boolean flags
    (``--help`` too) show no ``<bool>`` value placeholder."""
    from typer.testing import CliRunner

    import cli

    paths = _commands()
    assert ["sample", "show"] in paths and len(paths) >= 9
    runner = CliRunner()
    for path in paths:
        res = runner.invoke(cli.app, [*path, "--help"], terminal_width=200)
        assert res.exit_code == 0 and "Examples" in res.output and f"starnet {' '.join(path)}" in res.output, path
        assert "<bool>" not in res.output, path
    import typer.main

    root = typer.main.get_command(cli.app)
    ctx = typer.Context(root)
    for path in paths:
        cmd = root
        for name in path:
            cmd = cmd.get_command(ctx, name)
        for param in cmd.params:
            assert param.param_type_name != "option" or param.help, (path, param.name)


def _one_line_error(proc: subprocess.CompletedProcess, *needles: str) -> None:
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 1 and len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert all(n in lines[0] for n in needles), lines[0]


def test_query_is_a_read_only_window(staged: Path, tmp_path: Path) -> None:
    """No statement writes, attaches, installs or reconfigures; no file outside the
    data folder is read; runtime SQL errors are one line; --unsafe lifts the rules."""
    shard = sorted((staged / "tracks").rglob("*.parquet"))[0]
    before = shard.read_bytes()
    outside = tmp_path / "outside.csv"
    outside.write_text("a\n41\n")
    refused = {
        f"COPY (SELECT 1 AS x) TO '{shard}' (FORMAT parquet)": "COPY statements are refused",
        f"ATTACH '{staged / 'new.db'}'": "ATTACH statements are refused",
        "INSTALL spatial": "INSTALL statements are refused",
        "SET enable_external_access = true": "SET statements are refused",
        "SELECT 1; CREATE TABLE t AS SELECT 1": "CREATE statements are refused",
        f"SELECT * FROM read_csv('{outside}')": "Permission Error",
        "SELECT CAST(recording || 'x' AS INTEGER) FROM tracks": "Conversion Error",
        "SELECT error('no such [bold]thing[/]')": "no such [bold]thing[/]",
    }
    for sql, why in refused.items():
        _one_line_error(_cli("query", sql, "--data", str(staged)), why)
    assert shard.read_bytes() == before and not (staged / "new.db").exists()
    ok = _cli("query", f"SELECT a + 1 AS b FROM read_csv('{outside}')", "--data", str(staged), "--unsafe",
              "--format", "csv")
    assert ok.returncode == 0 and ok.stdout.splitlines() == ["b", "42"], ok.stderr
    explain = _cli("query", "EXPLAIN SELECT count(*) FROM tracks", "--data", str(staged))
    assert explain.returncode == 0, explain.stderr


def test_version_pipeline_order_and_flags() -> None:
    version = _cli("--version")
    assert version.returncode == 0 and version.stdout.startswith("starnet ")
    listing = _cli("--help").stdout
    order = [listing.index(f"│ {name} ") for name in ("simulate", "prepare", "sample", "query", "fit", "evaluate")]
    assert order == sorted(order)
    sample_help = _cli("sample", "--help").stdout
    joint = next(line for line in sample_help.splitlines() if "--joint" in line)
    assert "<bool>" not in joint


def test_wide_results_print_vertically(staged: Path) -> None:
    wide = _cli("query", "SELECT * FROM tracks LIMIT 2", "--data", str(staged))
    lines = wide.stdout.splitlines()
    assert wide.returncode == 0 and lines[0] == "-- row 1 --" and lines.count("-- row 2 --") == 1
    assert any(line.split()[:2] == ["recording", "000"] for line in lines)
    narrow = _cli("query", "SELECT recording, count(*) AS n FROM tracks GROUP BY 1 ORDER BY 1", "--data", str(staged))
    assert "-- row" not in narrow.stdout and "320" in narrow.stdout
