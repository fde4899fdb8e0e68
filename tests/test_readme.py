"""The README's two commands come first, and .ci/run runs the test command verbatim."""

import os
import re

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _blocks():
    with open(os.path.join(ROOT, "README.md"), encoding="utf-8") as fh:
        text = fh.read()
    return text, re.findall(r"```(?:bash|sh)?\n(.*?)```", text, flags=re.S)


def _commands(path):
    with open(path, encoding="utf-8") as fh:
        return [ln.strip() for ln in fh if ln.strip() and not ln.lstrip().startswith("#")
                and not ln.startswith("set ") and not ln.startswith("cd ")]


def test_two_commands_come_first():
    text, blocks = _blocks()
    main, tests = blocks[0].strip(), blocks[1].strip()
    assert "pip install" in main and main.endswith("python -m refdop.run nav")
    assert "pip install" in tests and "pytest" in tests
    # nothing but the title and a short paragraph before them
    assert text.index("```") < 1200


def test_ci_runs_the_readme_test_command_exactly():
    """.ci/run ends with the README's test command, verbatim; before it, only the install
    of the system's browser for the page test (never a browser downloaded at run time)."""
    _, blocks = _blocks()
    commands = _commands(os.path.join(ROOT, ".ci", "run"))
    assert commands[-1] == blocks[1].strip()
    before = " ".join(commands[:-1])
    assert "pip" not in before and "pytest" not in before and "playwright install" not in before
    assert os.access(os.path.join(ROOT, ".ci", "run"), os.X_OK)
