"""flowkit.cpus: the 'auto' thread rule against real busy processes, and its bad values."""

import pytest

from flowkit.cpus import idle_cores, resolve_threads, usable_cores


def test_explicit_values_pass_through():
    assert resolve_threads(1) == (1, "asked for")
    assert resolve_threads("3") == (3, "asked for")


@pytest.mark.parametrize("value", [0, -1, "0", "x", "2.5", 2.5, None])
def test_bad_values_name_the_argument(value):
    with pytest.raises(ValueError, match=r"threads must be 'auto' or an integer >= 1, got"):
        resolve_threads(value)


def test_auto_backs_off_when_every_core_is_busy(spinning_cores):
    # one spinning process per usable core (at most 4): nothing is idle, so auto takes 1 thread
    n = min(usable_cores(), 4)
    spinning_cores(n)
    idle, why = idle_cores(0.5)
    threads, _ = resolve_threads("auto")
    assert idle <= usable_cores() - 0.75 * n, why
    if usable_cores() <= 4:
        assert threads == 1, why


def test_auto_is_within_the_usable_cores():
    threads, why = resolve_threads("auto")
    assert 1 <= threads <= usable_cores()
    assert why.startswith("auto: ")
