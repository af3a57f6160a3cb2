"""The project documents itself: the commands of the README and of the manual in docs/ paste as
written in a fresh clone, the modules their snippets import from exist, their links and contents
lists lead somewhere, the README fits on a few screens, and nothing in the repository points
outside it."""

import os
import re
import shutil
import signal
import socket
import subprocess
import time
from pathlib import Path

import pytest
from foxglove_client import FoxgloveClient
from support import wait_for, wait_until

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
#: the pages that are read and written by people; docs/results.md is generated
#: (sensor_core/experiments/report.py) and docs/figures.md holds printed outputs
PAGES = [README] + sorted(p for p in (ROOT / "docs").glob("*.md") if p.name != "results.md")
#: the pages that must open with a contents list
WITH_CONTENTS = [README] + [p for p in PAGES if p.parent.name == "docs"]
README_MAX_LINES = 250


def _fenced(text: str):
    """(line, inside a fenced block, the block's language) for each line of a markdown text."""
    fence, language = False, None
    for line in text.splitlines():
        if line.startswith("```"):
            fence, language = (True, line[3:].strip()) if not fence else (False, None)
            yield line, True, language
        else:
            yield line, fence, language


def _blocks(language: str, pages=PAGES) -> list[list[str]]:
    """The lines of the fenced code blocks of `language` in the pages."""
    blocks = []
    for page in pages:
        current = None
        for line, fenced, lang in _fenced(page.read_text()):
            if line.startswith("```"):
                if lang == language and current is None:
                    current = []
                elif current is not None:
                    blocks.append(current)
                    current = None
            elif current is not None:
                current.append(line)
    return blocks


def slug(heading: str) -> str:
    """The anchor GitHub gives a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", heading.strip()).lower()
    return re.sub(r"[^\w\- ]", "", text).replace(" ", "-")


def anchors(page: Path) -> set[str]:
    """Every heading's anchor in a page (a repeated heading gets -1, -2, ... as on GitHub)."""
    seen: dict[str, int] = {}
    out = set()
    for line, fenced, _ in _fenced(page.read_text()):
        m = re.match(r"^#{1,6} (.+?)\s*$", line)
        if m and not fenced:
            s = slug(m.group(1))
            n = seen.get(s, 0)
            seen[s] = n + 1
            out.add(s if n == 0 else f"{s}-{n}")
    return out


def headings(page: Path, level: int) -> list[str]:
    return [line[level + 1:].strip() for line, fenced, _ in _fenced(page.read_text())
            if not fenced and line.startswith("#" * level + " ")]


def contents(page: Path) -> list[tuple[str, str]]:
    """The (label, anchor) entries of the page's contents list: the list that follows `**Contents**`."""
    lines = page.read_text().splitlines()
    assert "**Contents**" in lines, f"{page.name} has no contents list (**Contents**)"
    entries = []
    for line in lines[lines.index("**Contents**") + 1:]:
        m = re.match(r"^\s*- \[(.+)\]\(#([^)]+)\)\s*$", line)
        if not m:
            break
        entries.append((m.group(1), m.group(2)))
    return entries


def links(page: Path) -> list[tuple[int, str]]:
    """(line number, target) of every link and image of a page outside code, but web addresses."""
    out = []
    for number, (line, fenced, _) in enumerate(_fenced(page.read_text()), 1):
        if fenced:
            continue
        line = re.sub(r"`[^`]*`", "", line)
        out += [(number, target) for target in re.findall(r"\]\(([^)\s]+)\)", line)
                if not re.match(r"^[a-z]+:", target)]
    return out


def test_the_readme_fits_on_a_few_screens_and_opens_with_its_contents():
    """The README was the whole manual (1,406 lines): it is the first five minutes and the links into
    docs/, with a contents list whose every entry leads to one of its headings."""
    text = README.read_text()
    assert len(text.splitlines()) <= README_MAX_LINES, len(text.splitlines())
    entries = contents(README)
    assert [label for label, _ in entries] == headings(README, 2)
    assert {anchor for _, anchor in entries} <= anchors(README)
    assert "docs/monitor.png" in text or "docs/monitor-two-cameras.png" in text


