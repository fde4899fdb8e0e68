"""python -m refdop.warmup: the commands it runs are valid ones, and a failing one is
counted (the suite starts it in the background, where nobody reads its output)."""

import importlib

import pytest

from refdop import warmup


def _parser(module: str):
    mod = importlib.import_module(f"{module}.__main__" if module != "refdop.run" else module)
    return (getattr(mod, "build_parser", None) or mod._parser)()


def test_every_step_is_a_command_line_its_module_accepts(tmp_path):
    steps = warmup.steps(warmup.ORDER, str(tmp_path))
    assert [m for m, _ in steps].count("refdop.run") == len(warmup.ORDER)
    for module, argv in steps:
        if module not in warmup.NETWORKS:
            _parser(module).parse_args(argv)  # argparse exits on a bad flag


def test_a_failing_step_makes_the_exit_code_1(monkeypatch):
    monkeypatch.setattr(warmup, "steps", lambda tasks, out: [("refdop.run", ["nope"])])
    assert warmup.main(["--quiet"]) == 1


def test_the_training_network_step_runs():
    assert warmup.run_step("training network", []) == 0


@pytest.mark.benchmark
def test_the_warm_up_of_nav_runs():
    assert warmup.main(["--tasks", "nav", "--quiet"]) == 0
