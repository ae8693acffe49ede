"""What the fault suite asserts of a command that must refuse its input.

A refused command exits 1 (2 for an internal error, which the suite never accepts), prints
exactly one line that starts with ``error:``, shows no traceback, and changes no file: the
hashes of every file under the watched folders are the same before and after.

Usage::

    before = snapshot(tmp_path)
    refused(invoke(app, ["label", str(a), str(a)]), "same file")
    assert snapshot(tmp_path) == before
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

from typer.testing import CliRunner, Result

runner = CliRunner()


def invoke(app, args: list[str]) -> Result:
    """Run a command line in this process, as the installed entry point would."""
    return runner.invoke(app, [str(a) for a in args])


def snapshot(*roots: Path) -> dict[str, str]:
    """SHA-256 of every file (and the target of every link) under ``roots``, by path."""
    out = {}
    for root in roots:
        for folder, dirs, files in os.walk(root):
            for name in files + [d for d in dirs if os.path.islink(os.path.join(folder, d))]:
                path = Path(folder) / name
                if path.is_symlink():
                    out[str(path)] = "link:" + os.readlink(path)
                else:
                    out[str(path)] = hashlib.sha256(path.read_bytes()).hexdigest()
            out[folder] = "folder"
    return out


def refused(result: Result, *needles: str) -> str:
    """Assert a one-line refusal with exit code 1 that names ``needles``; returns the line."""
    text = result.output
    assert "Traceback" not in text, text
    assert result.exit_code == 1, (result.exit_code, text, result.exception)
    lines = [ln for ln in text.strip().splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("error:")]
    assert len(errors) == 1 and errors[0] == lines[-1], text
    for needle in needles:
        assert needle in errors[0], (needle, errors[0])
    return errors[0]
