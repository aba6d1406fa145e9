"""Command-line habits (issue 25): --version, a suggestion for a mistyped flag naming the
subcommand's help, no abbreviations, progress lines that fit the terminal and leave nothing of
a longer redraw, the compare progress weighted by the rungs' cost."""

from __future__ import annotations

import pytest

import loopgel
from loopgel.cli.main import main


def test_version(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.strip() == f"loopgel {loopgel.__version__}"


@pytest.mark.parametrize("argv, want", [
    (["run", "scenes/fig5a_bilayer.toml", "--solvr", "fem", "--out", "x"], "did you mean --solver?"),
    (["run", "scenes/fig5a_bilayer.toml", "--sol", "fem", "--out", "x"], "did you mean --solver?"),  # no abbreviation
    (["compare", "--fulll"], "did you mean --full?"),
])
def test_mistyped_flag_is_refused_with_a_suggestion_and_the_subcommands_help(argv, want, capsys, tmp_path):
    with pytest.raises(SystemExit) as e:
        main(argv)
    err = capsys.readouterr().err
    assert e.value.code == 2 and len(err.strip().splitlines()) == 1
    assert want in err and f"(see loopgel {argv[0]} --help)" in err and err.startswith(f"loopgel {argv[0]}: error:")


class _Tty:
    def __init__(self) -> None:
        self.text = ""

    def write(self, s: str) -> None:
        self.text += s

    def flush(self) -> None:
        pass

    def isatty(self) -> bool:
        return True


@pytest.mark.parametrize("columns", [80, 132])
def test_progress_redraws_fit_the_terminal_and_clear_a_longer_line(columns, monkeypatch):
    from loopgel.runner import progress

    monkeypatch.setenv("COLUMNS", str(columns))
    st = _Tty()
    bar = progress.Progress("fem fig7a_bilayer", stream=st, unit="increment")
    bar.update(0.5, "T=22 C F=0 its=53 " + "x" * 200)  # longer than any terminal
    assert st.text.count("\r") == 1
    bar._last_draw = 0.0
    bar.update(0.6, "its=5")
    draws = st.text.split("\r")[1:]
    assert len(draws) == 2 and all(len(d) == columns - 1 for d in draws)  # no wrap, all of the line covered
    assert draws[1].rstrip().endswith("its=5") and "53" not in draws[1]
    bar._last_draw = 0.0
    bar.update(0.7, "T=22 C F=0.0015 t=1.234 its=12")  # an FEM dynamic run's info fits 80 columns
    assert st.text.split("\r")[-1].rstrip().endswith("its=12")


def test_compare_progress_counts_rungs_by_cost():
    from loopgel.compare.report import RENDER_COST, rung_costs

    c = rung_costs([1, 2], [1])
    assert c == [1.0, 1.0, 1.0, 2.0, 1.0, 8.0, 8.0, RENDER_COST]
    # before the Q1 k = 2 rung (8 of 24): 33 %, not 5 of 7 rungs = 71 %
    assert sum(c[:5]) / sum(c) == pytest.approx(6 / 24)
