import os
import sys

# One BLAS thread, as the CLI uses (refdop/run.py): tiny matmuls, and no collapse when
# another process shares the two cores.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

sys.path.insert(0, os.path.dirname(__file__))  # tests import their shared helpers by name

# Arrays cached on disk (sims.disk_cache) go to a directory of this session, shared with
# its subprocesses and the warm-up: a test neither reads a user's cache nor writes one.
_OWN_CACHE = None
if "REFDOP_CACHE_DIR" not in os.environ:
    import tempfile

    _OWN_CACHE = os.environ["REFDOP_CACHE_DIR"] = tempfile.mkdtemp(prefix="refdop-test-cache-")

# Reproducible property tests: the same examples on every run and every machine.
import pytest  # noqa: E402
from hypothesis import settings  # noqa: E402

settings.register_profile("refdop", derandomize=True, deadline=None, database=None)
settings.load_profile("refdop")


# A whole-suite run on a fresh checkout spends minutes compiling Numba kernels. The
# warm-up (refdop/warmup.py) compiles them on the second core meanwhile, handover's and
# fetch's first, which the tests reach after nav's; both write the same cache.
_WARMUP = []


def pytest_configure(config):
    """Start the warm-up before collection, for a whole-suite run only (no file, test or
    -k selection)."""
    import subprocess

    whole = all(os.path.isdir(a) for a in config.args) and not config.option.keyword
    if (not whole or os.environ.get("NUMBA_DISABLE_JIT") == "1"
            or os.environ.get("REFDOP_TEST_WARMUP") == "0"
            or getattr(config, "workerinput", None) is not None):
        return
    _WARMUP.append(subprocess.Popen(
        [sys.executable, "-m", "refdop.warmup", "--quiet"], stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL, cwd=os.path.dirname(os.path.dirname(__file__))))


def pytest_sessionfinish(session, exitstatus):
    import shutil

    for proc in _WARMUP:
        if proc.poll() is None:
            proc.kill()
        proc.wait()
    if _OWN_CACHE and getattr(session.config, "workerinput", None) is None:
        shutil.rmtree(_OWN_CACHE, ignore_errors=True)


# Each test and each fixture is called in a roomy stack (refdop.roomy_stack), as the CLI
# calls its runs: the suite's first compiles then avoid the frame-chunk churn. Both hooks
# call pytest's own implementation; where a pytest lacks it, they step aside (None).
def _pytest_own(module: str, name: str):
    import importlib

    try:
        return getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError):
        return None


_CALL_TEST = _pytest_own("_pytest.python", "pytest_pyfunc_call")
_SET_UP = _pytest_own("_pytest.fixtures", "pytest_fixture_setup")


@pytest.hookimpl(tryfirst=True)
def pytest_pyfunc_call(pyfuncitem):
    from refdop import roomy_stack

    return None if _CALL_TEST is None else roomy_stack.call(_CALL_TEST, pyfuncitem)


@pytest.hookimpl(tryfirst=True)
def pytest_fixture_setup(fixturedef, request):
    from refdop import roomy_stack

    return None if _SET_UP is None else roomy_stack.call(_SET_UP, fixturedef, request)
