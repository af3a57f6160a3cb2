"""The project documents itself: the README's commands paste as written in a fresh clone, the
modules its snippets import from exist, and nothing in the repository points outside it."""

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def _blocks(language: str) -> list[list[str]]:
    """The lines of the README's fenced code blocks of `language`."""
    blocks, current, fence = [], None, False
    for line in README.splitlines():
        if line.startswith("```"):
            if not fence:
                fence, current = True, ([] if line.strip() == f"```{language}" else None)
            else:
                fence = False
                if current is not None:
                    blocks.append(current)
                current = None
        elif current is not None:
            current.append(line)
    return blocks


def test_the_readmes_commands_run_from_the_virtual_environment_as_written():
    """A new user pasted `groundstation --simulate` and got "command not found": every command of
    the shell blocks names the virtual environment's program."""
    commands = [line for block in _blocks("sh") for line in block if line.strip() and not line.startswith("#")]
    assert len(commands) > 20
    bare = [line for line in commands
            if re.match(r"^(QT_QPA_PLATFORM=\S+ |xvfb-run -a )?(groundstation|sensor-standin|python3?)\b", line)]
    assert not bare, bare
    for line in commands:
        program = re.sub(r"^(QT_QPA_PLATFORM=\S+ |xvfb-run -a )", "", line).split()[0]
        assert program in ("make", "cd", "git", ".venv/bin/groundstation", ".venv/bin/sensor-standin",
                           ".venv/bin/python", ".venv/bin/pip"), line
        assert program == "make" or program.startswith(".venv/bin/") or program in ("cd", "git"), line


@pytest.mark.process
def test_the_readmes_python_snippets_import_from_modules_that_exist():
    """`from sensor_core import make_scene` failed for a newcomer: the snippets say where each name
    comes from, and those imports work."""
    imports = [line for block in _blocks("python") for line in block if line.startswith(("from ", "import "))]
    assert any("sensor_core.scenes" in line for line in imports) and any("SimulatedSensor" in line for line in imports)
    code = "\n".join(imports)
    done = subprocess.run([str(ROOT / ".venv/bin/python"), "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr


def test_nothing_in_the_repository_points_outside_it():
    """The conventions and the ICD the code implements are in docs/: no file names the team's own
    notes (../shared, SPEC.md, "SPEC 4.2")."""
    files = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    outside = re.compile(r"\.\./shared|SPEC\.md|\bSPEC (section )?\d|\bthe SPEC\b|SPEC's")
    hits = []
    for name in files:
        path = ROOT / name
        if path.suffix in {".png", ".mcap", ".npz", ".h5"} or not path.is_file() or name == "tests/test_docs.py":
            continue
        try:
            text = path.read_text()
        except UnicodeDecodeError:
            continue
        hits += [f"{name}:{i}" for i, line in enumerate(text.splitlines(), 1) if outside.search(line)]
    assert not hits, hits
    assert (ROOT / "docs/conventions.md").is_file() and (ROOT / "docs/icd.md").is_file()
