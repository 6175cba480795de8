"""The README as a new user follows it: every command block marked
``<!-- test-commands -->`` runs as written, from a copy of the clone's layout; and
nothing in the project points outside the repository."""

from __future__ import annotations

import os
import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MARKER = "<!-- test-commands -->"
BLOCK = re.compile(re.escape(MARKER) + r"\s*```bash\n(.*?)```", re.S)


def marked_blocks(text: str) -> list[str]:
    return BLOCK.findall(text)


def test_the_marker_finds_blocks():
    blocks = marked_blocks((ROOT / "README.md").read_text())
    assert blocks, f"README.md has no block marked {MARKER}"
    assert marked_blocks(f"x\n{MARKER}\n```bash\necho hi\n```\n```bash\nno\n```") == ["echo hi\n"]


@pytest.mark.parametrize("index", range(len(marked_blocks((ROOT / "README.md").read_text()))))
def test_readme_block_runs(index, tmp_path):
    block = marked_blocks((ROOT / "README.md").read_text())[index]
    # a clone's layout without its out/: the block's outputs land in tmp_path
    for entry in ROOT.iterdir():
        if entry.name not in ("out", ".git"):
            (tmp_path / entry.name).symlink_to(entry)
    env = {k: v for k, v in os.environ.items() if not k.startswith("VIRTUAL_ENV")}
    env["PATH"] = os.pathsep.join(p for p in env.get("PATH", "").split(os.pathsep)
                                  if not p.startswith(str(ROOT / ".venv")))
    env.setdefault("WIM_CACHE_DIR", str(tmp_path / "cache"))
    done = subprocess.run(["bash", "-euo", "pipefail", "-c", block], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, f"block {index} failed:\n{block}\n{done.stdout}\n{done.stderr}"



def test_nothing_points_outside_the_repository():
    # spelt in pieces so that this file does not match itself
    pattern = re.compile("|".join(["\\.\\./" + "shared", "wim-" + "domain", "/work/" + "shared"]))
    tracked = subprocess.run(["git", "ls-files", "-co", "--exclude-standard"], cwd=ROOT,
                             capture_output=True, text=True, check=True).stdout.split()
    hits = []
    for name in tracked:
        f = ROOT / name
        if f.suffix in (".mcap", ".png", ".npz", ".xlsx") or not f.is_file():
            continue
        text = f.read_text(errors="replace")
        hits += [f"{name}:{n}" for n, line in enumerate(text.splitlines(), 1)
                 if pattern.search(line)]
    assert not hits, f"paths outside the repository: {hits}"
