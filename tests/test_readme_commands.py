"""Every ``knee-fmu ...`` command in the README's fenced bash blocks runs and exits 0.

Each command runs as written, with small sizes where the subcommand has a size option (``--n 4``,
``--base-n 4``, ``--max-nfev 1``, ``--maxiter 1 --popsize 1``, ``--repeat 1``), in-process samples
(``--scheduler serial``), no progress bar, no FMU benchmark, and ``--out`` moved into a temporary
folder. The tracked model files must be unchanged afterwards.
"""

from __future__ import annotations

import argparse
import hashlib
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration   # end-to-end: runs the programs, not a unit

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
SMALL = {"--n": "4", "--base-n": "4", "--max-nfev": "1", "--maxiter": "1", "--popsize": "1", "--repeat": "1"}
FLAGS = {"--scheduler": ["--scheduler", "serial"], "--no-progress": ["--no-progress"], "--no-fmu": ["--no-fmu"]}


def readme_commands(text=None):
    """The ``knee-fmu`` command lines of the README's ```bash blocks, comments removed."""
    text = README.read_text() if text is None else text
    commands = []
    for block in re.findall(r"^```bash\n(.*?)^```", text, flags=re.S | re.M):
        for line in block.splitlines():
            words = shlex.split(line, comments=True)
            if words[:1] == ["knee-fmu"]:
                commands.append(words)
    return commands


def _options_of(words):
    """Option strings of the (sub)subcommand that ``words`` (after knee-fmu) names."""
    from knee_fmu.cli.main import build_parser

    parser = build_parser()
    for w in words:
        subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        if not subs or w not in subs[0].choices:
            break
        parser = subs[0].choices[w]
    return {s for a in parser._actions for s in a.option_strings}


def small(words, out_root):
    """The command with small sizes, serial samples and --out under out_root."""
    args = list(words[1:])
    options = _options_of(args)
    for k, a in enumerate(args):
        if a in SMALL and k + 1 < len(args):
            args[k + 1] = SMALL[a]
        if a == "--out" and k + 1 < len(args):
            args[k + 1] = str(out_root / Path(args[k + 1]).name)
    args += [x for opt, value in SMALL.items() if opt in options and opt not in args for x in (opt, value)]
    args += [x for opt, extra in FLAGS.items() if opt in options and opt not in args for x in extra]
    return args


def test_readme_has_the_commands():
    names = {" ".join(c[1:3]) for c in readme_commands()}
    assert {"validate --out", "bench --json", "solve --flexion-deg", "sensitivity mc", "sensitivity sobol", "calibrate --bounds"} <= names
    assert small(["knee-fmu", "sensitivity", "mc", "--n", "36", "--out", "mc_out"], Path("/t")) == \
        ["sensitivity", "mc", "--n", "4", "--out", "/t/mc_out", "--scheduler", "serial", "--no-progress"]


def _tracked_models():
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted((ROOT / "models").glob("*.toml"))}


@pytest.mark.slow
@pytest.mark.parametrize("words", readme_commands(), ids=" ".join)
def test_readme_command_runs(words, tmp_path):
    here = Path(sys.executable).parent / "knee-fmu"
    exe = str(here) if here.is_file() else shutil.which("knee-fmu")
    cmd = ([exe] if exe else [sys.executable, "-m", "knee_fmu.cli.main"]) + small(words, tmp_path / "out")
    before = _tracked_models()
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=1800, cwd=tmp_path)
    assert r.returncode == 0, f"{' '.join(cmd)}\n{r.stdout[-2000:]}\n{r.stderr[-3000:]}"
    assert "Traceback" not in r.stderr
    assert _tracked_models() == before, "a README command changed a tracked model file"


def test_docs_mention_only_markdown_files_that_exist():
    missing = []
    for doc in [README, *sorted((ROOT / "docs").glob("*.md"))]:
        text = doc.read_text()
        # markdown links, and upper-case document names (DESIGN.md, API_CONTRACT.md); report.md etc. are outputs
        for name in set(re.findall(r"\]\(([^)#]+\.md)", text)) | set(re.findall(r"\b[A-Z][A-Z_]+\.md\b", text)):
            if not any((base / name).is_file() for base in (doc.parent, ROOT)):
                missing.append(f"{doc.relative_to(ROOT)}: {name}")
    assert not missing, f"documents refer to files that are not in the repository: {missing}"
