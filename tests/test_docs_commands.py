"""Every `cellctl SUB-COMMAND ... --option` line README.md and docs/*.md cite names a sub-command that
exists and only options it takes, and an option's listed values (a|b|c) are among its choices."""

from __future__ import annotations

import argparse
import re
from collections.abc import Iterator
from pathlib import Path

from cellctl.cli import build_parser, subcommand_parsers

REPO = Path(__file__).resolve().parents[1]
COMMAND = re.compile(r"(?:^|[`\s(;&])(?:\.venv/bin/)?cellctl ((?:[a-z][a-z-]* ?)+[^`\n#]*)")
OPTION = re.compile(r"(?<![\w-])(--?[a-zA-Z][\w-]*)")


def cited_commands(text: str) -> Iterator[tuple[int, str]]:
    """(line, what follows `cellctl `) for each command cited; in a code block a line starting with
    white space and "[" continues the synopsis above it."""
    in_block, current = False, None
    for number, line in enumerate(text.splitlines(), 1):
        if line.startswith("```"):
            in_block = not in_block
            if current:
                yield current
            current = None
            continue
        if in_block and current and re.match(r"^\s+\[", line):
            current = (current[0], current[1] + " " + line.split("#")[0])
            continue
        if current:
            yield current
            current = None
        for match in COMMAND.finditer(line):
            if in_block:
                current = (number, match.group(1))
            else:
                yield number, match.group(1)
    if current:
        yield current


def options_of(parser: argparse.ArgumentParser) -> dict[str, argparse.Action]:
    return {option: action for action in parser._actions for option in action.option_strings}


def test_the_docs_cite_only_commands_and_options_that_exist() -> None:
    parser = build_parser()
    commands = {name: sub for name, sub, _ in subcommand_parsers(parser)}
    drift, cited = [], 0
    for doc in [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]:
        for number, text in cited_commands(doc.read_text()):
            words = text.split()
            path: list[str] = []
            for word in words:
                if " ".join([*path, word]) not in commands:
                    break
                path.append(word)
            if not path:
                continue  # prose: "cellctl is ...", "cellctl hand-eye calibrates ..."
            cited += 1
            name = " ".join(path)
            actions = {**options_of(parser), **options_of(commands[name])}
            tokens = words[len(path) :]
            for index, token in enumerate(tokens):
                for option in OPTION.findall(token):
                    if option not in actions:
                        drift.append(f"{doc.name}:{number}: cellctl {name} has no option {option}")
                        continue
                    choices = actions[option].choices
                    listed = tokens[index + 1].strip("[]`,;") if index + 1 < len(tokens) else ""
                    if choices and "|" in listed:
                        wrong = [v for v in listed.split("|") if v not in [str(c) for c in choices]]
                        if wrong:
                            drift.append(f"{doc.name}:{number}: cellctl {name} {option}: {wrong} not in {choices}")
    assert not drift, "\n".join(drift)
    assert cited > 50  # the synopses in docs/*.md are read (76 when this was written)


def test_the_docs_cite_only_benchmarks_that_exist() -> None:
    from bench.__main__ import select

    modules = sorted(p.stem for p in (REPO / "bench").glob("bench_*.py"))
    missing, cited = [], 0
    for doc in [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]:
        for number, line in enumerate(doc.read_text().splitlines(), 1):
            for module in re.findall(r"python -m bench\.(\w+)", line):
                cited += 1
                if not (REPO / "bench" / f"{module}.py").is_file():
                    missing.append(f"{doc.name}:{number}: bench.{module}")
            for name in re.findall(r"python -m bench ([a-z]\w*)", line):
                cited += 1
                if not select(modules, [name]):
                    missing.append(f"{doc.name}:{number}: python -m bench {name}")
    assert not missing, "\n".join(missing)
    assert cited > 10
