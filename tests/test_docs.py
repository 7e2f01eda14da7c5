"""The docs name only what exists: every src/, config/, bench/, tests/ ... path and every
`exoctl` subcommand in README.md and docs/ is checked against the tree and the CLI."""

from __future__ import annotations

import re

from conftest import ROOT

DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]  # not CHANGELOG.md: history names the past
PATH_RE = re.compile(r"(?<![\w/.-])((?:src|config|bench|tests|docs|firmware_sim|tools)/[\w.*/-]*[\w*])")
COMMAND_RE = re.compile(r"\bexoctl ((?:[a-z][a-z-]*)(?: [a-z][a-z-]*)?)")
GENERATED = ("bench/results/",)  # what the benchmarks write (ignored by git): named as outputs, not as files here


def subcommands() -> dict[str, set[str]]:
    """exoctl's subcommands, each with its own (certs init, config init ...)."""
    import argparse

    from exoctl.app.cli import build_parser

    out: dict[str, set[str]] = {}
    parser = build_parser()
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                nested = [a for a in sub._actions if isinstance(a, argparse._SubParsersAction)]
                out[name] = set(nested[0].choices) if nested else set()
    return out


def missing_in(text: str, commands: dict[str, set[str]]) -> list[str]:
    """What a doc's text names that is not there: paths, then subcommands."""
    wrong = []
    for m in PATH_RE.finditer(text):
        path = m.group(1).rstrip(".")
        if path.startswith(GENERATED):
            continue
        if not any(ROOT.glob(path)) and not (ROOT / path).exists():
            wrong.append(path)
    for m in COMMAND_RE.finditer(text):
        words = m.group(1).split()
        if words[0] not in commands:
            wrong.append(f"exoctl {words[0]}")
        elif commands[words[0]] and len(words) > 1 and words[1] not in commands[words[0]]:
            wrong.append(f"exoctl {' '.join(words)}")
    return wrong


def test_every_path_and_subcommand_the_docs_name_exists() -> None:
    commands = subcommands()
    wrong = {str(d.relative_to(ROOT)): missing_in(d.read_text(), commands) for d in DOCS}
    assert not {k: v for k, v in wrong.items() if v}


def test_the_check_finds_a_made_up_path_and_subcommand() -> None:
    commands = subcommands()
    text = "see `src/exoctl/ipc.py`, `config/nothere.toml` and run `exoctl frobnicate` or `exoctl certs burn`"
    assert missing_in(text, commands) == [
        "src/exoctl/ipc.py",
        "config/nothere.toml",
        "exoctl frobnicate",
        "exoctl certs burn",
    ]
    assert (
        missing_in("`src/exoctl/runtime/daemon.py`, `config/shared-host*.toml`, `exoctl certs issue`", commands) == []
    )
