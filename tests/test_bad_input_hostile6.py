"""Hostile session 6's bad inputs: one line naming the file and field, exit 2, never a traceback or a
silently wrong result (JSON that is not UTF-8 or nested too deeply, ...)."""

import json
import shutil
from pathlib import Path

import pytest

from cellctl.cli import main


def run_cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str]:
    """cellctl's exit code and its stderr's last line (the error a user reads)."""
    code = main(list(argv))
    err = capsys.readouterr().err.strip().splitlines()
    return code, err[-1] if err else ""


@pytest.fixture
def capture(tmp_path: Path, fixtures_dir: Path) -> Path:
    folder = tmp_path / "cap"
    shutil.copytree(fixtures_dir / "capture_planar", folder)
    return folder


def test_a_utf16_or_deeply_nested_json_file_is_one_line(capsys, capture):
    # PowerShell 5's Out-File writes UTF-16LE with a BOM: was a UnicodeDecodeError traceback
    camera = capture / "camera.json"
    text = camera.read_text()
    camera.write_bytes(b"\xff\xfe" + text.encode("utf-16-le"))
    code, line = run_cli(capsys, "extract", str(capture))
    assert code == 2 and line == f"cellctl extract: {camera}: not UTF-8 text (a UTF-16 file: save it as UTF-8)"
    camera.write_bytes(text.encode("utf-8").replace(b'"fx"', b'"f\xe9x"'))  # Latin-1 bytes
    code, line = run_cli(capsys, "extract", str(capture))
    assert code == 2 and line.startswith(f"cellctl extract: {camera}: not UTF-8 text (byte ")
    camera.write_text("[" * 100_000 + "]" * 100_000)  # was a RecursionError traceback
    code, line = run_cli(capsys, "extract", str(capture))
    assert (
        code == 2 and line == f"cellctl extract: {camera}: JSON nested too deeply (arrays or objects within each other)"
    )
    camera.write_text(text)  # as it was: read as before
    assert json.loads(camera.read_text())["width"] == 640
    assert run_cli(capsys, "extract", str(capture), "--pitch", "0.05")[0] == 0
