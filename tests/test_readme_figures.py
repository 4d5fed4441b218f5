"""The README's figure tables come from their commands: tools/readme_figures.py regenerates them."""

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "tools" / "readme_figures.py"


@pytest.fixture(scope="module")
def figures():
    spec = importlib.util.spec_from_file_location("readme_figures", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # its dataclasses look their module up
    spec.loader.exec_module(mod)
    yield mod
    del sys.modules[spec.name]


def test_every_block_of_the_readme_has_a_generator_and_back(figures):
    present = figures.blocks((ROOT / "README.md").read_text())
    assert set(present) == set(figures.FIGURES)
    for name, body in present.items():
        fig = figures.FIGURES[name]
        # the block prints the commands it comes from, and they are README commands
        assert body.startswith("From `"), (name, body[:80])
        for cmd in fig.commands:
            assert f"`{cmd}`" in body, (name, cmd)
            assert cmd.split()[0] in ("hopper", "python")


def test_tables_are_rectangular_markdown(figures):
    text = figures.table(["a", "b"], [[1, "x"], [2.5, "y"]])
    lines = text.splitlines()
    assert lines[0] == "| a | b |" and lines[1] == "|---|---|" and lines[3] == "| 2.5 | y |"
    with pytest.raises(ValueError, match="2 cells"):
        figures.table(["a", "b", "c"], [[1, 2]])
    # every generated block in the README is such a table: same cell count on every row
    for name, body in figures.blocks((ROOT / "README.md").read_text()).items():
        rows = [ln for ln in body.splitlines() if ln.startswith("|")]
        assert len(rows) >= 3, name
        assert len({ln.count("|") for ln in rows}) == 1, (name, rows)


def test_replace_block_touches_only_its_block(figures):
    text = ("a\n<!-- figures: x -->\nold x\n<!-- /figures -->\nb\n"
            "<!-- figures: y -->\nold y\n<!-- /figures -->\n")
    new = figures.replace_block(text, "x", "new x\n")
    assert figures.blocks(new) == {"x": "new x\n", "y": "old y\n"}
    assert new.startswith("a\n") and "\nb\n" in new


def test_the_model_table_is_what_its_commands_print():
    # a cheap block end to end: runs `hopper model show --json` and compares with the README
    r = subprocess.run([sys.executable, str(SCRIPT), "--check", "--only", "model"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr


@pytest.mark.slow
def test_the_sim_table_is_what_its_commands_print():
    r = subprocess.run([sys.executable, str(SCRIPT), "--check", "--only", "sim"],
                       capture_output=True, text=True, timeout=1800)
    assert r.returncode == 0, r.stdout + r.stderr
