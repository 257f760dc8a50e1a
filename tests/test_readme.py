"""The README opens with the two commands, and CI runs the second one verbatim."""

import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _opening_commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    block = text.split("```bash\n", 1)[1].split("```", 1)[0]
    return [line for line in block.splitlines() if line.strip()]


def test_readme_opens_with_install_and_run_then_install_and_test():
    first, second = _opening_commands()
    assert first.startswith("pip install -r environment.txt") and first.endswith("fishnb demo")
    assert second.startswith("pip install -r environment.txt") and "pytest" in second
    header = (ROOT / "README.md").read_text().split("```bash", 1)[0]
    assert header.strip() == "# fishnb"


def test_ci_runs_the_readme_test_command():
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert _opening_commands()[1] in [line.strip() for line in ci]


def test_environment_installs_the_package_last():
    lines = [l.strip() for l in (ROOT / "environment.txt").read_text().splitlines() if l.strip() and not l.startswith("#")]
    assert lines[-1] in ("-e .", ".")
    assert all("==" in line for line in lines[:-1])


def _example_outputs() -> set[str]:
    """The ``--out`` names of the README's examples that run from the repository root (placeholders in capitals left out)."""
    text = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```bash\n(.*?)```", text, re.DOTALL) + re.findall(r"`(fishnb [^`]*)`", text)
    names = {"fishnb-demo"}  # fishnb demo's default --out
    for block in blocks:
        if re.search(r"^cd ", block, re.MULTILINE):
            continue  # run from another folder
        names |= {name.rstrip("/") for name in re.findall(r"--(?:out|viame) (\S+)", block) if not name.split(".")[0].isupper()}
    return names


def test_the_readme_examples_write_where_git_ignores_it():
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")

    def ignored(path: str) -> bool:
        return subprocess.run(["git", "check-ignore", "-q", "--no-index", path], cwd=ROOT, check=False).returncode == 0

    for name in sorted(_example_outputs()):
        assert ignored(name) or ignored(name + "/"), f"{name} (an output of a README example) is not git-ignored"
        assert ignored(name + ".fishnb.json"), f"the record of {name} is not git-ignored"
