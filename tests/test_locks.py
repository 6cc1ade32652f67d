"""orchestrator.locks: one holder at a time, the refused one told who holds it, nothing left when asked."""

from __future__ import annotations

import os

import pytest

from orchestrator.locks import LockHeld, exclusive


def test_a_second_holder_is_refused_naming_the_first_and_the_lock_is_free_after(tmp_path):
    path = tmp_path / "x.lock"
    with exclusive(path):
        with pytest.raises(LockHeld) as info:
            with exclusive(path):
                pass
        assert info.value.holder == f"pid {os.getpid()}"
    with exclusive(path):  # released
        pass
    assert path.exists()  # kept unless asked to remove it


def test_remove_leaves_nothing_and_an_error_in_the_block_releases(tmp_path):
    path = tmp_path / "y.lock"
    with pytest.raises(ValueError):
        with exclusive(path, remove=True):
            raise ValueError("the block failed")
    assert not path.exists()
    with exclusive(path, remove=True):
        pass
    assert list(tmp_path.iterdir()) == []
