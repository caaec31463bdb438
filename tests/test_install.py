"""uavarm installs on a user's machine, not only on ours: the lock and pyproject.toml name no
file of this machine, the supported Pythons are stated once, and the built wheel runs the report
and a closed loop from an empty directory outside the checkout."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PYPI = "https://pypi.org/simple"


def _local(text: str) -> list[str]:
    """Absolute or machine-local paths in ``text``: file URLs, /abs/paths, C:\\ paths, ~/."""
    pats = [r"file:/", r"""["'=]\s*/[A-Za-z]""", r"""["'=]\s*[A-Za-z]:\\""", r"""["']~/"""]
    return [m.group(0) for p in pats for m in re.finditer(p, text)]


def test_the_lock_names_only_pypi_and_the_project_itself():
    lock = tomllib.loads((ROOT / "uv.lock").read_text())
    bad = []
    for pkg in lock["package"]:
        src = pkg["source"]
        if src == {"editable": "."} or src == {"virtual": "."}:
            assert pkg["name"] == "uavarm", pkg["name"]
        elif src.get("registry") != PYPI:
            bad.append(f"{pkg['name']} {pkg.get('version')}: {src}")
        for wheel in pkg.get("wheels", []) + ([pkg["sdist"]] if "sdist" in pkg else []):
            if "url" not in wheel or not wheel["url"].startswith("https://"):
                bad.append(f"{pkg['name']}: {wheel}")
    assert not bad, bad
    assert not _local((ROOT / "uv.lock").read_text())


def test_pyproject_names_no_local_file_and_states_the_pythons():
    text = (ROOT / "pyproject.toml").read_text()
    assert not _local(text), _local(text)
    meta = tomllib.loads(text)
    uv = meta.get("tool", {}).get("uv", {})
    assert "sources" not in uv and "index" not in uv and "find-links" not in uv
    project = meta["project"]
    assert project["requires-python"] == ">=3.11,<3.14"
    minors = sorted(c.rsplit(".", 1)[1] for c in project["classifiers"]
                    if re.fullmatch(r"Programming Language :: Python :: 3\.\d+", c))
    assert minors == ["11", "12", "13"]
    assert sys.version_info[:2] in {(3, 11), (3, 12), (3, 13)}


def test_the_path_finder_of_that_test_finds_what_it_must():
    assert _local('torch = { path = "/opt/wheels/torch.whl" }')
    assert _local('url = "file:///opt/wheels/x.whl"')
    assert not _local('url = "https://files.pythonhosted.org/packages/x.whl"')


def _uv() -> str:
    uv = os.environ.get("UV") or shutil.which("uv")
    if not uv:
        pytest.skip("uv is not on PATH (the README's set-up runs the tests with uv run)")
    return uv


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """The wheel built from this checkout, installed in a fresh venv outside it."""
    uv, tmp = _uv(), tmp_path_factory.mktemp("wheel")
    dist = tmp / "dist"
    subprocess.run([uv, "build", "--quiet", "--out-dir", str(dist), str(ROOT)], check=True,
                   timeout=600)
    assert sorted(p.suffix for p in dist.iterdir() if p.name != ".gitignore") == [".gz", ".whl"]
    venv = tmp / "venv"
    subprocess.run([uv, "venv", "--quiet", "--python", sys.executable, str(venv)], check=True,
                   timeout=600)
    wheel = next(dist.glob("*.whl"))
    subprocess.run([uv, "pip", "install", "--quiet", "--python", str(venv / "bin" / "python"),
                    str(wheel)], check=True, timeout=1200)
    return venv


def _run(venv: Path, cwd: Path, *argv: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "VIRTUAL_ENV", "UV_PROJECT_ENVIRONMENT")}
    env["UAVARM_CACHE"] = str(cwd / ".cache")
    return subprocess.run([str(venv / "bin" / "uavarm"), *argv], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=1200)


def test_the_wheel_writes_the_report_in_the_current_directory(installed, tmp_path):
    work = tmp_path / "empty"
    work.mkdir()
    out = _run(installed, work, "report", "--quick", "--quiet", "--no-videos")
    assert out.returncode == 0, out.stderr[-2000:]
    report = work / "docs" / "reports" / "default"
    assert (report / "index.md").is_file() and (report / "metrics.json").is_file()
    site = Path(subprocess.run([str(installed / "bin" / "python"), "-c",
                                "import uavarm, pathlib; print(pathlib.Path(uavarm.__file__)"
                                ".parent)"], capture_output=True, text=True, cwd=work,
                               check=True).stdout.strip())
    assert not str(site).startswith(str(ROOT)), site  # the package, not the checkout
    assert not list(site.rglob("index.md")) and not list(site.rglob("metrics.json"))


def test_the_wheel_flies_the_mpc_from_the_packaged_scenario_and_urdf(installed, tmp_path):
    out = _run(installed, tmp_path, "track", "default", "--controller", "mpc", "--json",
               "--quiet")
    assert out.returncode == 0, out.stderr[-2000:]
    import json

    figures = json.loads(out.stdout)
    assert figures["completed"] and figures["rmse_m"] < 0.01
