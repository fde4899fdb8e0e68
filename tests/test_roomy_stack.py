"""refdop.roomy_stack: the same call, with its frames kept in one chunk."""

import resource
import threading

import pytest

from refdop import roomy_stack


def _deep(n):
    # a big frame (many locals), so that a few hundred of them span many 16 KiB chunks
    a0 = a1 = a2 = a3 = a4 = a5 = a6 = a7 = a8 = a9 = n
    b0 = b1 = b2 = b3 = b4 = b5 = b6 = b7 = b8 = b9 = n
    if n == 0:
        return a0 + a9 + b0 + b9
    return _deep(n - 1) + (a1 + a2 + a3 + a4 + a5 + a6 + a7 + a8
                           + b1 + b2 + b3 + b4 + b5 + b6 + b7 + b8) * 0


def _oscillate(times=300, depth=300):
    """Recurse `depth` frames and back `times` times; the minor page faults it took."""
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(times):
        _deep(depth)
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before


def test_call_is_the_call():
    assert roomy_stack.call(lambda a, b=0: (a, b), 1, b=2) == (1, 2)
    with pytest.raises(ZeroDivisionError):
        roomy_stack.call(lambda: 1 / 0)
    assert roomy_stack.call(_deep, 50) == _deep(50)


def test_the_trampoline_claims_the_room():
    assert roomy_stack._trampoline.__code__.co_stacksize >= roomy_stack.ROOM_SLOTS


def test_no_chunk_churn_in_a_roomy_stack():
    """Recursion across chunk boundaries maps and faults in fresh chunks every time; in a
    roomy stack it stays in one chunk."""
    plain, roomy = _in_new_thread(_oscillate), _in_new_thread(roomy_stack.call, _oscillate)
    if plain < 300:
        pytest.skip(f"this Python does not unmap its frame chunks ({plain} page faults)")
    assert roomy < plain / 10, (roomy, plain)


def _in_new_thread(f, *args):
    """f(*args) in a thread of its own: a frame stack of its own, whatever this test runs
    in (conftest runs the tests themselves in a roomy stack)."""
    out = []
    t = threading.Thread(target=lambda: out.append(f(*args)))
    t.start()
    t.join()
    return out[0]


def test_the_suite_runs_each_test_in_a_roomy_stack():
    """conftest calls every test through roomy_stack.call, as the CLI calls its runs."""
    assert _oscillate() < 300
