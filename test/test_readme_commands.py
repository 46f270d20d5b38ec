"""The README's commands work as typed: every line of its ```bash blocks runs in a fresh shell.

Lines are extracted from README.md (not copied here). Each runs in a new ``bash --noprofile
--norc`` with an empty environment (HOME, a system PATH and this test's ROS_DOMAIN_ID only), from a
directory that looks like the repository root (bags/, params/, scripts/ linked) so outputs stay in
a temporary directory, after ``source scripts/env.sh`` exactly as the README says. A command that
ends within BUDGET_S must exit 0; one still running then (``minebl run``, a live eval on a busy
machine) gets Ctrl-C and must stop cleanly. ``make`` lines are dry-run (``make -n``). The
``minebl`` lines of ```sh blocks (placeholders for the user's files) go through minebl's own
argument parser, and ``ros2 launch minebl_ros minebl.launch.py`` lines may set only the launch
file's arguments.
"""

from __future__ import annotations

import ast
import os
import re
import shlex
import signal
import subprocess
from pathlib import Path

import pytest
from conftest import lease_domain

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
BUDGET_S = 45.0
SETUP = "source scripts/env.sh"
FENCE = re.compile(r"^```(\w*)[^\n]*\n(.*?)^```", re.S | re.M)


def block_lines(lang: str) -> list[str]:
    """Command lines of the README's blocks fenced as ``lang``: continuations joined, comments cut."""
    out = []
    for fence_lang, body in FENCE.findall(README.read_text()):
        if fence_lang != lang:
            continue
        for line in body.replace("\\\n", " ").splitlines():
            tokens = shlex.split(line, comments=True)
            if tokens:
                out.append(shlex.join(tokens))
    return out


BASH = block_lines("bash")
MINEBL_BASH = [line for line in BASH if line.startswith("minebl ")]
MAKE_BASH = [line for line in BASH if line.startswith("make ")]


def fresh_shell(line: str, cwd: Path, setup: bool = True, budget: float = BUDGET_S) -> tuple[int, str, str, bool]:
    """Run line in a fresh shell, in a ROS domain leased for it (conftest.lease_domain); (exit code,
    stdout, stderr, whether it had to be interrupted)."""
    with lease_domain() as lease:
        return _shell(line, cwd, setup, budget, lease.id)


def _shell(line: str, cwd: Path, setup: bool, budget: float, domain: int) -> tuple[int, str, str, bool]:
    env = {"HOME": str(cwd), "PATH": "/usr/local/bin:/usr/bin:/bin", "ROS_DOMAIN_ID": str(domain), "LANG": "C.UTF-8"}
    script = f"{SETUP} && exec {line}" if setup else f"exec {line}"
    proc = subprocess.Popen(
        ["bash", "--noprofile", "--norc", "-c", script],
        cwd=cwd,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    interrupted = False
    try:
        out, err = proc.communicate(timeout=budget)
    except subprocess.TimeoutExpired:
        interrupted = True
        os.killpg(proc.pid, signal.SIGINT)
        try:
            out, err = proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            out, err = proc.communicate()
            return -9, out, err, True
    return proc.returncode, out, err, interrupted


@pytest.fixture
def workdir(tmp_path: Path) -> Path:
    for name in ("bags", "params", "scripts"):
        (tmp_path / name).symlink_to(ROOT / name)
    return tmp_path


def check(line: str, cwd: Path, **kw) -> None:
    code, out, err, interrupted = fresh_shell(line, cwd, **kw)
    assert "Traceback" not in err, (line, err[-2000:])
    if interrupted:
        assert code in (0, 130), (line, code, out[-1500:], err[-1500:])
        assert out.strip(), f"{line}: printed nothing in {BUDGET_S:.0f} s"
    else:
        assert code == 0, (line, code, out[-1500:], err[-1500:])


def test_readme_shows_the_setup_and_commands() -> None:
    assert SETUP in BASH, "the README's bash blocks must show the set-up line"
    assert MINEBL_BASH and MAKE_BASH
    others = [line for line in BASH if not line.startswith(("minebl ", "make ")) and line != SETUP]
    assert not others, f"bash blocks hold only lines this test runs; put these in ```sh blocks: {others}"


@pytest.mark.parametrize("line", MINEBL_BASH)
def test_minebl_line_runs_as_typed(line: str, workdir: Path) -> None:
    check(line, workdir)


@pytest.mark.parametrize("line", MAKE_BASH)
def test_make_line_names_a_target(line: str) -> None:
    args = shlex.split(line)[1:]
    proc = subprocess.run(["make", "-n", *args], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, (line, proc.stderr)


@pytest.mark.parametrize(
    ("line", "setup"),
    [
        ("minebl eval bags/tunnel --offline --no-such-option", True),  # an option that does not exist
        ("minebl eval bags/no_such_bag --offline", True),  # a path that does not exist
        ("minebl --help", False),  # without the set-up, minebl is on no PATH
    ],
)
def test_a_broken_line_is_caught(line: str, setup: bool, workdir: Path) -> None:
    with pytest.raises(AssertionError):
        check(line, workdir, setup=setup)


def test_sh_block_lines_parse() -> None:
    import importlib

    from minebl_ros.cli import PASSTHROUGH, build_parser

    launch = ast.parse((ROOT / "launch" / "minebl.launch.py").read_text())
    arguments = next(
        ast.literal_eval(n.value)
        for n in launch.body
        if isinstance(n, ast.Assign) and getattr(n.targets[0], "id", "") == "ARGUMENTS"
    )
    checked = 0
    for line in block_lines("sh"):
        tokens = shlex.split(line)
        if tokens[0] == "minebl":
            if tokens[1] in PASSTHROUGH:  # sim-bag, survey: their own modules' parsers
                importlib.import_module(PASSTHROUGH[tokens[1]]).build_parser().parse_args(tokens[2:])
            else:
                build_parser().parse_args(tokens[1:])
            checked += 1
        elif tokens[:4] == ["ros2", "launch", "minebl_ros", "minebl.launch.py"]:
            for arg in tokens[4:]:
                assert arg.split(":=")[0] in arguments, (line, arg)
            checked += 1
    assert checked >= 4