@pytest.mark.parametrize("page", WITH_CONTENTS, ids=lambda p: p.name)
def test_each_page_opens_with_a_contents_list_of_its_sections(page):
    """Every page of the manual lists its sections at its top: each `##` section, in order, and
    every entry (sections and their subsections) resolves to a heading of the page."""
    entries = contents(page)
    page_anchors = anchors(page)
    assert entries, page.name
    missing = [anchor for _, anchor in entries if anchor not in page_anchors]
    assert not missing, f"{page.name}: contents entries without a heading: {missing}"
    listed = [label for label, _ in entries]
    sections = headings(page, 2)
    assert [label for label in listed if label in sections] == sections, \
        f"{page.name}: sections not in its contents list: {[s for s in sections if s not in listed]}"


def test_every_relative_link_leads_to_a_file_and_its_heading():
    """A link into docs/ that names a moved page or a renamed section leads nowhere: every relative
    link of the README and the manual names a file that exists, and a heading of it where it gives
    an anchor."""
    broken = []
    for page in PAGES:
        for number, target in links(page):
            path, _, anchor = target.partition("#")
            file = (page.parent / path).resolve() if path else page
            if not file.exists():
                broken.append(f"{page.relative_to(ROOT)}:{number}: {target} (no such file)")
            elif anchor and file.suffix == ".md" and anchor not in anchors(file):
                broken.append(f"{page.relative_to(ROOT)}:{number}: {target} (no such heading)")
    assert not broken, "\n".join(broken)


def test_every_file_the_pages_name_exists():
    """`groundstation/recorder.py` had moved to groundstation/recording/: every path into the
    repository that the README and the manual write in code quotes is there."""
    roots = ("groundstation", "transports", "sensor_core", "benchmarks", "scripts", "tests", "resources", "docs")
    missing = []
    for page in PAGES:
        for path in re.findall(r"`((?:%s)/[\w/.-]+\.\w+)`" % "|".join(roots), page.read_text()):
            if not (ROOT / path).exists():
                missing.append(f"{page.relative_to(ROOT)}: {path}")
    assert not missing, missing


def test_the_commands_run_from_the_virtual_environment_as_written():
    """A new user pasted `groundstation --simulate` and got "command not found": every command of
    the shell blocks of the README and of the manual names the virtual environment's program."""
    commands = [line for block in _blocks("sh") for line in block if line.strip() and not line.startswith("#")]
    assert len(commands) > 20
    bare = [line for line in commands
            if re.match(r"^(QT_QPA_PLATFORM=\S+ |xvfb-run -a )?(groundstation|sensor-standin|python3?)\b", line)]
    assert not bare, bare
    for line in commands:
        program = re.sub(r"^(QT_QPA_PLATFORM=\S+ |xvfb-run -a )", "", line).split()[0]
        assert program in ("make", "cd", "git", ".venv/bin/groundstation", ".venv/bin/sensor-standin",
                           ".venv/bin/python", ".venv/bin/pip"), line


