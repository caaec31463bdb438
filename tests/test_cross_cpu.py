"""The tracked report is the same on another CPU: written twice, once with numpy and numba
forced onto other instruction sets, its tracked files are byte for byte the same; JSON floats
carry 9 significant digits, as the CSVs do; the portable exp gives the C library's bits."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from uavarm import portable
from uavarm.artifacts import SIGNIFICANT_DIGITS, dumps

ROOT = Path(__file__).resolve().parents[1]


def test_portable_exp_is_the_c_librarys_exp_element_by_element():
    x = np.linspace(-40.0, 5.0, 1001).reshape(7, 11, 13)
    got = portable.exp(x)
    assert got.shape == x.shape and got.dtype == np.float64
    want = np.array([math.exp(v) for v in x.ravel()]).reshape(x.shape)
    assert np.array_equal(got, want)
    np.testing.assert_allclose(got, np.exp(x), rtol=4e-16, atol=0.0)  # a few ulp at most
    assert portable.exp(0.0).shape == () and float(portable.exp(0.0)) == 1.0


def test_json_outputs_carry_nine_significant_digits():
    assert SIGNIFICANT_DIGITS == 9
    data = json.loads(dumps({"a": 76.85750933970863, "b": [np.float64(-1.23456789012e-7),
                                                            np.inf], "n": 3, "z": -0.0}))
    assert data == {"a": 76.8575093, "b": [-1.23456789e-7, None], "n": 3, "z": 0.0}
    assert json.loads(dumps({"a": 76.85750933970861}))["a"] == data["a"]


def _other_instruction_sets() -> dict[str, str]:
    """numpy's dispatched kernels above its baseline that this CPU has, all disabled; numba
    compiling for a generic CPU."""
    from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__

    have = [f for f in __cpu_dispatch__ if __cpu_features__.get(f)]
    env = {"NUMBA_CPU_NAME": "generic"}
    if have:
        env["NPY_DISABLE_CPU_FEATURES"] = " ".join(have)
    return env


def _report(out: Path, env: dict[str, str]) -> subprocess.Popen:
    full = {**os.environ, **env, "UAVARM_CACHE": str(out.parent / "cache"),
            "PYTHONPATH": str(ROOT)}
    return subprocess.Popen([sys.executable, "-m", "uavarm.cli", "report", "--quick",
                             "--no-videos", "--quiet", "--out", str(out)], env=full,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_the_report_is_byte_identical_on_other_instruction_sets(tmp_path):
    other = _other_instruction_sets()
    here = _report(tmp_path / "a" / "report", {})
    there = _report(tmp_path / "b" / "report", other)
    for p in (here, there):
        _, err = p.communicate(timeout=900)
        assert p.returncode == 0, err[-2000:]
    a, b = tmp_path / "a" / "report", tmp_path / "b" / "report"
    names = sorted(p.name for p in a.iterdir() if p.name != "timings.json")
    assert names == sorted(p.name for p in b.iterdir() if p.name != "timings.json")
    assert {"metrics.json", "index.md", "instability.csv", "instability.png"} <= set(names)
    differ = [n for n in names if (a / n).read_bytes() != (b / n).read_bytes()]
    assert not differ, f"differ with {other}: {differ}"


def test_the_tracked_report_names_no_path_of_this_checkout():
    """A clone elsewhere writes the same files: an embedded scenario is named, not located."""
    folder = ROOT / "docs" / "reports" / "default"
    texts = {p.name: p.read_text(encoding="utf-8") for p in folder.iterdir()
             if p.suffix in (".json", ".md", ".csv") and p.name != "timings.json"}
    assert "run_mpc_free.json" in texts
    assert not [n for n, t in texts.items() if str(ROOT) in t]
    meta = json.loads(texts["run_mpc_free.json"])
    assert meta["scenario"] == "default" and meta["scenario_source"] is None
    assert meta["base_dir"] is None
