"""The set-up that a newcomer copies from README.md is the one CI runs."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _bash_blocks(text: str) -> list[str]:
    return [b.strip() for b in re.findall(r"```bash\n(.*?)```", text, flags=re.S)]


def test_ci_runs_the_readme_test_command_verbatim():
    readme = (ROOT / "README.md").read_text()
    ci = (ROOT / ".ci" / "run").read_text()
    test_commands = [b for b in _bash_blocks(readme) if b.endswith("pytest")]
    assert len(test_commands) == 1, "README.md must give exactly one pytest set-up command"
    ci_lines = [line.strip() for line in ci.splitlines()]
    assert test_commands[0] in ci_lines


def test_readme_main_job_command_names_an_output_folder():
    readme = (ROOT / "README.md").read_text()
    main_jobs = [b for b in _bash_blocks(readme) if "pip install ." in b and "--out" in b]
    assert len(main_jobs) == 1
    assert main_jobs[0].startswith("python3 -m venv .venv")


def test_every_subpackage_is_packaged():
    pyproject = (ROOT / "pyproject.toml").read_text()
    block = re.search(r"^packages = \[(.*?)\]", pyproject, flags=re.M | re.S).group(1)
    listed = set(re.findall(r'"([\w.]+)"', block))
    on_disk = {
        "drake_lmpc." + ".".join(p.parent.relative_to(ROOT / "drake_lmpc").parts)
        for p in (ROOT / "drake_lmpc").rglob("__init__.py")
    }
    on_disk = {p.rstrip(".") for p in on_disk}
    assert on_disk | {"drake_lmpc.models"} <= listed | {"drake_lmpc"}, on_disk - listed
