"""Every command's --help shows its module's first paragraph whole (issue 17: help cut mid-sentence)."""

import importlib

import pytest

# the commands whose description is their module docstring's first paragraph
COMMANDS = [
    "eval.demo",
    "eval.paper",
    "eval.benchmarks.decision",
    "eval.benchmarks.deploy",
    "eval.benchmarks.env",
    "eval.benchmarks.planner",
    "eval.benchmarks.robot",
    "eval.benchmarks.trapezoid",
    "eval.benchmarks.vecenv",
    "training.report",
    "training.proposal_report",
]


def _words(text: str) -> str:
    return " ".join(text.split())


@pytest.mark.parametrize("name", COMMANDS)
def test_help_shows_the_whole_first_paragraph(name, capsys):
    """`python -m eval.demo --help` ended with "..., then the paper's": the description was the
    docstring's first line, which stops mid-sentence."""
    module = importlib.import_module(name)
    with pytest.raises(SystemExit) as done:
        module.main(["--help"])
    assert done.value.code == 0
    shown = _words(capsys.readouterr().out)
    first = _words(module.__doc__.split("\n\n")[0])
    assert first in shown, f"{name} --help: {shown[:400]}"
