"""Assertions shared by the CLI bad-input tests."""

from __future__ import annotations


def assert_one_error_line(res, *pieces: str) -> str:
    """Exit 2, no traceback, exactly one ``error:`` line, which holds every piece."""
    assert res.exit_code == 2, (res.exit_code, res.output, res.exception)
    assert "Traceback" not in res.output, res.output
    errors = [ln for ln in res.output.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1, res.output
    for piece in pieces:
        assert piece in errors[0], (piece, errors[0])
    return errors[0]
