"""`.ci/run`: the README's test command verbatim, in an environment of its own.

When apt fails, CI says which command failed and shows apt's output. The script is run
against stand-ins for apt-get, python3, pip and pytest.
"""

from __future__ import annotations

import os
import re
import shutil
import stat
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
CI = REPO / ".ci" / "run"

pytestmark = pytest.mark.skipif(not CI.is_file(), reason="no .ci/run (not a checkout)")


def readme_test_command() -> str:
    """Return the bash block of the README's set-up that runs pytest."""
    blocks = re.findall(r"```bash\n(.*?)```", (REPO / "README.md").read_text(), re.S)
    (cmd,) = [b.strip() for b in blocks if "pytest" in b]
    return cmd


def test_ci_runs_the_readme_test_command_verbatim():
    cmd = readme_test_command()
    lines = CI.read_text().splitlines()
    assert lines[-1] == cmd  # the last thing CI does
    assert 'pip install ".[test]"' in cmd and cmd.endswith("&& pytest")
    text = CI.read_text()
    assert "rm -rf .venv" not in text
    assert not [ln for ln in lines if "apt-get" in ln and "/dev/null" in ln]


def _executable(path: Path, text: str) -> None:
    path.write_text(text)
    path.chmod(path.stat().st_mode | stat.S_IXUSR)


@pytest.fixture
def fake_checkout(tmp_path):
    """Make a checkout holding a copy of .ci/run and a developer's .venv.

    The PATH holds only the tools the script needs, and stand-ins that record their calls in
    ``calls.log``.
    """
    repo = tmp_path / "repo"
    (repo / ".ci").mkdir(parents=True)
    shutil.copy2(CI, repo / ".ci" / "run")
    (repo / ".venv").mkdir()
    (repo / ".venv" / "mine").write_text("a developer's environment\n")
    bin_ = tmp_path / "bin"
    bin_.mkdir()
    for tool in ("dirname", "mktemp", "cat", "rm", "mkdir"):  # mkdir: for the stand-in
        (bin_ / tool).symlink_to(shutil.which(tool))
    log = tmp_path / "calls.log"
    bash = shutil.which("bash")
    # python3 -m venv DIR: a venv whose activate puts pip and pytest stand-ins on the PATH.
    tools = tmp_path / "venv-tools"
    tools.mkdir()
    for t in ("pip", "pytest"):
        _executable(tools / t, f'#!{bash}\necho "{t}${{*:+ $*}} (cwd $PWD)" >> {log}\n')
    _executable(bin_ / "python3", f"""#!{bash}
echo "python3 $* (cwd $PWD)" >> {log}
[ "$1 $2" = "-m venv" ] || exit 3
mkdir -p "$3/bin"
echo 'PATH="{tools}:$PATH"' > "$3/bin/activate"
""")
    env = {"PATH": str(bin_), "HOME": str(tmp_path), "TMPDIR": str(tmp_path / "tmp")}
    (tmp_path / "tmp").mkdir()
    return repo, bin_, log, env, bash


def test_a_failing_apt_says_what_failed_and_shows_its_output(fake_checkout):
    repo, bin_, log, env, bash = fake_checkout
    _executable(bin_ / "apt-get", f"""#!{bash}
echo "apt-get $*" >> {log}
echo "Reading package lists..."
echo "E: planted failure: unable to locate package" >&2
exit 100
""")
    r = subprocess.run([bash, str(repo / ".ci" / "run")], capture_output=True, text=True,
                       env=env, timeout=60)
    assert r.returncode == 100, (r.stdout, r.stderr)
    assert "ci: 'apt-get update' failed with exit code 100" in r.stderr
    assert "E: planted failure: unable to locate package" in r.stderr  # apt's own words
    assert "Reading package lists..." in r.stderr
    assert log.read_text().splitlines() == ["apt-get update"]  # nothing ran after it
    assert (repo / ".venv" / "mine").read_text() == "a developer's environment\n"


def test_ci_uses_a_fresh_environment_of_its_own_and_is_quiet_when_apt_works(fake_checkout):
    repo, bin_, log, env, bash = fake_checkout
    _executable(bin_ / "apt-get", f"""#!{bash}
echo "apt-get $*" >> {log}
echo "Reading package lists... Done (a long and noisy output)"
""")
    r = subprocess.run([bash, str(repo / ".ci" / "run")], capture_output=True, text=True,
                       env=env, timeout=60)
    assert r.returncode == 0, (r.stdout, r.stderr)
    assert "Reading package lists" not in r.stdout + r.stderr
    calls = log.read_text().splitlines()
    assert calls[:2] == ["apt-get update", "apt-get install -y chromium"]
    venv = calls[2].split()[3]
    assert calls[2] == f"python3 -m venv {venv} (cwd {repo})"
    assert Path(venv).parent.parent == Path(env["TMPDIR"])  # a new temporary folder
    assert calls[3:] == [f'pip install .[test] (cwd {repo})', f"pytest (cwd {repo})"]
    assert (repo / ".venv" / "mine").read_text() == "a developer's environment\n"
    assert not Path(venv).parent.exists()  # removed when CI is done
    assert os.listdir(env["TMPDIR"]) == []
