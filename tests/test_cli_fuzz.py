"""A fuzz of the command line: scenario TOMLs, URDFs, base-trajectory CSVs, PX4 logs and options
around valid ones (boundary, huge, tiny, negative, NaN, inf, wrong type, missing, unknown,
truncated), each run through the real entry point :func:`uavarm.cli.main` under a time limit.

Every case must exit 0 or 2, raise nothing (no traceback), and print exactly one line on stderr
when it exits 2. CI runs a derandomised profile (a few hundred cases, under 3 minutes); set
``UAVARM_FUZZ=deep`` for the long one (over 5,000 cases) and ``UAVARM_FUZZ_REPORT=FILE`` to have
each test append its case count, exit codes and slowest case to FILE (one JSON line per test).
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import shutil
import signal
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from uavarm.cli import main
from uavarm.scenario import SCHEMA

ROOT = Path(__file__).resolve().parents[1]
URDF_TEXT = (ROOT / "urdf" / "quadrotor_2link.urdf").read_text()
DEEP = os.environ.get("UAVARM_FUZZ", "") == "deep"
TIME_LIMIT = 90  # [s] per case: more is a hang
# cases per test: (CI, deep)
EXAMPLES = {"info": (80, 1500), "urdf": (40, 800), "plan": (25, 500), "track": (40, 900),
            "train": (30, 700), "options": (60, 1000), "ulog": (15, 300)}

#: The task every case starts from: a 1 s line, a short planner budget, a small Q-table.
TINY = {
    "name": "tiny",
    "target": {"kind": "line", "points": [[0.0, 2.4], [0.4, 2.5]], "duration": 1.0,
               "dt": 0.05},
    "obstacles": [{"shape": "circle", "center": [3.0, 1.0], "radius": 0.2,
                   "velocity": [-0.2, 0.0]}],
    "planner": {"iterations": 50, "max_iterations": 50, "attempts": 1, "time_limit": 5.0},
    "learning": {"episodes": 20, "bins": 9, "rollout_substeps": 2},
}


def _profile(name: str):
    n = EXAMPLES[name][1 if DEEP else 0]
    return settings(max_examples=n, deadline=None, derandomize=not DEEP, database=None,
                    suppress_health_check=list(HealthCheck), print_blob=True)


# ------------------------------------------------------------------------------ values
_SPECIAL = st.sampled_from([0, -1, 1, 2, -0.0, 1e-300, 1e-9, 1e9, 1e300, -1e300, 2**31, 2**63 - 1,
                            -(2**63), math.nan, math.inf, -math.inf, True, False, "", "abc",
                            "../x", "/abs", "..", "nul", "1e3", [], [1.0], [1.0, 2.0],
                            [1.0, 2.0, 3.0], [[1.0, 2.0]], {}, {"a": 1}])


def _near(default):
    """Values around a default: scaled by a small factor (valid work stays small), negated,
    or of another type."""
    if isinstance(default, bool):
        return st.sampled_from([not default, 1, "true"])
    if isinstance(default, int | float):
        f = st.sampled_from([0.0, 0.1, 0.5, 0.99, 1.01, 2.0, 10.0, -1.0])
        cast = int if isinstance(default, int) else float
        return f.map(lambda k: cast(default * k)) | st.floats(-10, 10).map(cast)
    if isinstance(default, list) and default and not isinstance(default[0], list):
        return st.lists(st.floats(-10, 10) | _SPECIAL, min_size=0, max_size=3)
    if isinstance(default, str):
        return st.text(max_size=8)
    return _SPECIAL


def _default_of(section: str, key: str):
    spec = SCHEMA[section][key]
    base = TINY.get(section, {}) if section and section != "obstacles" else TINY
    if section == "obstacles":
        base = TINY["obstacles"][0]
    value = base.get(key, spec.default) if isinstance(base, dict) else spec.default
    return value


@st.composite
def scenario_text(draw) -> str:
    """The tiny task with a few keys changed, removed or added, sometimes truncated."""
    sc = json.loads(json.dumps(TINY))
    keys = [(s, k) for s, ks in SCHEMA.items() for k in ks]
    for _ in range(draw(st.sampled_from([0, 0, 1, 1, 1, 2, 3]))):
        action = draw(st.sampled_from(["set", "set", "set", "special", "drop", "unknown"]))
        section, key = draw(st.sampled_from(keys))
        table = sc if section == "" else (
            sc.setdefault("obstacles", [{}])[0] if section == "obstacles" and sc.get("obstacles")
            else sc.setdefault(section, {}) if section != "obstacles" else None)
        if table is None:
            sc["obstacles"] = [{"center": [2.0, 1.0], "radius": 0.1}]
            table = sc["obstacles"][0]
        if action == "drop":
            table.pop(key, None)
        elif action == "unknown":
            table[draw(st.sampled_from(["foo", "Duration", "points ", "x"]))] = 1
        elif action == "special":
            table[key] = draw(_SPECIAL)
        else:
            default = _default_of(section, key)
            spec = SCHEMA[section][key]
            if spec.choices:
                table[key] = draw(st.sampled_from(list(spec.choices)) | st.text(max_size=6))
            elif default is None:
                table[key] = draw(_SPECIAL)
            else:
                table[key] = draw(_near(default))
    if draw(st.booleans()) and draw(st.booleans()):
        sc["obstacles"] = [] if draw(st.booleans()) else sc.get("obstacles", []) * 2
    text = to_toml(sc)
    if draw(st.integers(0, 19)) == 0:  # a truncated file
        text = text[:draw(st.integers(0, len(text)))]
    return text


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v == math.inf else
                                            "-inf" if v == -math.inf else repr(v))
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{json.dumps(k)} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(v)


def to_toml(sc: dict) -> str:
    """TOML text of a scenario dict (tables, one array of tables, inline values)."""
    out = [f"{json.dumps(k)} = {_toml_value(v)}" for k, v in sc.items()
           if not isinstance(v, dict) and k != "obstacles"]
    if "obstacles" in sc and not isinstance(sc["obstacles"], list):
        out.append(f"obstacles = {_toml_value(sc['obstacles'])}")
    for k, v in sc.items():
        if isinstance(v, dict):
            out.append(f"[{k}]")
            out += [f"{json.dumps(a)} = {_toml_value(b)}" for a, b in v.items()]
    for ob in sc.get("obstacles", []) if isinstance(sc.get("obstacles"), list) else []:
        out.append("[[obstacles]]")
        out += [f"{json.dumps(a)} = {_toml_value(b)}" for a, b in ob.items()] \
            if isinstance(ob, dict) else []
    return "\n".join(out) + "\n"


_ATTR_VALUES = st.sampled_from(["0", "-1", "1e308", "nan", "inf", "", "abc", "0 1", "1 0 0",
                                "0 -1 0", "0 0 1", "3.0", "1.5708", "1e-12", "body", "ee",
                                "fixed", "prismatic", "continuous", "1 2 3 4"]) | \
    st.floats(-1e6, 1e6).map(repr)


@st.composite
def urdf_text(draw) -> str:
    """The 2-link URDF with attribute values replaced, elements dropped or the file cut."""
    import re

    text = URDF_TEXT
    attrs = list(re.finditer(r'(\w+)="([^"]*)"', text))
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.sampled_from(["attr", "attr", "attr", "cut", "drop"]))
        attrs = list(re.finditer(r'(\w+)="([^"]*)"', text))
        if kind == "attr" and attrs:
            m = draw(st.sampled_from(attrs))
            text = text[:m.start(2)] + draw(_ATTR_VALUES) + text[m.end(2):]
        elif kind == "cut":
            text = text[:draw(st.integers(0, len(text)))]
        else:
            els = list(re.finditer(r"<(inertial|limit|origin|axis|uav|mass)\b[^>]*/?>", text))
            if els:
                m = draw(st.sampled_from(els))
                text = text[:m.start()] + text[m.end():]
    return text


def base_csv_text(rows: int = 12) -> str:
    """A base trajectory under the tiny task (t, x, z, pitch and their rates)."""
    from planners.trajectory import BaseTrajectory, VehicleLimits

    veh = VehicleLimits(mass=2.0, max_thrust=30.0, pitch_limit=0.6, max_speed=2.0)
    base = BaseTrajectory.from_waypoints([0.0, 1.0], [[-0.2, 1.65], [0.2, 1.75]], veh,
                                         check=False)
    with tempfile.TemporaryDirectory() as d:
        base.to_csv(Path(d) / "b.csv")
        return (Path(d) / "b.csv").read_text()


BASE_CSV = base_csv_text()


@st.composite
def csv_text(draw) -> str:
    lines = BASE_CSV.splitlines()
    kind = draw(st.sampled_from(["same"] * 6 + ["cell", "cell", "cut", "drop_col", "rows",
                                                 "empty"]))
    if kind == "cell":
        i = draw(st.integers(0, len(lines) - 1))
        cells = lines[i].split(",")
        j = draw(st.integers(0, len(cells) - 1))
        cells[j] = draw(st.sampled_from(["nan", "inf", "-1e300", "1e300", "", "x", "0"]))
        lines[i] = ",".join(cells)
    elif kind == "cut":
        text = "\n".join(lines)
        return text[:draw(st.integers(0, len(text)))]
    elif kind == "drop_col":
        j = draw(st.integers(0, lines[0].count(",")))
        lines = [",".join(c for k, c in enumerate(ln.split(",")) if k != j) for ln in lines]
    elif kind == "rows":
        body = lines[1:]
        lines = [lines[0]] + draw(st.permutations(body))[:draw(st.integers(0, len(body)))]
    elif kind == "empty":
        return ""
    return "\n".join(lines) + "\n"


def _opt_value():
    return st.sampled_from(["0", "-1", "1", "3", "1e9", "nan", "inf", "-inf", "", "x", "0.5",
                            "100000", "4294967296", "../x"])


# ------------------------------------------------------------------------------ running
class _Hang(BaseException):
    """Raised by the alarm in a case that overran the time limit."""


STATS: dict[str, dict] = {}


def run_case(verb: str, argv: list[str], files: dict[str, str],
             binary: dict[str, bytes] | None = None) -> None:
    """Run ``uavarm argv`` in a fresh folder holding ``files`` (text) and ``binary``; check the
    exit contract."""
    stats = STATS.setdefault(verb, {"cases": 0, "exit": {}, "slowest_s": 0.0, "hangs": 0,
                                    "tracebacks": 0})
    stats["cases"] += 1
    work = Path(tempfile.mkdtemp(prefix="uavarm-fuzz-"))
    old = Path.cwd()
    out, err = io.StringIO(), io.StringIO()

    def alarm(signum, frame):
        raise _Hang()

    began = time.perf_counter()
    previous = signal.signal(signal.SIGALRM, alarm)
    signal.alarm(TIME_LIMIT)
    try:
        os.chdir(work)
        for name, text in files.items():
            Path(name).write_text(text)
        for name, data in (binary or {}).items():
            Path(name).write_bytes(data)
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = main(argv)
    except _Hang:
        stats["hangs"] += 1
        pytest.fail(f"no answer in {TIME_LIMIT} s: uavarm {' '.join(argv)}")
    except BaseException:
        stats["tracebacks"] += 1
        raise
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
        os.chdir(old)
        shutil.rmtree(work, ignore_errors=True)
        stats["slowest_s"] = max(stats["slowest_s"], time.perf_counter() - began)
    stats["exit"][str(code)] = stats["exit"].get(str(code), 0) + 1
    text = err.getvalue()
    if code == 2:  # what refused it, by kind (the words before the first number or quote)
        why = text.partition("error: ")[2]
        why = why.split(": ", 1)[-1] if why.startswith(("s.toml", "r.urdf", "b.csv")) else why
        kind = " ".join(why.split()[:4])
        stats.setdefault("refusals", {})[kind] = stats.get("refusals", {}).get(kind, 0) + 1
    assert "Traceback" not in text, text
    assert code in (0, 2, 3), f"exit {code}: uavarm {' '.join(argv)}\n{text}"
    if code == 3:  # a run that stopped early, and says so
        said = out.getvalue()
        assert verb == "track" and ("STOPPED at t" in said or '"completed": false' in said), said
    if code == 2:
        lines = text.strip().splitlines()
        assert len(lines) == 1, f"uavarm {' '.join(argv)}: {text}"
        assert lines[0].startswith("uavarm") and "error:" in lines[0], lines[0]


@pytest.fixture(scope="module", autouse=True)
def _report():
    yield
    path = os.environ.get("UAVARM_FUZZ_REPORT")
    if path:
        with open(path, "a", encoding="utf-8") as fh:
            for verb, s in STATS.items():
                fh.write(json.dumps({"verb": verb, "deep": DEEP, **s}) + "\n")


# ------------------------------------------------------------------------------ the tests
@_profile("info")
@given(urdf=urdf_text(), json_=st.booleans(), hover=st.booleans(),
       lock=st.sampled_from([None, "elbow=0", "elbow=9", "nope=0", "elbow=nan"]))
def test_fuzz_info(urdf, json_, hover, lock):
    argv = ["info", "r.urdf"] + (["--json"] if json_ else []) + \
        (["--allow-no-hover"] if hover else []) + (["--lock", lock] if lock else [])
    run_case("info", argv, {"r.urdf": urdf})


_URDF_FLAGS = ["--link-lengths", "--link-masses", "--mount-offset", "--joint-lower",
               "--joint-upper", "--effort-limits", "--velocity-limits", "--mass-scale",
               "--body-mass", "--rotor-arm", "--max-thrust-per-side", "--pitch-limit"]


@_profile("urdf")
@given(flags=st.lists(st.tuples(st.sampled_from(_URDF_FLAGS),
                                st.lists(_opt_value(), min_size=1, max_size=3)), max_size=3),
       extra=st.lists(st.sampled_from(["--below", "--axis-minus-y", "--no-base-joints",
                                       "--allow-no-hover", "--force"]), max_size=2),
       out=st.sampled_from(["new.urdf", "sub/new.urdf", "exists.urdf", ".", "x.urdf/"]))
def test_fuzz_urdf(flags, extra, out):
    argv = ["urdf", out] + extra
    for flag, values in flags:
        argv += [f"{flag}={values[0]}"] if len(values) == 1 else [flag, *values]
    run_case("urdf", argv, {"exists.urdf": URDF_TEXT})


@_profile("plan")
@given(sc=scenario_text(), seed=st.none() | _opt_value(), heading=st.none() | _opt_value(),
       planner=st.none() | st.sampled_from(["RRTConnect", "PRM", ""]))
def test_fuzz_plan(sc, seed, heading, planner):
    argv = ["plan", "s.toml", "--quiet", "--out", "o"]
    argv += [f"--seed={seed}"] if seed is not None else []
    argv += [f"--heading={heading}"] if heading is not None else []
    argv += [f"--planner={planner}"] if planner is not None else []
    run_case("plan", argv, {"s.toml": sc})


@_profile("track")
@given(sc=scenario_text(), base=csv_text(), controller=st.sampled_from(["baseline", "rl"]),
       opts=st.lists(st.tuples(st.sampled_from(["--arm-mass-scale", "--seed", "--episodes",
                                                "--log-start", "--log-heading"]),
                               _opt_value()), max_size=2),
       flags=st.lists(st.sampled_from(["--estimate", "--truth", "--json",
                                       "--base-mode=prescribed", "--base-control=reactive"]),
                      max_size=2))
def test_fuzz_track(sc, base, controller, opts, flags):
    argv = ["track", "s.toml", "--quiet", "--base-trajectory", "b.csv", "--controller",
            controller] + flags + [f"{k}={v}" for k, v in opts]
    run_case("track", argv, {"s.toml": sc, "b.csv": base})


@_profile("train")
@given(sc=scenario_text(), base=csv_text(),
       opts=st.lists(st.tuples(st.sampled_from(["--bins", "--learning-rate", "--discount",
                                                "--seed", "--checkpoint-every"]),
                               _opt_value()), max_size=2),
       flags=st.lists(st.sampled_from(["--paper", "--json", "--resume", "--force",
                                       "--initial-q=zero"]), max_size=2))
def test_fuzz_train(sc, base, opts, flags):
    argv = ["train", "s.toml", "--quiet", "--base", "b.csv", "--out", "o", "--episodes",
            "20"] + flags + [f"{k}={v}" for k, v in opts]
    run_case("train", argv, {"s.toml": sc, "b.csv": base})


ULOG = (ROOT / "tests" / "data" / "px4" / "pyulog_sample_2016_sitl_mission.ulg").read_bytes()


@st.composite
def ulog_bytes(draw) -> bytes:
    """The sample PX4 log, cut short, with bytes changed, or both."""
    data = bytearray(ULOG)
    kind = draw(st.sampled_from(["same", "cut", "flip", "flip", "both", "empty"]))
    if kind in ("flip", "both"):
        for _ in range(draw(st.integers(1, 50))):
            data[draw(st.integers(0, len(data) - 1))] = draw(st.integers(0, 255))
    if kind in ("cut", "both"):
        data = data[:draw(st.integers(0, len(data)))]
    return bytes(data) if kind != "empty" else b""


@_profile("ulog")
@given(log=ulog_bytes(), start=st.none() | _opt_value(), heading=st.none() | _opt_value())
def test_fuzz_track_on_a_flight_log(log, start, heading):
    argv = ["track", "s.toml", "--quiet", "--base-trajectory", "b.ulg", "--controller",
            "baseline"]
    argv += [f"--log-start={start}"] if start is not None else []
    argv += [f"--log-heading={heading}"] if heading is not None else []
    run_case("ulog", argv, {"s.toml": to_toml(TINY)}, {"b.ulg": log})


_VERBS = {
    "report": ["--out", "--full", "--quick", "--json"],
    "sweep": ["--seeds", "--workers", "--episodes", "--ours"],
    "compare": ["--seeds", "--workers", "--urdf", "--quick"],
    "instability": ["--heavy-scale", "--controllers", "--log-start"],
    "scenarios": ["--json"],
    "info": ["--ee-frame", "--lock"],
}


@_profile("options")
@given(verb=st.sampled_from(sorted(_VERBS)), data=st.data())
def test_fuzz_options_of_the_long_verbs(verb, data):
    """The verbs that run long studies, with an option value that is wrong, or an unknown
    option, or a scenario that is refused: each must answer before any study starts."""
    flag = data.draw(st.sampled_from(_VERBS[verb] + ["--nope"]))
    value = data.draw(_opt_value())
    bad_scenario = data.draw(st.sampled_from(["missing.toml", "bad.toml", "nan.toml"]))
    argv = [verb] + ([bad_scenario] if verb not in ("scenarios", "info") else
                     ["quadrotor_2link"] if verb == "info" else [])
    if verb in ("report", "sweep", "compare", "instability"):
        argv += ["--quiet"]
    argv += [f"{flag}={value}"] if flag not in ("--full", "--quick", "--json", "--ours") \
        else [flag]
    files = {"bad.toml": "[target\nkind = 1", "nan.toml": "[target]\nduration = nan\n"}
    run_case(verb, argv, files)  # the scenario or the option is refused: no study starts


def test_the_generators_make_valid_inputs_too():
    """Sanity: the unchanged inputs are valid (so the fuzz explores around valid ones)."""
    import tomllib

    assert tomllib.loads(to_toml(TINY))["target"]["duration"] == 1.0
    assert np.loadtxt(io.StringIO(BASE_CSV), delimiter=",", skiprows=1).shape[0] > 2
