"""The documentation: the site builds with --strict, every Python block of every page runs, and the
command lines in the pages exist.

A ```python block preceded by a ``<!-- skip-test -->`` line (optionally ``<!-- skip-test: why -->``) is not
run; keep those for blocks that are deliberately not runnable (long jobs, files of the package).
"""

from __future__ import annotations

import argparse
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
PAGES = sorted(DOCS.glob("*.md")) + [ROOT / "README.md"]

FENCE = re.compile(r"^```(\w*)[^\n]*\n(.*?)^```\s*$", re.MULTILINE | re.DOTALL)
SKIP = re.compile(r"<!--\s*skip-test\b[^>]*-->\s*$")


def code_blocks(path: Path, language: str) -> list[tuple[int, str, bool]]:
    """``(line, code, skipped)`` of every fenced block of ``language`` in ``path``."""
    text = path.read_text()
    blocks = []
    for match in FENCE.finditer(text):
        if match.group(1) != language:
            continue
        before = text[: match.start()].rstrip("\n").splitlines()
        skipped = bool(before) and bool(SKIP.search(before[-1]))
        blocks.append((text.count("\n", 0, match.start()) + 1, match.group(2), skipped))
    return blocks


def _page_id(path: Path) -> str:
    return str(path.relative_to(ROOT))


# -- the site -------------------------------------------------------------------------------------------


def test_site_builds_strict(tmp_path):
    """Broken links, anchors, API references (``::: module``) and docstring cross-references fail here."""
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    result = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, f"mkdocs build --strict failed:\n{result.stdout}\n{result.stderr}"
    for page in ("index.html", "quickstart/index.html", "planning/index.html", "cli/index.html"):
        assert (tmp_path / "site" / page).is_file()
    # The API pages are generated from the docstrings.
    assert "mbrl_gym.planning.MPCPolicy" in (tmp_path / "site" / "planning" / "index.html").read_text()


def test_every_page_is_in_the_nav():
    nav = (ROOT / "mkdocs.yml").read_text()
    missing = [p.name for p in DOCS.glob("*.md") if f" {p.name}" not in nav]
    assert not missing, f"pages missing from mkdocs.yml's nav: {missing}"


# -- Python blocks --------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "page", [p for p in PAGES if any(not skipped for *_, skipped in code_blocks(p, "python"))], ids=_page_id
)
def test_python_blocks_run(page, tmp_path, monkeypatch):
    """Each page's blocks run in order in one namespace, in a fresh working directory (so ``runs/...``
    paths in the examples land in a temporary folder)."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    namespace: dict = {"__name__": "__docs__"}
    ran = 0
    for line, code, skipped in code_blocks(page, "python"):
        if skipped:
            continue
        try:
            exec(compile(code, f"{page.name}:{line}", "exec"), namespace)
        except Exception as error:
            raise AssertionError(f"the python block at {_page_id(page)}:{line} failed: {error!r}") from error
        ran += 1
    assert ran > 0


def test_skip_markers_are_rare():
    """Skipped blocks are the exception; the quickstart never skips."""
    assert not any(skipped for _, _, skipped in code_blocks(DOCS / "quickstart.md", "python"))
    total = sum(len(code_blocks(p, "python")) for p in PAGES)
    skipped = sum(s for p in PAGES for _, _, s in code_blocks(p, "python"))
    assert skipped <= max(3, total // 5), f"{skipped} of {total} python blocks are skipped"


def test_docstrings_use_no_sphinx_roles():
    """The API pages render docstrings as Markdown (Google style), where ``:class:`X``` shows as literal text."""
    role = re.compile(r":(?:class|func|meth|attr|mod|data|exc|obj|ref):`")
    found = [
        f"{path.relative_to(ROOT)}:{number}"
        for path in sorted((ROOT / "mbrl_gym").rglob("*.py"))
        for number, line in enumerate(path.read_text().splitlines(), 1)
        if role.search(line)
    ]
    assert not found, f"Sphinx roles in docstrings (write ``Name`` instead): {found}"


# -- the command line -----------------------------------------------------------------------------------


def _subcommands() -> dict[str, argparse.ArgumentParser]:
    from mbrl_gym.cli import build_parser

    parser = build_parser()
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


def _options(parser: argparse.ArgumentParser) -> set[str]:
    return {s for a in parser._actions for s in a.option_strings if s.startswith("--")}


def test_cli_page_documents_every_subcommand_and_option():
    page = (DOCS / "cli.md").read_text()
    for name, sub in _subcommands().items():
        assert re.search(rf"^## `mbrl-gym {re.escape(name)}`", page, re.MULTILINE), f"cli.md lacks `mbrl-gym {name}`"
        section = page.split(f"## `mbrl-gym {name}`", 1)[1].split("\n## ", 1)[0]
        missing = sorted(o for o in _options(sub) - {"--help"} if f"`{o}" not in section)
        assert not missing, f"cli.md's `mbrl-gym {name}` section lacks {missing}"


def _shell_commands(text: str) -> list[list[str]]:
    """``mbrl-gym`` command lines of a shell block, continuation lines joined, as tokens after the name."""
    joined = re.sub(r"\\\n\s*", " ", text)
    commands = []
    for raw in joined.splitlines():
        line = raw.split(" #", 1)[0]
        match = re.search(r"(?:^|[\s/])mbrl-gym\s+(.*)$", line)
        if match:
            commands.append(shlex.split(match.group(1).replace("[", " ").replace("]", " ")))
    return commands


def test_shell_blocks_use_existing_commands_and_options():
    subcommands = _subcommands()
    problems = []
    for page in PAGES:
        for language in ("bash", "sh", "console"):
            for line, code, _ in code_blocks(page, language):
                for tokens in _shell_commands(code):
                    if not tokens or tokens[0].startswith("-"):
                        continue
                    name = tokens[0]
                    if name not in subcommands:
                        problems.append(f"{_page_id(page)}:{line}: no subcommand {name!r}")
                        continue
                    known = _options(subcommands[name])
                    for token in tokens[1:]:
                        option = token.split("=", 1)[0]
                        if option.startswith("--") and option not in known:
                            problems.append(f"{_page_id(page)}:{line}: `mbrl-gym {name}` has no option {option}")
    assert not problems, "\n".join(problems)