@pytest.mark.process
def test_the_snippets_import_from_modules_that_exist():
    """`from sensor_core import make_scene` failed for a newcomer: the snippets of the README and the
    manual say where each name comes from, and those imports work."""
    imports = [line for block in _blocks("python") for line in block if line.startswith(("from ", "import "))]
    assert any("sensor_core.scenes" in line for line in imports) and any("SimulatedSensor" in line for line in imports)
    code = "\n".join(imports)
    done = subprocess.run([str(ROOT / ".venv/bin/python"), "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr


def _first_five_minutes() -> list[str]:
    text = README.read_text()
    section = text[text.index("## The first five minutes"):]
    block = _blocks("sh", [README])
    lines = next(b for b in block if "\n".join(b) in section)
    return [line for line in lines if line.strip() and not line.startswith("#")]


def _stop(proc: subprocess.Popen, timeout: float = 60) -> tuple[int, str]:
    """Ctrl-C, as the user ends it: the command's exit status and what it said."""
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=timeout)
    return proc.returncode, out


def _port_open(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


@pytest.mark.process
def test_the_readmes_first_five_minutes_work_pasted_in_order(tmp_path):
    """"The README's commands, pasted in order into a fresh clone, all work": each line of its first
    five minutes runs as written, in order, in a folder holding what `make` needs (the Makefile and
    pyproject.toml) and this clone's installed virtual environment, on a machine without a display.
    `make run` then says so and names the alternatives; the next line is the first of them. A
    command that runs until it is closed (the replay's window, the bridge) must be up and then end
    cleanly on Ctrl-C. Each waits for what it needs, with a deadline."""
    for name in ("Makefile", "pyproject.toml"):
        shutil.copy2(ROOT / name, tmp_path / name)
    (tmp_path / ".venv").symlink_to(ROOT / ".venv")
    stamp = (ROOT / ".venv/.installed-stamp").stat().st_mtime
    os.utime(tmp_path / "pyproject.toml", (stamp - 1, stamp - 1))     # installed: make need not reinstall
    headless = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "QT_QPA_PLATFORM")}
    lines = _first_five_minutes()
    assert [line.split()[0] for line in lines][:2] == ["make", "QT_QPA_PLATFORM=offscreen"], lines

    def start(line, env):
        return subprocess.Popen(["bash", "-c", f"exec {line}"], cwd=tmp_path, env=env, text=True,
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT)

    for line in lines:
        began = time.monotonic()
        words = line.split("#")[0].split()
        if words[:2] == ["make", "run"]:
            done = subprocess.run(["bash", "-c", line], cwd=tmp_path, env=headless, text=True,
                                  capture_output=True, timeout=120)
            said = done.stdout + done.stderr
            assert done.returncode != 0 and "no display" in said and "xvfb-run" in said \
                and "QT_QPA_PLATFORM=offscreen" in said, said
            assert "pip install" not in said, said              # it used the installed environment
        elif "replay" in words and "--quit-after" not in words:
            proc = start(line, {**headless, "QT_QPA_PLATFORM": "offscreen"})
            # up: its window runs (offscreen) for as long as a user looks at it
            assert not wait_until(lambda: proc.poll() is not None, timeout=5), proc.communicate()[0]
            code, said = _stop(proc)
            assert code == 0 and "Traceback" not in said, said
        elif "bridge" in words and "--duration" not in words:
            proc = start(line, headless)
            try:
                wait_for(lambda: _port_open(8765) or proc.poll() is not None, timeout=120, what="the bridge's port")
                assert proc.poll() is None, proc.communicate()[0]
                with FoxgloveClient("ws://127.0.0.1:8765", want=lambda topic: topic == "/serial/cells") as client:
                    wait_for(lambda: client.data.get("/serial/cells") and client.data["/serial/cells"].count > 0,
                             timeout=60, what="/serial/cells from the bridge")
            finally:
                code, said = _stop(proc)
            assert code == 0 and "Traceback" not in said, said
        else:
            done = subprocess.run(["bash", "-c", line], cwd=tmp_path, env=headless, text=True,
                                  capture_output=True, timeout=300)
            assert done.returncode == 0, (line, done.stdout, done.stderr)
            if " info " in f" {line} ":
                assert "/serial/cells" in done.stdout, done.stdout
        print(f"{time.monotonic() - began:6.1f} s  {line}")
    assert (tmp_path / "live.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (tmp_path / "first.mcap").stat().st_size > 0
    rows = (tmp_path / "first.csv").read_text().splitlines()
    assert len(rows) > 100, len(rows)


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
