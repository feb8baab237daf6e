"""The house rules, checked on every test run: lint, format, types, layer contracts, pure pipelines.

Each check runs the tool the project pins in ``[dev]`` with the configuration in ``pyproject.toml``, so a
finding fails the suite (and CI) exactly as it would on a developer's machine.
"""

from __future__ import annotations

import ast
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def _run(*command: str | Path, cwd: Path = ROOT) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(c) for c in command], cwd=cwd, check=False, capture_output=True, text=True, timeout=600
    )


def test_ruff_check_is_clean() -> None:
    result = _run(sys.executable, "-m", "ruff", "check", ".")
    assert result.returncode == 0, result.stdout + result.stderr


def test_ruff_format_is_clean() -> None:
    result = _run(sys.executable, "-m", "ruff", "format", "--check", ".")
    assert result.returncode == 0, result.stdout + result.stderr


def test_mypy_is_clean_on_app() -> None:
    result = _run(sys.executable, "-m", "mypy")
    assert result.returncode == 0, result.stdout + result.stderr


def test_layer_contracts_are_kept() -> None:
    result = _run(BIN / "lint-imports", "--no-cache")
    assert result.returncode == 0, result.stdout + result.stderr
    assert "0 broken" in result.stdout


def test_a_layer_violation_fails_the_contracts(tmp_path: Path) -> None:
    """A copy of the app whose algorithms import a service breaks the purity contract (and nothing else passes)."""
    shutil.copytree(ROOT / "app", tmp_path / "app", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    violation = tmp_path / "app" / "algorithms" / "_deliberate_violation.py"
    violation.write_text("from app.services import venues  # an algorithm reaching into a service\n")
    result = subprocess.run(
        [str(BIN / "lint-imports"), "--no-cache"],
        check=False,
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=600,
        env={"PYTHONPATH": str(tmp_path), "PATH": str(BIN)},
    )
    assert result.returncode != 0, result.stdout
    assert "algorithms are pure" in result.stdout and "BROKEN" in result.stdout
    assert "app.algorithms._deliberate_violation -> app.services.venues" in result.stdout


def test_importing_the_pipelines_loads_neither_fastapi_nor_sqlalchemy() -> None:
    probe = (
        "import sys\n"
        "import app.algorithms.camera.pipeline, app.algorithms.photodiode.pipeline\n"
        "loaded = sorted({name.split('.')[0] for name in sys.modules} & {'fastapi', 'starlette', 'sqlalchemy'})\n"
        "print(','.join(loaded))\n"
    )
    result = _run(sys.executable, "-c", probe)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "", f"the pipelines pulled in: {result.stdout.strip()}"


def _imported_modules(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names: list[str] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.extend(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.append(node.module)
    return names


@pytest.mark.parametrize(
    "path", sorted((ROOT / "tests").rglob("*.py")), ids=lambda p: str(p.relative_to(ROOT))
)
def test_tests_import_helpers_not_other_tests_or_benchmarks(path: Path) -> None:
    """Shared scaffolding lives in ``tests/helpers``; benchmarks are run through the CLI, not imported."""
    for module in _imported_modules(path):
        parts = module.split(".")
        assert not (parts[0] == "tests" and (parts[-1].startswith("test_") or parts[-1] == "conftest")), (
            f"{path.relative_to(ROOT)} imports the test module {module}: move what it shares to tests/helpers"
        )
        assert not module.startswith("app.bench"), (
            f"{path.relative_to(ROOT)} imports {module}: tests call the pipelines, or the benchmark via `vlp bench`"
        )
