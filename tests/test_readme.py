"""The README opens with the two commands, and CI runs the second one verbatim."""

from pathlib import Path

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
