"""Every ``resilbench`` example in the README and in ``resilbench --help`` runs as written.

The default suite runs them in order in one fresh directory, with the seconds-long
``smoke-v2`` protocol in place of the default ``ciq-aaai22-v3`` (so the
leaderboard they build is ``smoke-v2``'s); the slow test runs them verbatim, as
a new user would.
"""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from resilbench.cli import EXAMPLES, cli

ROOT = Path(__file__).parent.parent


def _commands(text: str) -> list[list[str]]:
    """The ``resilbench ...`` commands of ``text``, ``&&``-chains split, comments dropped, in order."""
    out = []
    for line in text.splitlines():
        line = line.strip()
        if not line.startswith("resilbench "):
            continue
        for part in re.split(r"\s*&&\s*", line.split("  #", 1)[0].strip()):
            words = shlex.split(part, comments=True)
            assert words[0] == "resilbench", part
            out.append(words[1:])
    return out


def readme_commands() -> list[list[str]]:
    blocks = re.findall(r"```bash\n(.*?)```", (ROOT / "README.md").read_text(), flags=re.S)
    return [c for block in blocks for c in _commands(block)]


def help_commands() -> list[list[str]]:
    return _commands(EXAMPLES)


def _smoke(args: list[str]) -> list[str]:
    if args[0] == "run":
        return [*args, "--protocol", "smoke-v2", "--quiet"]
    return [a.replace("ciq-aaai22-v3", "smoke-v2") for a in args]


def test_the_examples_were_found():
    assert len(readme_commands()) >= 6 and len(help_commands()) >= 5
    assert ["leaderboard", "build", "runs/", "--out", "runs/leaderboards"] in readme_commands()


@pytest.mark.parametrize("source", ["README", "--help"])
def test_every_example_runs_in_order(source, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for args in readme_commands() if source == "README" else help_commands():
        result = CliRunner().invoke(cli, _smoke(args))
        assert result.exit_code == 0, f"resilbench {shlex.join(args)}: {result.output}{result.exception!r}"


@pytest.mark.slow
@pytest.mark.parametrize("source", ["README", "--help"])
def test_every_example_runs_verbatim(source, tmp_path):
    executable = Path(sys.executable).parent / "resilbench"
    for args in readme_commands() if source == "README" else help_commands():
        out = subprocess.run([str(executable), *args], cwd=tmp_path, capture_output=True, text=True, timeout=3600)
        assert out.returncode == 0, f"resilbench {shlex.join(args)}: {out.stderr[-2000:]}"
