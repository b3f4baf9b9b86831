"""The graph tests' wait helper: a failure quotes the state at the deadline."""
from __future__ import annotations

import pytest
from conftest import wait_until


def test_a_callable_message_is_read_at_the_deadline_not_at_the_start():
    polls = []

    def pred():
        polls.append(len(polls))
        return False

    with pytest.raises(pytest.fail.Exception) as ei:
        wait_until(pred, 0.1, lambda: f'polled {len(polls)} times', poll=0.01)
    assert len(polls) > 2 and f'polled {len(polls)} times' in str(ei.value)


def test_the_first_truthy_value_is_returned():
    values = iter([0, '', 'ready', 'later'])
    assert wait_until(lambda: next(values), 1.0, 'a value', poll=0.0) == 'ready'


def test_a_message_that_fails_does_not_replace_the_timeout():
    with pytest.raises(pytest.fail.Exception) as ei:
        wait_until(lambda: False, 0.02, lambda: {}['missing'], poll=0.01)
    assert 'timed out after' in str(ei.value) and 'its message failed' in str(ei.value)
